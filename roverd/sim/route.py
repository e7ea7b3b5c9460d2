"""A driving direction of a track unrolled into arc length: the geometry the test procedure judges by."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from roverd.sim.track import Pose

FloatArray = npt.NDArray[np.float64]
Direction = Literal["cw", "ccw", "forward", "reverse"]


@dataclass(frozen=True, slots=True)
class Section:
    """The part of a route a corner owns: [start, end) in route metres; the corner sits at `at`."""

    corner: int
    start: float
    at: float
    end: float


class Polyline:
    """Segments of a polyline with cumulative arc length, for projections."""

    def __init__(self, vertices: FloatArray) -> None:
        self.vertices = vertices
        self.a = vertices[:-1]
        self.b = vertices[1:]
        self.d = self.b - self.a
        self.seg_len = np.hypot(self.d[:, 0], self.d[:, 1])
        self.s0 = np.concatenate([[0.0], np.cumsum(self.seg_len)[:-1]])
        self.length = float(self.seg_len.sum())

    def closest(
        self, x: float, y: float, mask: npt.NDArray[np.bool_] | None = None
    ) -> tuple[float, float]:
        """(arc length, distance) of the closest point, over the segments in `mask` (all if None)."""
        p = np.array([x, y])
        len2 = np.maximum(self.seg_len**2, 1e-18)
        t = np.clip(((p - self.a) * self.d).sum(axis=1) / len2, 0.0, 1.0)
        q = self.a + t[:, None] * self.d
        dist = np.hypot(q[:, 0] - x, q[:, 1] - y)
        if mask is not None:
            dist = np.where(mask, dist, np.inf)
        i = int(np.argmin(dist))
        return float(self.s0[i] + t[i] * self.seg_len[i]), float(dist[i])


class Route:
    """One driving direction of a course, unrolled: arc length 0 is the start pose."""

    def __init__(self, direction: Direction, vertices: FloatArray, sections: Sequence[Section]):
        self.direction: Direction = direction
        self.line = Polyline(vertices)
        self.sections: tuple[Section, ...] = tuple(sections)

    @property
    def length(self) -> float:
        """Route length in metres."""
        return self.line.length

    @property
    def vertices(self) -> FloatArray:
        """The route's polyline, (m, 2) metres, in driving order."""
        return self.line.vertices

    def pose_at(self, s: float) -> Pose:
        """The centred pose at route position `s`, heading along the route."""
        line = self.line
        s = min(max(s, 0.0), line.length)
        # At a vertex, take the segment that starts there (the stretch being entered).
        i = int(np.searchsorted(line.s0, s, side="right") - 1)
        i = min(max(i, 0), len(line.seg_len) - 1)
        t = (s - line.s0[i]) / max(line.seg_len[i], 1e-18)
        x, y = line.a[i] + t * line.d[i]
        return Pose(float(x), float(y), math.atan2(float(line.d[i, 1]), float(line.d[i, 0])))

    @property
    def start_pose(self) -> Pose:
        """Where a lap starts: centred, heading along the route."""
        return self.pose_at(0.0)

    def position(self, x: float, y: float, lo: float, hi: float) -> float:
        """Route position of the closest route point to (x, y) among route positions in [lo, hi].

        The window keeps a closed loop from snapping to a far part of the track that
        happens to be near.
        """
        line = self.line
        seg_hi = line.s0 + line.seg_len
        mask = (seg_hi >= lo) & (line.s0 <= hi)
        s, _ = line.closest(x, y, mask)
        return min(max(s, lo), hi)
