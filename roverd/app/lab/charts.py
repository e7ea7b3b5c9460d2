"""The report's two charts, drawn with cv2: each chart's geometry (axes, ranges, the pixel of
every mark) is a value the drawing uses and the tests check, so what a chart claims is tested.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from roverd.app.lab.training_set import TrainingSetResult

Image = npt.NDArray[np.uint8]
Colour = tuple[int, int, int]
Rect = tuple[int, int, int, int]  # x0, y0 (top), x1, y1 (bottom), in pixels

# BGR colours.
INK = (40, 40, 40)
GREY = (120, 120, 120)
GRID = (200, 200, 200)
FAIL = (30, 30, 220)
CURVE = (180, 90, 0)  # the fitness curve, blue
CASES = (60, 160, 40)  # a change of the cases, green
COACHING_COLOURS: dict[str, Colour] = {"needed": (60, 160, 40), "noise": (0, 140, 255),
                                       "agreeing": (205, 170, 150), "floor": FAIL}
PAD = 6  # pixels between the axes' frame and the data: no mark touches the frame


def text(image: Image, line: str, origin: tuple[int, int], scale: float, colour: Colour,
         thickness: int = 1) -> None:
    """`line` drawn at `origin` (its baseline's left end)."""
    cv2.putText(image, line, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thickness, cv2.LINE_AA)


def text_box(line: str, origin: tuple[int, int], scale: float, thickness: int = 1) -> Rect:
    """The pixels `text` covers when it draws `line` at `origin`."""
    (w, h), baseline = cv2.getTextSize(line, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
    return origin[0], origin[1] - h, origin[0] + w, origin[1] + baseline


def _nice(span: float) -> float:
    """The axis's top: `span` rounded up to 1, 2 or 5 times a power of ten."""
    if span <= 0:
        return 1.0
    power = 10.0 ** math.floor(math.log10(span))
    return next(k * power for k in (1, 2, 5, 10) if k * power >= span - 1e-12)


@dataclass(frozen=True)
class FitnessChart:
    """fitness_curve.png: the best fitness of each generation drawn (the whole run, evenly
    thinned, or the newest window of it, labelled so), ticks where the cases changed, and
    labelled generations (`marks`). The x-axis runs from the first point's generation to the
    last's, the y-axis from 0 to a round value at or above the largest fitness."""

    generations: tuple[int, ...]  # the generation of each point, increasing
    fitness: tuple[float, ...]
    total: int  # generations the run evolved
    case_changes: tuple[int, ...] = ()  # first generations evolved on changed cases
    marks: tuple[tuple[int, str], ...] = ()
    size: tuple[int, int] = (720, 420)
    margins: tuple[int, int, int, int] = (60, 24, 62, 48)  # left, right, top, bottom

    @classmethod
    def of(cls, result: TrainingSetResult) -> FitnessChart:
        generations = result.fitness_generations or tuple(range(1, len(result.fitness_curve) + 1))
        marks: tuple[tuple[int, str], ...] = ()
        if result.generations_while_training:
            marks = ((result.generations_while_training, f"all {sum(result.case_counts)} cases in"),)
        return cls(generations, result.fitness_curve, result.generations, result.case_changes, marks)

    @property
    def plot(self) -> Rect:
        """The axes' rectangle in pixels."""
        w, h = self.size
        left, right, top, bottom = self.margins
        return left, top, w - right, h - bottom

    @property
    def x_range(self) -> tuple[int, int]:
        """The generations at the axis's ends: the first and the last point's."""
        if not self.generations:
            return 0, 1
        first, last = self.generations[0], self.generations[-1]
        return first, max(last, first + 1)

    @property
    def y_range(self) -> tuple[float, float]:
        """Fitness at the axis's bottom and top: 0 (or below the least) to a round value at
        or above the largest."""
        low = min(0.0, min(self.fitness, default=0.0))
        return low, low + _nice(max(self.fitness, default=1.0) - low)

    @property
    def whole(self) -> bool:
        """The points span the whole run, from generation 1 to the last at their stride."""
        g = self.generations
        return bool(g) and g[0] <= self.stride and self.total - g[-1] < self.stride

    @property
    def stride(self) -> int:
        """Generations between drawn points (1: every generation is drawn)."""
        steps = np.diff(self.generations)
        return int(steps.max()) if len(steps) else 1

    def px(self, generation: float, fitness: float) -> tuple[int, int]:
        """The pixel of a point (inside the axes' frame by PAD)."""
        x0, y0, x1, y1 = self.plot
        (g0, g1), (f0, f1) = self.x_range, self.y_range
        return (round(x0 + PAD + (x1 - x0 - 2 * PAD) * (generation - g0) / (g1 - g0)),
                round(y1 - PAD - (y1 - y0 - 2 * PAD) * (fitness - f0) / (f1 - f0)))

    def points(self) -> list[tuple[int, int]]:
        """The curve's pixels, one a drawn point."""
        return [self.px(g, f) for g, f in zip(self.generations, self.fitness, strict=True)]

    def x_ticks(self) -> list[tuple[int, str]]:
        """The x-axis's labelled ticks (pixel column, label): both ends of the range, and the
        round generations between them that leave room for their labels."""
        g0, g1 = self.x_range
        ends = [(self.px(g, 0)[0], f"{g:,}") for g in (g0, g1)]
        step = max(1, int(_nice((g1 - g0) / 5)))
        inner = [(self.px(g, 0)[0], f"{g:,}") for g in range(math.ceil(g0 / step) * step, g1, step)]
        return sorted(ends + [t for t in inner if min(abs(t[0] - e[0]) for e in ends) > 50])

    def changes_shown(self) -> list[int]:
        """The case changes inside the x range (their first generations)."""
        g0, g1 = self.x_range
        return sorted({g for g in self.case_changes if g0 <= g <= g1})

    def change_ticks(self) -> list[int]:
        """The pixel columns of the case changes inside the x range."""
        return sorted({self.px(g, 0)[0] for g in self.changes_shown()})

    def mark_lines(self) -> list[tuple[int, str]]:
        """The labelled generations inside the x range: (pixel column, label)."""
        g0, g1 = self.x_range
        return [(self.px(g, 0)[0], label) for g, label in self.marks if g0 <= g <= g1]

    def shown(self) -> str:
        """What the x-axis holds: the whole run or a window of it, and how it is thinned."""
        if not self.generations:
            return "no generation evolved"
        g0, g1 = self.x_range
        shown = (f"all {self.total:,} generations" if self.whole
                 else f"generations {g0:,}-{g1:,} of {self.total:,}")
        return shown + (f", a point every {self.stride}" if self.stride > 1 else "")


def draw_fitness_curve(chart: FitnessChart) -> Image:
    """fitness_curve.png as `chart` lays it out."""
    w, h = chart.size
    img = np.full((h, w, 3), 255, np.uint8)
    x0, y0, x1, y1 = chart.plot
    g0, (f0, f1) = chart.x_range[0], chart.y_range
    for k in range(6):
        f = f0 + (f1 - f0) * k / 5
        y = chart.px(g0, f)[1]
        cv2.line(img, (x0, y), (x1, y), GRID, 1)
        text(img, f"{f:.2f}", (8, y + 4), 0.4, INK)
    for x, label in chart.x_ticks():
        cv2.line(img, (x, y1), (x, y1 + 4), INK, 1)
        half = (text_box(label, (0, 0), 0.4)[2]) // 2
        text(img, label, (min(max(x - half, 0), w - 2 * half - 1), y1 + 18), 0.4, INK)
    cv2.rectangle(img, (x0, y0), (x1, y1), INK, 1)
    for x, label in chart.mark_lines():
        cv2.line(img, (x, y0 + 1), (x, y1 - 1), GRID, 1)
        text(img, label, (min(x + 3, x1 - text_box(label, (0, 0), 0.4)[2] - 3), y0 + 14), 0.4, GREY)
    for x in chart.change_ticks():
        cv2.line(img, (x, y1 - PAD + 2), (x, y1 - PAD - 4), CASES, 1)
    points = chart.points()
    if points:
        cv2.polylines(img, [np.array(points, np.int32)], False, CURVE, 2, cv2.LINE_AA)
    text(img, f"best fitness per generation (lower is better): {chart.shown()}", (x0, 18), 0.5, INK)
    changes = len(chart.changes_shown())
    text(img, f"green ticks at the bottom ({changes}): the cases changed; the fitness is then measured "
         "on them anew,", (x0, 36), 0.4, GREY)
    text(img, "so it can rise (a controller is swapped in only for a better one on the same cases)",
         (x0, 52), 0.4, GREY)
    text(img, "generation", (x0 + (x1 - x0) // 2 - 40, h - 8), 0.45, INK)
    return img


@dataclass(frozen=True)
class CoachingChart:
    """interventions.png's marks in presses and the y-axis that holds them all: per pass the
    presses as a bar stacked needed (bottom), noise, agreeing, and the floor as a line; the
    counts are written under the axis."""

    needed: tuple[int, ...]
    noise: tuple[int, ...]
    agreeing: tuple[int, ...]
    floor: tuple[int, ...] = ()  # empty: not measured
    size: tuple[int, int] = (720, 380)
    margins: tuple[int, int, int, int] = (60, 20, 58, 48)  # left, right, top, bottom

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
    def plot(self) -> Rect:
        """The axes' rectangle in pixels: x0, y0 (top), x1, y1 (bottom, the value 0)."""
        w, h = self.size
        left, right, top, bottom = self.margins
        return left, top, w - right, h - bottom

    def row(self, value: float) -> int:
        """The pixel row of `value` presses."""
        _x0, y0, _x1, y1 = self.plot
        return round(y1 - (y1 - y0) * value / self.y_max)

    def columns(self, i: int) -> tuple[int, int]:
        """The pixel columns of pass `i`'s bar."""
        x0, _y0, x1, _y1 = self.plot
        slot = (x1 - x0) / max(len(self.needed), 1)
        return int(x0 + slot * i + slot * 0.25), int(x0 + slot * (i + 1) - slot * 0.25)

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

    def pass_labels(self, i: int) -> list[tuple[str, tuple[int, int]]]:
        """Pass `i`'s lines under the axis and their origins: its presses, and its floor."""
        bx0, bx1 = self.columns(i)
        lines = [f"pass {i + 1}: {self.presses[i]} presses"]
        if i < len(self.floor):
            lines.append(f"floor {self.floor[i]}")
        _x0, _y0, _x1, y1 = self.plot
        out = []
        for k, line in enumerate(lines):
            width = text_box(line, (0, 0), 0.4)[2]
            out.append((line, ((bx0 + bx1 - width) // 2, y1 + 16 + 15 * k)))
        return out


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
        text(img, f"{v:g}", (15, y + 4), 0.4, INK)
    cv2.rectangle(img, (x0, y0), (x1, y1), INK, 1)
    rows: dict[tuple[str, int], int] = {(what, i): row for what, i, row in chart.marks()}
    for i in range(len(chart.presses)):
        bx0, bx1 = chart.columns(i)
        below = y1
        for what in ("needed", "noise", "agreeing"):
            row = rows[(what, i)]
            if row < below:
                cv2.rectangle(img, (bx0, row), (bx1, below - 1), COACHING_COLOURS[what], -1)
            below = row
        if ("floor", i) in rows:  # 2 px thick: a floor of 0 is drawn just above the axis
            y = min(max(rows[("floor", i)], y0 + 2), y1 - 2)
            cv2.line(img, (bx0 - 8, y), (bx1 + 8, y), COACHING_COLOURS["floor"], 2)
        for line, origin in chart.pass_labels(i):
            text(img, line, origin, 0.4, INK)
    text(img, "presses", (4, y0 - 8), 0.4, INK)
    text(img, "operator presses per coaching pass (training track, rover driving)", (x0, 18), 0.5, INK)
    text(img, f"{steps} steps watched; green: needed (rover off the rule, press on it); orange: noise",
         (x0, 34), 0.4, GREY)
    text(img, "(press off the rule); blue-grey: agreeing; red: floor (a rover driving the rule)",
         (x0, 50), 0.4, GREY)
    return img

