"""Track files: a felt band of constant width around a polyline centreline, and its geometry."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from pydantic import (
    BaseModel,
    ConfigDict,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from roverd.errors import TrackError

FloatArray = npt.NDArray[np.float64]

# A vertex whose centreline turns by less than this is not a corner (collinear points).
CORNER_MIN_TURN_DEG = 1.0
BUILTIN_TRACKS: tuple[str, ...] = ("training", "testing", "validation")


@dataclass(frozen=True, slots=True)
class Pose:
    """Where the rover is: centre (x, y) in metres and heading in radians (0 = +x, CCW positive)."""

    x: float
    y: float
    heading: float

    @property
    def xy(self) -> tuple[float, float]:
        return (self.x, self.y)


@dataclass(frozen=True, slots=True)
class Corner:
    """A vertex where the centreline turns; `turn_deg` > 0 turns left when driven in point order."""

    number: int
    vertex: int
    x: float
    y: float
    turn_deg: float
    s: float


@dataclass(frozen=True, slots=True)
class Stretch:
    """A straight piece between corners (or ends); stretch k leads into corner k in point order."""

    number: int
    start: tuple[float, float]
    end: tuple[float, float]
    s0: float
    s1: float

    @property
    def length(self) -> float:
        return self.s1 - self.s0

    @property
    def heading(self) -> float:
        return math.atan2(self.end[1] - self.start[1], self.end[0] - self.start[0])


@dataclass(frozen=True, slots=True)
class TrackPoint:
    """The centreline point nearest to a query point."""

    s: float
    lateral: float
    distance: float
    segment: int
    x: float
    y: float


class _Geometry:
    """Arrays derived once from the points: segments, arc lengths, corners, stretches."""

    def __init__(self, points: FloatArray, closed: bool) -> None:
        self.vertices = points
        ends = np.vstack([points, points[:1]]) if closed else points
        self.a = ends[:-1]
        self.b = ends[1:]
        self.d = self.b - self.a
        self.seg_len = np.hypot(self.d[:, 0], self.d[:, 1])
        self.seg_s0 = np.concatenate([[0.0], np.cumsum(self.seg_len)[:-1]])
        self.length = float(self.seg_len.sum())
        self.unit = self.d / self.seg_len[:, None]
        n_vertex = len(points)
        corner_vertices: list[tuple[int, float]] = []
        candidates = range(n_vertex) if closed else range(1, n_vertex - 1)
        for v in candidates:
            incoming = self.unit[(v - 1) % len(self.unit)]
            outgoing = self.unit[v % len(self.unit)]
            cross = incoming[0] * outgoing[1] - incoming[1] * outgoing[0]
            dot = float(np.dot(incoming, outgoing))
            turn = math.degrees(math.atan2(cross, dot))
            if abs(turn) >= CORNER_MIN_TURN_DEG:
                corner_vertices.append((v, turn))
        self.corners = tuple(
            Corner(
                number=i + 1,
                vertex=v,
                x=float(points[v, 0]),
                y=float(points[v, 1]),
                turn_deg=turn,
                s=float(self.seg_s0[v]) if v < len(self.seg_s0) else self.length,
            )
            for i, (v, turn) in enumerate(corner_vertices)
        )
        self.stretches = self._stretches(closed)

    def _stretches(self, closed: bool) -> tuple[Stretch, ...]:
        corners = self.corners
        if closed:
            if not corners:
                return ()
            out = []
            for k, corner in enumerate(corners):
                prev = corners[k - 1]
                s0 = prev.s if k > 0 else prev.s - self.length
                out.append(Stretch(k + 1, (prev.x, prev.y), (corner.x, corner.y), s0, corner.s))
            return tuple(out)
        marks = [(float(self.vertices[0, 0]), float(self.vertices[0, 1]), 0.0)]
        marks += [(c.x, c.y, c.s) for c in corners]
        marks.append((float(self.vertices[-1, 0]), float(self.vertices[-1, 1]), self.length))
        return tuple(
            Stretch(k + 1, (m0[0], m0[1]), (m1[0], m1[1]), m0[2], m1[2])
            for k, (m0, m1) in enumerate(itertools.pairwise(marks))
        )


def _segments_cross(p1: FloatArray, p2: FloatArray, q1: FloatArray, q2: FloatArray) -> bool:
    """True when two closed segments share a point (touching counts)."""

    def orient(a: FloatArray, b: FloatArray, c: FloatArray) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    def on_segment(a: FloatArray, b: FloatArray, c: FloatArray) -> bool:
        return bool(
            min(a[0], b[0]) - 1e-12 <= c[0] <= max(a[0], b[0]) + 1e-12
            and min(a[1], b[1]) - 1e-12 <= c[1] <= max(a[1], b[1]) + 1e-12
        )

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    if ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4)):
        return True
    eps = 1e-12
    return (
        (abs(d1) < eps and on_segment(q1, q2, p1))
        or (abs(d2) < eps and on_segment(q1, q2, p2))
        or (abs(d3) < eps and on_segment(p1, p2, q1))
        or (abs(d4) < eps and on_segment(p1, p2, q2))
    )


class Track(BaseModel):
    """A track file: `name`, `width_m`, `closed` and the centreline `points` in metres.

    Driving direction +1 follows the points in order, -1 goes against it. Corners are the
    vertices where the centreline turns, numbered 1..N in point order; stretch k is the
    straight piece that leads into corner k in point order (on an open track the last
    stretch, N+1, ends at the last point).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    width_m: float = 0.457
    closed: bool
    points: tuple[tuple[float, float], ...]

    _geo: _Geometry = PrivateAttr()

    @field_validator("width_m")
    @classmethod
    def _width_positive(cls, value: float) -> float:
        if not math.isfinite(value) or value <= 0:
            raise ValueError(f"must be a finite width in metres > 0 (got {value!r}); the felt is 0.457")
        return value

    @field_validator("points")
    @classmethod
    def _points_valid(cls, value: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
        if len(value) < 2:
            raise ValueError(f"needs at least 2 points [x, y] (got {len(value)})")
        for i, (x, y) in enumerate(value):
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"point {i} is [{x}, {y}]: coordinates must be finite numbers")
        for i in range(1, len(value)):
            if value[i] == value[i - 1]:
                raise ValueError(f"points {i - 1} and {i} are the same {list(value[i])}: remove one")
        return value

    @model_validator(mode="after")
    def _shape_valid(self) -> Track:
        pts = np.asarray(self.points, dtype=np.float64)
        if self.closed:
            if len(pts) < 3:
                raise ValueError(f"points: a closed track needs at least 3 points (got {len(pts)})")
            if np.array_equal(pts[0], pts[-1]):
                raise ValueError(
                    "points: a closed track must not repeat its first point at the end; "
                    "the loop closes by itself"
                )
        self._check_no_crossing(pts)
        self._geo = _Geometry(pts, self.closed)
        return self

    def _check_no_crossing(self, pts: FloatArray) -> None:
        ends = np.vstack([pts, pts[:1]]) if self.closed else pts
        n_seg = len(ends) - 1
        for i in range(n_seg):
            for j in range(i + 1, n_seg):
                adjacent = j == i + 1 or (self.closed and i == 0 and j == n_seg - 1)
                if adjacent:
                    continue
                if _segments_cross(ends[i], ends[i + 1], ends[j], ends[j + 1]):
                    raise ValueError(
                        f"points: the centreline crosses itself (segment {i} from "
                        f"{ends[i].tolist()} and segment {j} from {ends[j].tolist()}); "
                        "a track must not cross or touch itself"
                    )

    # ---- loading -------------------------------------------------------------------------

    @classmethod
    def from_data(cls, data: Any, source: str = "<track>") -> Track:
        """Validate a parsed JSON document; TrackError names the source, the field and the fix."""
        try:
            return cls.model_validate(data)
        except ValidationError as error:
            lines = []
            for item in error.errors():
                msg = item["msg"].removeprefix("Value error, ")
                # whole-model checks (loop closure, crossing) concern the points
                fallback = "points" if msg.startswith("points: ") else "(top level)"
                loc = ".".join(str(p) for p in item["loc"]) or fallback
                if item["type"] == "extra_forbidden":
                    msg = "unknown field; allowed: name, width_m, closed, points"
                elif item["type"] == "missing":
                    msg = "missing field"
                if loc == "points" and msg.startswith("points: "):
                    msg = msg.removeprefix("points: ")
                lines.append(f"{source}: {loc}: {msg}")
            raise TrackError("\n".join(lines)) from None

    @classmethod
    def load(cls, path: Path | str) -> Track:
        """Load a track JSON file; TrackError names the file and the bad field."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise TrackError(f"{path}: no such track file") from None
        except OSError as error:
            raise TrackError(f"{path}: cannot read: {error.strerror}") from None
        try:
            data = json.loads(text, parse_constant=lambda name: float(name))
        except json.JSONDecodeError as error:
            raise TrackError(f"{path}: not valid JSON: {error}") from None
        return cls.from_data(data, str(path))

    # ---- geometry ------------------------------------------------------------------------

    @property
    def length(self) -> float:
        """Centreline length in metres (including the closing stretch of a loop)."""
        return self._geo.length

    @property
    def corners(self) -> tuple[Corner, ...]:
        return self._geo.corners

    @property
    def stretches(self) -> tuple[Stretch, ...]:
        return self._geo.stretches

    @property
    def half_width(self) -> float:
        return self.width_m / 2.0

    @property
    def counter_clockwise(self) -> bool:
        """True when the points go round counter-clockwise (positive signed area)."""
        p = self._geo.vertices
        area = 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
        return area > 0

    def direction_for(self, clockwise: bool) -> int:
        """The driving direction (+1 point order, -1 against) that goes round clockwise or not."""
        return -1 if clockwise == self.counter_clockwise else 1

    def bounds(self, margin: float = 0.0) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the centreline plus half the width plus `margin`."""
        p = self._geo.vertices
        pad = self.half_width + margin
        return (
            float(p[:, 0].min() - pad),
            float(p[:, 1].min() - pad),
            float(p[:, 0].max() + pad),
            float(p[:, 1].max() + pad),
        )

    def segments(self) -> tuple[FloatArray, FloatArray]:
        """Start and end points of the centreline segments, each (m, 2)."""
        return self._geo.a, self._geo.b

    def nearest(self, x: float, y: float) -> TrackPoint:
        """The centreline point nearest to (x, y); lateral > 0 is left of the point order."""
        g = self._geo
        rel = np.array([x, y]) - g.a
        t = np.clip(np.einsum("ij,ij->i", rel, g.unit), 0.0, g.seg_len)
        foot = g.a + g.unit * t[:, None]
        dist = np.hypot(x - foot[:, 0], y - foot[:, 1])
        i = int(np.argmin(dist))
        cross = g.unit[i, 0] * rel[i, 1] - g.unit[i, 1] * rel[i, 0]
        lateral = float(dist[i]) if cross >= 0 else -float(dist[i])
        return TrackPoint(
            s=float(g.seg_s0[i] + t[i]),
            lateral=lateral,
            distance=float(dist[i]),
            segment=i,
            x=float(foot[i, 0]),
            y=float(foot[i, 1]),
        )

    def lateral_offset(self, x: float, y: float, direction: int = 1) -> float:
        """Signed distance from the centreline, > 0 to the left of the driving direction."""
        return self.nearest(x, y).lateral * (1 if direction >= 0 else -1)

    def progress(self, x: float, y: float, direction: int = 1) -> float:
        """Arc length driven along the centreline in `direction`, in [0, length)."""
        s = self.nearest(x, y).s
        if direction < 0:
            s = self.length - s
        return s % self.length if self.closed else s

    def on_track(self, x: float, y: float) -> bool:
        """True when the point (the rover centre) lies on the felt band."""
        return self.nearest(x, y).distance <= self.half_width

    def point_at(self, s: float, direction: int = 1) -> Pose:
        """The centreline point at arc length `s` driven in `direction`, heading along it."""
        g = self._geo
        s_fwd = (self.length - s) if direction < 0 else s
        if self.closed:
            s_fwd %= self.length
        else:
            s_fwd = min(max(s_fwd, 0.0), self.length)
        i = int(np.searchsorted(g.seg_s0, s_fwd, side="right") - 1)
        i = min(max(i, 0), len(g.seg_len) - 1)
        t = s_fwd - g.seg_s0[i]
        px, py = g.a[i] + g.unit[i] * t
        heading = math.atan2(g.unit[i, 1], g.unit[i, 0])
        if direction < 0:
            heading += math.pi
        return Pose(float(px), float(py), _wrap(heading))

    def stretch(self, number: int) -> Stretch:
        """Stretch `number` (1-based); TrackError when there is no such stretch."""
        if not 1 <= number <= len(self.stretches):
            raise TrackError(f"track {self.name!r} has stretches 1..{len(self.stretches)}, not {number}")
        return self.stretches[number - 1]

    def stretch_after(self, corner: int, direction: int = 1) -> int:
        """The number of the stretch the rover enters after passing `corner` in `direction`."""
        n = len(self.corners)
        if not 1 <= corner <= n:
            raise TrackError(f"track {self.name!r} has corners 1..{n}, not {corner}")
        if direction >= 0:
            nxt = corner + 1
            return (nxt - 1) % n + 1 if self.closed else nxt
        return corner

    def pose_on_stretch(self, number: int, direction: int = 1, fraction: float = 0.5) -> Pose:
        """A pose on the centreline of stretch `number`, `fraction` of its way in `direction`."""
        st = self.stretch(number)
        along = st.s0 + st.length * (fraction if direction >= 0 else 1.0 - fraction)
        x0, y0 = st.start
        x1, y1 = st.end
        t = (along - st.s0) / st.length
        heading = st.heading if direction >= 0 else st.heading + math.pi
        return Pose(x0 + (x1 - x0) * t, y0 + (y1 - y0) * t, _wrap(heading))

    def heading_error(self, pose: Pose, direction: int = 1) -> float:
        """Heading of the nearest segment in `direction` minus the pose heading, in (-pi, pi]."""
        g = self._geo
        i = self.nearest(pose.x, pose.y).segment
        heading = math.atan2(g.unit[i, 1], g.unit[i, 0]) + (math.pi if direction < 0 else 0.0)
        return _wrap(heading - pose.heading)


def _wrap(angle: float) -> float:
    """An angle folded into (-pi, pi]."""
    wrapped = math.remainder(angle, 2 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def wrap_angle(angle: float) -> float:
    """An angle in radians folded into (-pi, pi]."""
    return _wrap(angle)


def builtin_track(name: str) -> Track:
    """A track shipped with roverd: `training`, `testing` or `validation` (for choosing defaults)."""
    if name not in BUILTIN_TRACKS:
        raise TrackError(f"no built-in track {name!r}; use one of {', '.join(BUILTIN_TRACKS)}")
    resource = resources.files("roverd.sim").joinpath("tracks").joinpath(f"{name}.json")
    with resources.as_file(resource) as path:
        return Track.load(path)
