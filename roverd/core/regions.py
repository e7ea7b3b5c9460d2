"""Image regions on the thesis's 20 px grid: static tiles, fixed and variable boxes, coverage."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from roverd.errors import InputError

FRAME_W = 640
FRAME_H = 480
CELL = 20
GRID_W = FRAME_W // CELL  # 32 columns, x in 0..31
GRID_H = FRAME_H // CELL  # 24 rows, y in 0..23
FIXED_W = 120
FIXED_H = 80
TILE_W = 80
TILE_H = 120

RegionKind = Literal["static", "fixed", "variable"]
Boxes = npt.NDArray[np.int32]
IntArray = npt.NDArray[np.int64]


def static_tiles() -> Boxes:
    """The 32 static regions of the baseline: 80 px wide x 120 px high, row by row."""
    ys, xs = np.mgrid[0:FRAME_H:TILE_H, 0:FRAME_W:TILE_W]
    x0, y0 = xs.ravel(), ys.ravel()
    return np.stack([x0, y0, x0 + TILE_W, y0 + TILE_H], axis=1).astype(np.int32)


def _as_points(points: npt.ArrayLike, name: str) -> IntArray:
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] != 2:
        raise InputError(f"{name}: expected an (n, 2) array of grid points, got shape {array.shape}")
    whole = np.issubdtype(array.dtype, np.integer) or (
        np.all(np.isfinite(array)) and np.all(array == np.round(array))
    )
    if not whole:
        raise InputError(f"{name}: grid coordinates must be whole numbers")
    return clamp_to_grid(array.astype(np.int64))


def clamp_to_grid(points: IntArray) -> IntArray:
    """Clamp (..., 2) grid points into x in [0, 31], y in [0, 23]."""
    out = np.array(points, dtype=np.int64, copy=True)
    out[..., 0] = np.clip(out[..., 0], 0, GRID_W - 1)
    out[..., 1] = np.clip(out[..., 1], 0, GRID_H - 1)
    return out


def fixed_boxes(points: npt.ArrayLike) -> Boxes:
    """Each point is the top-left cell of a 120 x 80 px box, clipped to the frame."""
    p = _as_points(points, "points")
    x0, y0 = p[:, 0] * CELL, p[:, 1] * CELL
    x1 = np.minimum(x0 + FIXED_W, FRAME_W)
    y1 = np.minimum(y0 + FIXED_H, FRAME_H)
    return np.stack([x0, y0, x1, y1], axis=1).astype(np.int32)


def variable_boxes(points: npt.ArrayLike) -> Boxes:
    """Consecutive point pairs span one rectangle of whole cells (at least one cell)."""
    p = _as_points(points, "points")
    if len(p) % 2:
        raise InputError(f"points: variable regions need an even number of points, got {len(p)}")
    a, b = p[0::2], p[1::2]
    lo, hi = np.minimum(a, b), np.maximum(a, b) + 1
    return np.stack([lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]], axis=1).astype(np.int32) * CELL


def clip_boxes(boxes: npt.ArrayLike, width: int = FRAME_W, height: int = FRAME_H) -> Boxes:
    """Clip (n, 4) boxes `x0, y0, x1, y1` to a width x height frame; InputError on zero area."""
    b = np.asarray(boxes)
    if b.ndim != 2 or b.shape[1] != 4:
        raise InputError(f"boxes: expected an (n, 4) array of x0, y0, x1, y1, got shape {b.shape}")
    if not np.issubdtype(b.dtype, np.integer):
        raise InputError(f"boxes: expected integer pixel coordinates, got dtype {b.dtype}")
    out = b.astype(np.int32, copy=True)
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0, width)
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0, height)
    empty = (out[:, 2] <= out[:, 0]) | (out[:, 3] <= out[:, 1])
    if np.any(empty):
        i = int(np.flatnonzero(empty)[0])
        raise InputError(
            f"boxes[{i}] = {b[i].tolist()} has zero area inside the {width}x{height} frame; "
            "boxes are x0, y0, x1, y1 with x1 > x0 and y1 > y0"
        )
    return out


def coverage(boxes: npt.ArrayLike, width: int = FRAME_W, height: int = FRAME_H) -> float:
    """Share of frame pixels inside the union of the boxes."""
    b = clip_boxes(boxes, width, height)
    mask = np.zeros((height, width), dtype=bool)
    for x0, y0, x1, y1 in b:
        mask[y0:y1, x0:x1] = True
    return float(mask.mean())


def middle_third_share(boxes: npt.ArrayLike, width: int = FRAME_W, height: int = FRAME_H) -> float:
    """Share of the boxes' total area inside the middle horizontal third of the image.

    The thesis (4.3.3, Figure 4.7) finds evolved regions in the "median one-third horizontal
    strip": rows height/3 .. 2*height/3.
    """
    b = clip_boxes(boxes, width, height).astype(np.int64)
    top, bottom = height // 3, 2 * height // 3
    inside = np.clip(np.minimum(b[:, 3], bottom) - np.maximum(b[:, 1], top), 0, None)
    widths = b[:, 2] - b[:, 0]
    total = float(np.sum((b[:, 3] - b[:, 1]) * widths))
    return float(np.sum(inside * widths)) / total


_LAYOUT_NAME = re.compile(r"^(static|fixed|variable)(\d+)$")


@dataclass(frozen=True, slots=True)
class RegionLayout:
    """Which regions a controller looks at: the 32 static tiles, or n evolved boxes."""

    kind: RegionKind
    n: int

    def __post_init__(self) -> None:
        if self.kind == "static" and self.n != 32:
            raise InputError(f"static layout has exactly 32 tiles, got n={self.n}; use 'static32'")
        if not 1 <= self.n <= 64:
            raise InputError(f"region count {self.n} out of range: use 1..64 regions")

    @classmethod
    def parse(cls, name: str) -> RegionLayout:
        """`static32`, `fixedN` or `variableN` (N regions)."""
        match = _LAYOUT_NAME.match(name.strip().lower())
        if not match:
            raise InputError(
                f"regions {name!r} not understood: use static32, fixedN or variableN (e.g. fixed10)"
            )
        kind: RegionKind = match.group(1)  # type: ignore[assignment]
        return cls(kind, int(match.group(2)))

    @property
    def name(self) -> str:
        """The layout as written in config and reports, e.g. `fixed10`."""
        return f"{self.kind}{self.n}"

    @property
    def points_per_region(self) -> int:
        """Grid points per region in the genome: 0 static, 1 fixed, 2 variable."""
        return {"static": 0, "fixed": 1, "variable": 2}[self.kind]

    @property
    def n_coord_genes(self) -> int:
        """How many coordinate genes follow the weights in the genome."""
        return 2 * self.points_per_region * self.n if self.kind != "static" else 0

    def boxes(self, coords: npt.ArrayLike) -> Boxes:
        """The (n, 4) pixel boxes for a genome's coordinate genes `x1, y1, x2, y2, ...`."""
        c = np.asarray(coords)
        if c.shape != (self.n_coord_genes,):
            raise InputError(
                f"coords: layout {self.name} needs {self.n_coord_genes} coordinates, got shape {c.shape}"
            )
        if self.kind == "static":
            return static_tiles()
        points = np.rint(c).astype(np.int64).reshape(-1, 2)
        return fixed_boxes(points) if self.kind == "fixed" else variable_boxes(points)

    def random_coords(self, rng: np.random.Generator, count: int) -> IntArray:
        """`count` rows of coordinate genes uniform on the grid."""
        xs = rng.integers(0, GRID_W, size=(count, self.n_coord_genes // 2 if self.n_coord_genes else 0))
        ys = rng.integers(0, GRID_H, size=xs.shape)
        out = np.empty((count, self.n_coord_genes), dtype=np.int64)
        out[:, 0::2], out[:, 1::2] = xs, ys
        return out
