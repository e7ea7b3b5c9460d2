"""Region probabilities: roverd's exact method against Algorithm 1 as written (cv2 backprojection)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from roverd.core.regions import CELL, RegionLayout, fixed_boxes, static_tiles
from roverd.core.vision import (
    HistogramSpec,
    RoadLibrary,
    region_probabilities_as_written,
    sample_box,
)
from roverd.errors import InputError, RoverError

SPECS = [
    HistogramSpec(),
    HistogramSpec("bgr", (0, 1, 2), (8, 8, 8), ((0, 256), (0, 256), (0, 256))),
    HistogramSpec("hsv", (0, 1, 2), (6, 4, 5), ((0, 180), (20, 256), (40, 256))),
    HistogramSpec("gray", (0,), (16,), ((0, 256),)),
    HistogramSpec("lab", (1, 2), (10, 12), ((30, 220), (0, 256))),
    HistogramSpec("ycrcb", (2,), (7,), ((50, 170),)),
]


def felt_frame(rng: np.random.Generator, h: int = 480, w: int = 640) -> np.ndarray:
    """A frame with a blue band (road) on a noisy brown floor."""
    frame = rng.integers(0, 256, (h, w, 3), dtype=np.uint8) // 4 + np.uint8(60)
    x0 = int(rng.integers(0, w // 2))
    frame[h // 3 :, x0 : x0 + w // 3] = (200, 150, 70)
    noise = rng.integers(0, 30, frame.shape, dtype=np.uint8)
    return np.asarray(frame + noise, dtype=np.uint8)


def library_for(spec: HistogramSpec, rng: np.random.Generator, k: int) -> RoadLibrary:
    library = RoadLibrary(spec, capacity=30)
    for _ in range(k):
        library.add_sample(felt_frame(rng))
    library.add_patch(rng.integers(0, 256, (50, 50, 3), dtype=np.uint8))
    return library


box_strategy = st.tuples(
    st.integers(-100, 700), st.integers(-100, 540), st.integers(1, 400), st.integers(1, 300)
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    spec_index=st.integers(0, len(SPECS) - 1),
    seed=st.integers(0, 2**32 - 1),
    raw_boxes=st.lists(box_strategy, min_size=1, max_size=6),
    k=st.integers(1, 4),
)
def test_fast_region_probabilities_match_backprojection(
    spec_index: int, seed: int, raw_boxes: list[tuple[int, int, int, int]], k: int
) -> None:
    rng = np.random.default_rng(seed)
    spec = SPECS[spec_index]
    library = library_for(spec, rng, k)
    frame = felt_frame(rng)
    boxes = []
    for x, y, bw, bh in raw_boxes:
        x0, y0 = min(max(x, -50), 630), min(max(y, -50), 470)
        boxes.append([x0, y0, max(x0 + bw, 5), max(y0 + bh, 5)])
    box_array = np.array(boxes)
    fast = library.region_probabilities(frame, box_array)
    reference = region_probabilities_as_written(library, frame, box_array)
    assert fast.shape == (len(boxes),)
    assert fast.dtype == np.float32
    np.testing.assert_allclose(fast, reference, atol=1e-6)
    assert np.all((fast >= 0) & (fast <= 1))


@pytest.mark.parametrize("name", ["static32", "variable10", "fixed10"])
def test_many_and_overlapping_boxes_get_algorithm_1s_values(name: str) -> None:
    # more boxes than one matrix product takes, and boxes that overlap (converted once)
    rng = np.random.default_rng(11)
    library = library_for(SPECS[0], rng, 4)
    frame = felt_frame(rng)
    layout = RegionLayout.parse(name)
    boxes = np.concatenate([layout.boxes(c) for c in layout.random_coords(rng, 4)])
    np.testing.assert_allclose(library.region_probabilities(frame, boxes),
                               region_probabilities_as_written(library, frame, boxes), atol=1e-6)


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: f"{s.space}{len(s.channels)}")
def test_cell_integrals_give_grid_box_values(spec: HistogramSpec) -> None:
    rng = np.random.default_rng(7)
    library = library_for(spec, rng, 3)
    frame = felt_frame(rng)
    integral = library.cell_integrals([frame])[0]
    boxes = np.concatenate([static_tiles(), fixed_boxes([[0, 0], [27, 21], [31, 23], [13, 8]])])
    expected = region_probabilities_as_written(library, frame, boxes)
    cells = boxes // CELL
    x0, y0, x1, y1 = cells.T
    sums = integral[y1, x1] - integral[y0, x1] - integral[y1, x0] + integral[y0, x0]
    got = sums.max(axis=1) / ((x1 - x0) * (y1 - y0) * CELL * CELL)
    # float32 integral images hold sums of up to 307,200 pixel probabilities (a few 0.01 of
    # rounding), which a 20 x 20 px clipped box divides by only 400 px: up to ~1e-4 of a mean
    np.testing.assert_allclose(got, expected, atol=1e-4)


def test_sample_takes_bottom_centre_patch_and_normalises_to_one() -> None:
    frame = np.zeros((480, 640, 3), np.uint8)
    x0, y0, x1, y1 = sample_box(480, 640)
    assert (x0, y0, x1, y1) == (295, 430, 345, 480)
    frame[y0:y1, x0:x1] = (255, 0, 0)  # pure blue: one hue/saturation bin
    library = RoadLibrary()
    hist = library.add_sample(frame)
    assert hist.max() == pytest.approx(1.0)
    assert np.count_nonzero(hist) == 1
    assert len(library) == 1


def test_library_is_bounded_oldest_goes() -> None:
    library = RoadLibrary(capacity=3)
    colours = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0)]
    for colour in colours:
        library.add_patch(np.full((50, 50, 3), colour, np.uint8))
    assert len(library) == 3
    first_kept = RoadLibrary()
    first_kept.add_patch(np.full((50, 50, 3), colours[1], np.uint8))
    np.testing.assert_array_equal(library.histograms[0], first_kept.histograms[0])


@pytest.mark.parametrize(
    ("frame", "boxes", "message"),
    [
        (np.zeros((480, 640, 3), np.float32), [[0, 0, 10, 10]], "dtype uint8"),
        (np.zeros((480, 640), np.uint8), [[0, 0, 10, 10]], "shape (H, W, 3)"),
        ([[1, 2, 3]], [[0, 0, 10, 10]], "numpy array"),
        (np.zeros((480, 640, 3), np.uint8), [[10, 10, 10, 20]], "zero area"),
        (np.zeros((480, 640, 3), np.uint8), [[700, 0, 800, 20]], "zero area"),
        (np.zeros((480, 640, 3), np.uint8), [[0, 0, 10]], "(n, 4)"),
        (np.zeros((480, 640, 3), np.uint8), [[0.5, 0, 10, 10]], "integer"),
    ],
)
def test_bad_input_names_the_argument(frame: object, boxes: object, message: str) -> None:
    library = RoadLibrary()
    library.add_patch(np.full((50, 50, 3), (200, 100, 50), np.uint8))
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")) as info:
        library.region_probabilities(frame, boxes)  # type: ignore[arg-type]
    assert isinstance(info.value, RoverError)


def test_empty_library_says_how_to_fix() -> None:
    with pytest.raises(InputError, match="Train Vision"):
        RoadLibrary().region_probabilities(np.zeros((480, 640, 3), np.uint8), [[0, 0, 20, 20]])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"space": "cmyk"}, "unknown"),
        ({"space": "gray", "channels": (0, 1), "bins": (4, 4), "ranges": ((0, 256), (0, 256))}, "channel"),
        ({"channels": (0, 0)}, "distinct"),
        ({"bins": (30,)}, "one entry per channel"),
        ({"bins": (0, 32)}, "1..256"),
        ({"ranges": ((0, 180), (10, 5))}, "lo < hi"),
    ],
)
def test_bad_spec_is_rejected(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(InputError, match=message):
        HistogramSpec(**kwargs)  # type: ignore[arg-type]


def test_spec_dict_round_trip() -> None:
    spec = SPECS[2]
    assert HistogramSpec.from_dict(spec.to_dict()) == spec
