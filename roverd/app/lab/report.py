"""The report of one simulated training set: report.md plus PNGs drawn with cv2 (no plotting library)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt

from roverd.errors import InputError
from roverd.sim.track import Track

if TYPE_CHECKING:
    from roverd.app.lab.training_set import TrainingSetResult

Image = npt.NDArray[np.uint8]

# BGR colours.
FELT = (235, 206, 135)  # sky-blue felt
FLOOR = (222, 222, 222)
INK = (40, 40, 40)
GRID = (200, 200, 200)
FAIL = (30, 30, 220)
LAP_COLOURS = ((0, 140, 255), (60, 160, 40))  # first lap orange, second green
REGION = (0, 255, 255)

FRAME_FILE = "frame_regions.png"
CURVE_FILE = "fitness_curve.png"
MAP_FILE = "track_map.png"
COACHING_FILE = "interventions.png"


def _text(
    image: Image,
    text: str,
    origin: tuple[int, int],
    scale: float,
    colour: tuple[int, int, int],
    thickness: int = 1,
) -> None:
    cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thickness, cv2.LINE_AA)


def draw_regions(frame_bgr: Image, boxes: npt.ArrayLike, values: Sequence[float] | None = None) -> Image:
    """A copy of the frame with each region's box (and its road probability, if given) drawn."""
    out = np.ascontiguousarray(frame_bgr.copy())
    b = np.asarray(boxes, dtype=np.int64).reshape(-1, 4)
    for i, (x0, y0, x1, y1) in enumerate(b):
        cv2.rectangle(out, (int(x0), int(y0)), (int(x1) - 1, int(y1) - 1), REGION, 2)
        if values is not None:
            label = f"{values[i]:.2f}"
            origin = (int(x0) + 3, int(y0) + 14)
            _text(out, label, origin, 0.4, (0, 0, 0), 3)  # dark outline, then the label on it
            _text(out, label, origin, 0.4, REGION)
    return out


