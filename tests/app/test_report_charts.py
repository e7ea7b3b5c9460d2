"""The report's charts and pictures claim what they draw: each axis's range against the data,
every mark inside its axes (by the chart's own geometry and by the image's pixels), and each
region's number explained."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pytest

from roverd.app.lab.charts import (
    CASES,
    COACHING_COLOURS,
    CURVE,
    CoachingChart,
    FitnessChart,
    Image,
    Rect,
    draw_fitness_curve,
    draw_interventions,
    text_box,
)
from roverd.app.lab.pictures import LEGEND_HEADER, REGION, RegionPicture, draw_regions
from roverd.app.state.fitness_history import FitnessHistory


def pixels_of(image: Image, colour: Sequence[int], tolerance: int = 0) -> npt.NDArray[np.bool_]:
    """Where `image` is `colour`, each channel within `tolerance`."""
    diff = np.abs(image.astype(np.int16) - np.asarray(colour, np.int16)).max(axis=2)
    return np.asarray(diff <= tolerance)


def outside(mask: npt.NDArray[np.bool_], rect: Rect) -> int:
    """The pixels of `mask` outside `rect` (its edges included in it)."""
    x0, y0, x1, y1 = rect
    inner = np.zeros_like(mask)
    inner[y0 : y1 + 1, x0 : x1 + 1] = True
    return int((mask & ~inner).sum())


def within(box: Rect, rect: Rect) -> bool:
    return rect[0] <= box[0] and rect[1] <= box[1] and box[2] <= rect[2] and box[3] <= rect[3]


def inside(chart: CoachingChart) -> bool:
    _x0, top, _x1, bottom = chart.plot
    return all(top <= row <= bottom for _what, _i, row in chart.marks())


def test_the_axis_holds_a_floor_above_every_bar() -> None:
    """A floor larger than the presses (a rover better than the rule pressed less than the
    person's noise) stays on the axis: the axis's top is the largest mark, not the largest bar."""
    chart = CoachingChart(needed=(11, 7, 3), noise=(1, 3, 2), agreeing=(0, 0, 0), floor=(13, 14, 37))
    assert chart.y_max >= 37 and chart.y_max >= max(chart.presses)
    assert inside(chart)
    _x0, top, _x1, _bottom = chart.plot
    assert min(row for what, _i, row in chart.marks() if what == "floor") >= top
    assert {what for what, _i, _row in chart.marks()} == {"needed", "noise", "agreeing", "floor"}


def test_every_mark_of_any_figures_is_inside_and_drawn() -> None:
    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(1, 6))
        needed, noise, agreeing, floor = (tuple(int(v) for v in rng.integers(0, 80, n)) for _ in range(4))
        chart = CoachingChart(needed, noise, agreeing, floor[: int(rng.integers(0, n + 1))])
        assert inside(chart), chart
    chart = CoachingChart((4, 2), (9, 8), (0, 0), (30, 31))
    image = draw_interventions(chart, 240)
    x0, _top, x1, _bottom = chart.plot
    for what, _i, row in chart.marks():
        if what == "floor":  # the red line is there, on its row
            assert (image[row, x0:x1] == COACHING_COLOURS["floor"]).all(axis=1).any()
    assert image.shape[:2] == (chart.size[1], chart.size[0])


def test_no_floor_measured_draws_no_floor() -> None:
    chart = CoachingChart((3,), (2,), (0,))
    assert [what for what, _i, _row in chart.marks()] == ["needed", "noise", "agreeing"]
    assert chart.y_max == 5 and inside(chart)
    assert [line for line, _at in chart.pass_labels(0)] == ["pass 1: 5 presses"]


def daemon_history(total: int, seed: int = 3) -> FitnessHistory:
    """The daemon's record of a `total`-generation run, fed as its learning loop feeds it: a
    report per 10-generation chunk with the state's tail (at most its last 1,000)."""
    rng = np.random.default_rng(seed)
    bests = np.clip(0.9 - np.cumsum(rng.exponential(1e-4, total)) + rng.normal(0, 0.01, total), 0.05, 1)
    history = FitnessHistory()
    for generation in range(10, total + 1, 10):
        history.extend("lineage", generation, list(bests[max(0, generation - 1000) : generation]))
    return history


def check_fitness_chart(chart: FitnessChart) -> None:
    """The curve chart's claims: its axes span the data, and every mark is inside them."""
    g0, g1 = chart.x_range
    f0, f1 = chart.y_range
    assert (g0, g1) == (chart.generations[0], chart.generations[-1])
    assert f0 <= min(chart.fitness) and max(chart.fitness) <= f1 <= 2 * max(chart.fitness)
    ticks = chart.x_ticks()
    assert ticks[0][1] == f"{g0:,}" and ticks[-1][1] == f"{g1:,}"  # the axis's ends are labelled
    plot = chart.plot
    points = chart.points()
    assert len(points) == len(chart.fitness)
    assert all(plot[0] < x < plot[2] and plot[1] < y < plot[3] for x, y in points)
    assert all(plot[0] <= x <= plot[2] for x, _label in ticks)
    assert all(plot[0] < x < plot[2] for x in chart.change_ticks())
    assert all(plot[0] < x < plot[2] for x, _label in chart.mark_lines())
    image = draw_fitness_curve(chart)
    assert image.shape[:2] == chart.size[::-1]
    curve = pixels_of(image, CURVE, 40)
    assert curve.sum() > len(set(x for x, _y in points))  # the curve is drawn ...
    assert outside(curve, plot) == 0  # ... inside the axes
    assert outside(pixels_of(image, CASES, 40), plot) == 0
    # it reaches the axis's ends: the data's first and last generations
    columns = np.flatnonzero(curve.any(axis=0))
    assert abs(int(columns[0]) - points[0][0]) <= 2 and abs(int(columns[-1]) - points[-1][0]) <= 2


def test_the_fitness_curve_is_the_whole_run_on_an_axis_that_spans_it() -> None:
    """34,390 generations (`roverd sim --seed 1` once evolved as many): the daemon's history
    keeps them all, evenly thinned, and the chart says so; not the last 1,000 under 0-1000."""
    history = daemon_history(34_390)
    changes = (450, 2_000, 20_000, 34_000)
    chart = FitnessChart(tuple(history.generations), tuple(history.fitness), 34_390, changes,
                         ((1_940, "all 75 cases in"),))
    assert history.stride == 8 and chart.stride == 8
    assert chart.whole and chart.x_range[0] == 1 and chart.x_range[1] > 34_390 - 8
    assert chart.shown() == "all 34,390 generations, a point every 8"
    assert len(chart.change_ticks()) == 4 and len(chart.mark_lines()) == 1
    check_fitness_chart(chart)


def test_a_window_of_the_run_is_labelled_as_one() -> None:
    values = tuple(float(v) for v in np.linspace(0.45, 0.6, 1000))
    chart = FitnessChart(tuple(range(33_391, 34_391)), values, 34_390, (100, 33_500), ((1_940, "in"),))
    assert not chart.whole
    assert chart.shown() == "generations 33,391-34,390 of 34,390"
    assert len(chart.change_ticks()) == 1 and chart.mark_lines() == []  # only what is on the axis
    check_fitness_chart(chart)
    short = FitnessChart((1, 2, 3), (0.9, 0.7, 0.7), 3)
    assert short.whole and short.shown() == "all 3 generations" and short.y_range == (0.0, 1.0)
    check_fitness_chart(short)


@pytest.mark.parametrize("seed", range(40))
def test_every_coaching_mark_is_drawn_inside_the_axes(seed: int) -> None:
    """By the pixels: no bar or floor line outside the axes, whatever the figures; each pass's
    counts written under its own bar."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 6))
    needed, noise, agreeing, floor = (tuple(int(v) for v in rng.integers(0, 60, n)) for _ in range(4))
    chart = CoachingChart(needed, noise, agreeing, floor[: int(rng.integers(0, n + 1))])
    image = draw_interventions(chart, 240)
    for what, colour in COACHING_COLOURS.items():
        assert outside(pixels_of(image, colour), chart.plot) == 0, what
    x0, _y0, x1, y1 = chart.plot
    for i in range(n):
        labels = chart.pass_labels(i)
        assert labels[0][0] == f"pass {i + 1}: {chart.presses[i]} presses"
        floor_line = [f"floor {chart.floor[i]}"] if i < len(chart.floor) else []
        assert [line for line, _at in labels[1:]] == floor_line
        slot = (x0 + (x1 - x0) * i // n, y1 + 1, x0 + (x1 - x0) * (i + 1) // n, chart.size[1])
        for line, at in labels:  # under the axis, in its own pass's slot, on the picture
            assert within(text_box(line, at, 0.4), slot), (line, slot)
    if any(needed):
        assert pixels_of(image, COACHING_COLOURS["needed"]).any()


FRAME = np.full((480, 640, 3), 90, np.uint8)


def test_the_regions_picture_numbers_each_box_inside_the_frame_and_explains_it() -> None:
    """Boxes at the frame's right and bottom edges keep their numbers inside the frame; the
    legend has one line per region saying where it is, what it looks at and its road."""
    boxes = ((620, 380, 640, 460), (360, 60, 480, 140), (0, 240, 120, 320), (500, 460, 620, 480),
             (0, 0, 20, 20), *((x, 200, x + 40, 240) for x in range(160, 360, 50)), (620, 460, 640, 480))
    values = (1.0, 0.08, 0.48, 0.99, 0.5, 0.1, 0.2, 0.3, 0.4, 0.5, 1.0)
    picture = RegionPicture(boxes, values)
    image = draw_regions(FRAME, boxes, values)
    assert image.shape[:2] == picture.size[::-1] and image.shape[0] > 480
    frame_rect = (0, 0, 639, 479)
    for i, box in enumerate(boxes):
        label, origin, tag = picture.tag(i)
        assert label == str(i + 1)
        assert within(text_box(label, origin, 0.45), (tag[0], tag[1], tag[2], tag[3]))
        assert within(tag, (0, 0, 640, 480))  # inside the frame, never cut off
        # on its box: the tag overlaps the box it names
        assert tag[0] < box[2] and box[0] < tag[2] and tag[1] < box[3] and box[1] < tag[3]
        line, at = picture.legend_line(i)
        assert line.split()[0] == str(i + 1) and f"road {values[i]:.2f}" in line
        assert f"x {box[0]}-{box[2]}, y {box[1]}-{box[3]}" in line
        assert within(text_box(line, at, picture.scale()), (0, 480, *picture.size))
    assert "number is its index" in LEGEND_HEADER[0]
    assert outside(pixels_of(image, REGION), frame_rect) == 0
    assert picture.legend_line(0)[0].endswith("near right; road 1.00")
    assert picture.legend_line(1)[0].endswith("far centre; road 0.08")


def test_thirty_two_regions_take_two_columns_inside_the_picture() -> None:
    boxes = tuple((x, y, x + 20, y + 20) for y in (0, 460) for x in range(0, 640, 40))
    picture = RegionPicture(boxes, tuple(0.5 for _ in boxes))
    assert picture.columns == 2
    image = draw_regions(FRAME, boxes, picture.values)
    lines = [picture.legend_line(i) for i in range(len(boxes))]
    boxes_drawn = [text_box(line, at, picture.scale()) for line, at in lines]
    assert all(within(b, (0, 480, *picture.size)) for b in boxes_drawn)
    for a, b in itertools.pairwise(boxes_drawn):  # no line over another
        assert a[3] <= b[1] or b[0] >= a[2] or a[0] >= b[2]
    assert outside(pixels_of(image, REGION), (0, 0, 639, 479)) == 0
