"""The report's two pictures, drawn with cv2: the camera frame with the evolved regions and a
legend of them (frame_regions.png), and the map of the test laps (track_map.png)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from roverd.app.lab.charts import FAIL, INK, Image, Rect, text, text_box
from roverd.errors import InputError
from roverd.sim.track import Track

FELT = (235, 206, 135)  # sky-blue felt
FLOOR = (222, 222, 222)
LAP_COLOURS = ((0, 140, 255), (60, 160, 40))  # first lap orange, second green
REGION = (0, 255, 255)
TAG = (0, 0, 0)  # the ground of a region's number
LEGEND_HEADER = (
    "Each yellow box is a region the net reads; its number is its index (report.md's table).",
    "Below: where it is in the frame (pixels; width x height), what it looks at (the top of",
    "the frame is far ahead, the bottom near), and its road probability in this frame",
    "(Algorithm 1: 1 = looks like the road samples, 0 = nothing like them).",
)
ROW_H = 17  # pixels a legend line takes
TAG_SCALE = 0.45


def looks_at(box: Sequence[int], width: int = 640, height: int = 480) -> str:
    """The part of the view a box covers, by its centre: far / middle / near, left / centre / right."""
    x0, y0, x1, y1 = box
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    depth = ("far", "middle", "near")[min(2, int(3 * cy / height))]
    side = ("left", "centre", "right")[min(2, int(3 * cx / width))]
    return f"{depth} {side}"


@dataclass(frozen=True)
class RegionPicture:
    """frame_regions.png's layout: the frame on top, each box with its number on a tag inside
    the frame, and below the frame a legend, one line per region, in one or two columns."""

    boxes: tuple[tuple[int, int, int, int], ...]
    values: tuple[float, ...] | None = None
    frame_size: tuple[int, int] = (640, 480)

    @property
    def columns(self) -> int:
        return 1 if len(self.boxes) <= 12 else 2

    @property
    def size(self) -> tuple[int, int]:
        """The picture's width and height: the frame's width, the frame and the legend's height."""
        w, h = self.frame_size
        rows = math.ceil(len(self.boxes) / self.columns)
        return w, h + ROW_H * (len(LEGEND_HEADER) + rows) + 14

    def tag(self, i: int) -> tuple[str, tuple[int, int], Rect]:
        """Region `i`'s number, where it is drawn, and the tag under it: at the box's top left,
        moved in so it lies inside the frame."""
        w, h = self.frame_size
        label = str(i + 1)
        x0, y0, _x1, _y1 = self.boxes[i]
        bx0, by0, bx1, by1 = text_box(label, (0, 0), TAG_SCALE)
        tw, th = bx1 - bx0 + 4, by1 - by0 + 4
        left = min(max(x0 + 2, 0), w - tw)
        top = min(max(y0 + 2, 0), h - th)
        return label, (left + 2, top + 2 - by0), (left, top, left + tw, top + th)

    def legend_line(self, i: int) -> tuple[str, tuple[int, int]]:
        """Region `i`'s line in the legend and its origin."""
        w, h = self.frame_size
        x0, y0, x1, y1 = self.boxes[i]
        road = f"; road {self.values[i]:.2f}" if self.values is not None else ""
        where = looks_at(self.boxes[i])
        if self.columns == 1:
            line = f"{i + 1:>2}  x {x0}-{x1}, y {y0}-{y1} ({x1 - x0} x {y1 - y0}): {where}{road}"
        else:
            line = f"{i + 1:>2} x{x0}-{x1} y{y0}-{y1} {where}{road[1:]}"
        rows = math.ceil(len(self.boxes) / self.columns)
        column, row = divmod(i, rows)
        top = h + ROW_H * (len(LEGEND_HEADER) + row) + 8
        return line, (8 + column * (w // self.columns), top + ROW_H - 4)

    def scale(self) -> float:
        return 0.45 if self.columns == 1 else 0.38


def draw_regions(frame_bgr: Image, boxes: npt.ArrayLike, values: Sequence[float] | None = None) -> Image:
    """The frame with each region's box and number, above a legend of the regions (where each
    is, what it looks at, its road probability in this frame when `values` are given)."""
    b = np.asarray(boxes, dtype=np.int64).reshape(-1, 4)
    picture = RegionPicture(tuple((int(r[0]), int(r[1]), int(r[2]), int(r[3])) for r in b),
                            None if values is None else tuple(float(v) for v in values))
    frame = np.ascontiguousarray(frame_bgr.copy())
    if frame.shape[:2] != picture.frame_size[::-1]:
        raise InputError(f"frame {frame.shape[1]}x{frame.shape[0]}: the regions are on a 640x480 frame")
    for x0, y0, x1, y1 in picture.boxes:  # drawn on the frame alone: clipped to it
        cv2.rectangle(frame, (x0, y0), (x1 - 1, y1 - 1), REGION, 2)
    for i in range(len(picture.boxes)):
        label, origin, (tx0, ty0, tx1, ty1) = picture.tag(i)
        cv2.rectangle(frame, (tx0, ty0), (tx1 - 1, ty1 - 1), TAG, -1)
        text(frame, label, origin, TAG_SCALE, REGION)
    w, h = picture.size
    out = np.full((h, w, 3), 255, np.uint8)
    out[: frame.shape[0]] = frame
    fh = picture.frame_size[1]
    for k, line in enumerate(LEGEND_HEADER):
        text(out, line, (8, fh + ROW_H * (k + 1) + 4), 0.42, INK)
    for i in range(len(picture.boxes)):
        line, origin = picture.legend_line(i)
        text(out, line, origin, picture.scale(), INK)
    return out


def draw_track_map(
    track: Track,
    paths: Sequence[Sequence[Sequence[tuple[float, float]]]] = (),
    failed: Sequence[int] = (),
    px_per_m: float = 100.0,
) -> Image:
    """Top-down map: the felt band, corner numbers (failed ones in red), and each lap's path.

    `paths` holds one entry per lap, each a list of stretches driven without being picked up.
    """
    xmin, ymin, xmax, ymax = track.bounds(margin=0.3)
    w = math.ceil((xmax - xmin) * px_per_m)
    h = math.ceil((ymax - ymin) * px_per_m)
    if w * h > 4000 * 4000:
        raise InputError(f"track {track.name!r} is too large to draw at {px_per_m} px/m")
    img = np.full((h, w, 3), FLOOR, np.uint8)

    def to_px(points: npt.ArrayLike) -> npt.NDArray[np.int32]:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        cols = (p[:, 0] - xmin) * px_per_m
        rows = (ymax - p[:, 1]) * px_per_m  # north up
        return np.stack([cols, rows], axis=1).round().astype(np.int32)

    centre = to_px(track.points)
    thickness = max(1, round(track.width_m * px_per_m))
    cv2.polylines(img, [centre], track.closed, FELT, thickness, cv2.LINE_AA)
    cv2.polylines(img, [centre], track.closed, (255, 255, 255), 1, cv2.LINE_AA)
    for k, lap in enumerate(paths):
        colour = LAP_COLOURS[k % len(LAP_COLOURS)]
        for stretch in lap:
            if len(stretch) >= 2:
                cv2.polylines(img, [to_px(stretch)], False, colour, 2, cv2.LINE_AA)
            if stretch:
                start = tuple(int(v) for v in to_px(stretch[:1])[0])
                cv2.circle(img, start, 4, colour, -1, cv2.LINE_AA)
    failed_set = set(failed)
    for corner in track.corners:
        cx, cy = (int(v) for v in to_px([(corner.x, corner.y)])[0])
        bad = corner.number in failed_set
        if bad:
            cv2.circle(img, (cx, cy), 12, FAIL, 2, cv2.LINE_AA)
        text(img, str(corner.number), (cx + 10, cy - 10), 0.5, FAIL if bad else INK, 2 if bad else 1)
    return img