def draw_fitness_curve(
    curve: Sequence[float],
    marks: Sequence[tuple[int, str]] = (),
    size: tuple[int, int] = (720, 400),
) -> Image:
    """Best fitness per generation (minimised, 0..1) as a line chart; `marks` are labelled generations."""
    w, h = size
    left, right, top, bottom = 60, 20, 30, 45
    img = np.full((h, w, 3), 255, np.uint8)
    pw, ph = w - left - right, h - top - bottom
    n = max(len(curve), 1)
    hi = max(max(curve, default=1.0), 1e-6)
    hi = min(1.0, math.ceil(hi * 10) / 10) if hi <= 1.0 else hi

    def px(g: float, f: float) -> tuple[int, int]:
        return int(left + pw * g / max(n, 1)), int(top + ph * (1 - f / hi))

    for k in range(6):
        f = hi * k / 5
        y = px(0, f)[1]
        cv2.line(img, (left, y), (left + pw, y), GRID, 1)
        _text(img, f"{f:.2f}", (5, y + 4), 0.4, INK)
    for k in range(6):
        g = round(n * k / 5)
        x = px(g, 0)[0]
        cv2.line(img, (x, top + ph), (x, top + ph + 4), INK, 1)
        _text(img, str(g), (x - 10, top + ph + 18), 0.4, INK)
    cv2.rectangle(img, (left, top), (left + pw, top + ph), INK, 1)
    for gen, label in marks:
        x = px(gen, 0)[0]
        cv2.line(img, (x, top), (x, top + ph), (160, 160, 160), 1)
        _text(img, label, (x + 3, top + 12), 0.4, (120, 120, 120))
    if curve:
        pts = np.array([px(i + 1, f) for i, f in enumerate(curve)], np.int32)
        cv2.polylines(img, [pts], False, (180, 90, 0), 2, cv2.LINE_AA)
    _text(img, "best fitness (lower is better) per generation", (left, 20), 0.5, INK)
    _text(img, "generation", (left + pw // 2 - 40, h - 8), 0.45, INK)
    return img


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
        _text(img, str(corner.number), (cx + 10, cy - 10), 0.5, FAIL if bad else INK, 2 if bad else 1)
    return img


@dataclass(frozen=True)
class CoachingChart:
    """interventions.png's marks in presses and the y-axis that holds them all: per pass the
    presses as a bar stacked needed (bottom), noise, agreeing, and the floor as a line."""

    needed: tuple[int, ...]
    noise: tuple[int, ...]
    agreeing: tuple[int, ...]
    floor: tuple[int, ...] = ()  # empty: not measured
    size: tuple[int, int] = (720, 380)
    margins: tuple[int, int, int, int] = (60, 20, 58, 45)  # left, right, top, bottom

    @classmethod
    def of(cls, result: TrainingSetResult) -> CoachingChart:
        return cls(result.coaching_needed, result.coaching_noise, result.coaching_agreeing,
                   result.coaching_floor)

    @property
    def presses(self) -> tuple[int, ...]:
        return tuple(n + o + a for n, o, a in zip(self.needed, self.noise, self.agreeing, strict=True))

    @property
    def y_max(self) -> int:
        """The axis's top in presses: the largest mark, rounded up to a multiple of 5."""
        largest = max((*self.presses, *self.floor), default=0)
        return max(5, math.ceil(largest / 5) * 5)

    @property
    def plot(self) -> tuple[int, int, int, int]:
        """The axes' rectangle in pixels: x0, y0 (top), x1, y1 (bottom, the value 0)."""
        w, h = self.size
        left, right, top, bottom = self.margins
        return left, top, w - right, h - bottom

    def row(self, value: float) -> int:
        """The pixel row of `value` presses."""
        _x0, y0, _x1, y1 = self.plot
        return round(y1 - (y1 - y0) * value / self.y_max)

    def marks(self) -> list[tuple[str, int, int]]:
        """Every mark drawn: (what, pass index, pixel row of its top)."""
        out: list[tuple[str, int, int]] = []
        bars = zip(self.needed, self.noise, self.agreeing, strict=True)
        for i, (needed, noise, agreeing) in enumerate(bars):
            out += [("needed", i, self.row(needed)), ("noise", i, self.row(needed + noise)),
                    ("agreeing", i, self.row(needed + noise + agreeing))]
            if i < len(self.floor):
                out.append(("floor", i, self.row(self.floor[i])))
        return out


COACHING_COLOURS = {"needed": (60, 160, 40), "noise": (0, 140, 255), "agreeing": (180, 180, 180),
                    "floor": FAIL}


def draw_interventions(chart: CoachingChart, steps: int) -> Image:
    """Presses per coaching pass, stacked needed / noise / agreeing, with the floor (the same
    person coaching a rover that drives the noise-free rule) as a red line on each bar."""
    w, h = chart.size
    img = np.full((h, w, 3), 255, np.uint8)
    x0, y0, x1, y1 = chart.plot
    for k in range(6):
        v = chart.y_max * k / 5
        y = chart.row(v)
        cv2.line(img, (x0, y), (x1, y), GRID, 1)
        _text(img, f"{v:g}", (15, y + 4), 0.4, INK)
    cv2.rectangle(img, (x0, y0), (x1, y1), INK, 1)
    n = max(len(chart.needed), 1)
    slot = (x1 - x0) / n
    rows: dict[tuple[str, int], int] = {(what, i): row for what, i, row in chart.marks()}
    for i, presses in enumerate(chart.presses):
        bx0 = int(x0 + slot * i + slot * 0.25)
        bx1 = int(x0 + slot * (i + 1) - slot * 0.25)
        below = y1
        for what in ("needed", "noise", "agreeing"):
            row = rows[(what, i)]
            if row < below:
                cv2.rectangle(img, (bx0, row), (bx1, below), COACHING_COLOURS[what], -1)
            below = row
        _text(img, str(presses), (bx0 + 4, max(y0 + 12, below - 6)), 0.45, INK)
        if ("floor", i) in rows:
            cv2.line(img, (bx0 - 8, rows[("floor", i)]), (bx1 + 8, rows[("floor", i)]),
                     COACHING_COLOURS["floor"], 2)
        _text(img, f"pass {i + 1}", ((bx0 + bx1) // 2 - 22, y1 + 18), 0.4, INK)
    grey = (120, 120, 120)
    _text(img, "operator presses per coaching pass (training track, rover driving)", (x0, 18), 0.5, INK)
    _text(img, f"{steps} steps watched; green: needed (rover off the rule, press on it)", (x0, 34), 0.4, grey)
    _text(img, "orange: noise (press off the rule); red: floor (rover driving the rule)", (x0, 50), 0.4, grey)
    return img


def _write_png(path: Path, image: Image) -> None:
    if not cv2.imwrite(str(path), image):
        raise InputError(f"{path}: could not write the image; check the directory is writable")


def render_markdown(result: TrainingSetResult) -> str:
    """report.md for a training set."""
    r = result
    laps = "\n".join(
        f"| {lap.direction} | {len(lap.passed)} / {len(lap.passed) + len(lap.failed)} | "
        f"{', '.join(f'{c} ({why})' for c, why in lap.failed) or 'none'} | {lap.decisions} |"
        for lap in r.laps
    )
    boxes = "\n".join(f"| {i + 1} | {b[0]} | {b[1]} | {b[2]} | {b[3]} |" for i, b in enumerate(r.boxes))
    presses_detail = (f"{r.teacher_steps} demonstration steps from {r.demonstration_presses} "
                      f"presses held, {sum(r.interventions)} coaching presses")
    coaching = ""
    floors = ", ".join(map(str, r.coaching_floor))
    floor = (f"the same person coaching a rover that drives the rule pressed {floors} times "
             "(the floor)." if r.coaching_floor else "the floor was not measured.")
    if r.interventions:
        coaching = f"""
## Coaching

After the first controller, the operator (a person with a mean reaction time of
{r.reaction_s:g} s) followed the rover over {len(r.interventions)} passes of the training
track and pressed where its own judgement differed from the step the rover began:
{", ".join(map(str, r.interventions))} presses, each held while the judgement agreed.
Against the noise-free rule at the moment each press reacts to, {", ".join(map(str, r.coaching_needed))}
were needed (the rover's step was off the rule where it began, the press on it),
{", ".join(map(str, r.coaching_noise))} were noise (the press off the rule) and
{", ".join(map(str, r.coaching_agreeing))} agreeing (a right step the scene changed under);
{floor} What a press drives is stored as a correction and the steps the
rover drove while watched as approvals; evolution ran on through the passes, each better
controller swapped in as it landed. The test laps below are unaided.

![interventions per coaching pass]({COACHING_FILE})
"""
    return f"""# roverd sim: {r.regions} on `{r.track}`, seed {r.seed}

Score: **{r.corners_passed} of {r.corners_total} corners** ({100 * r.success:.2f} %).

| | |
|---|---|
| regions | {r.regions} ({len(r.boxes)} boxes, weights {r.weights}) |
| generations | {r.generations} ({r.generations_while_training} while training cases still arrived) |
| best fitness (Algorithm 2, lower is better) | {r.best_fitness:.4f} |
| coverage of the frame | {100 * r.coverage:.1f} % |
| share of region area in the middle third | {100 * r.middle_third:.1f} % |
| road samples | {r.road_samples} |
| training cases (F, L, R) | {", ".join(str(c) for c in r.case_counts)} |
| evolution started at | {r.evolution_started_at} cases |
| learning profile | {r.profile} |
| operator presses | {r.presses} ({presses_detail}) |
| operator time | {r.teaching_minutes:.1f} simulated minutes |
| coached cases kept | {r.corrections_kept} corrections |
| wall time | {r.seconds:.1f} s (learning after the last case {r.learning_seconds:.2f} s) |
{coaching}
## Test laps (thesis 4.2.3)

Started midway between corners 3 and 4; a failed corner is skipped by placing the rover
centred on the stretch after it.

| lap | corners passed | failed corners (why) | decisions |
|---|---|---|---|
{laps}

![track map]({MAP_FILE})

Orange: first lap, green: second lap; a dot marks each start or re-placement; failed
corners are circled in red.

## Evolved regions

![camera frame with the evolved regions]({FRAME_FILE})

| region | x0 | y0 | x1 | y1 |
|---|---|---|---|---|
{boxes}

## Evolution

![fitness curve]({CURVE_FILE})

The controller is saved as `controller.json`; every number above is in `result.json`.
"""


def write_report(
    result: TrainingSetResult,
    out: Path | str,
    track: Track,
    frame_bgr: Image | None = None,
    region_values: Sequence[float] | None = None,
) -> Path:
    """Write report.md, result.json, controller.json and the PNGs into `out`; returns report.md."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(f"{out}: cannot create the report directory: {error.strerror}") from None
    marks = []
    if result.generations_while_training:
        marks.append((result.generations_while_training, f"all {sum(result.case_counts)} cases in"))
    if result.interventions:
        _write_png(
            out / COACHING_FILE,
            draw_interventions(CoachingChart.of(result), result.coaching_steps),
        )
    _write_png(out / CURVE_FILE, draw_fitness_curve(result.fitness_curve, marks))
    paths = [lap.path for lap in result.laps]
    failed = [c for lap in result.laps for c, _ in lap.failed]
    _write_png(out / MAP_FILE, draw_track_map(track, paths, failed))
    if frame_bgr is not None:
        _write_png(out / FRAME_FILE, draw_regions(frame_bgr, result.boxes, region_values))
    (out / "controller.json").write_text(result.controller_json, encoding="utf-8")
    (out / "result.json").write_text(json.dumps(result.to_dict(full=True), indent=2) + "\n", encoding="utf-8")
    report = out / "report.md"
    report.write_text(render_markdown(result), encoding="utf-8")
    return report
