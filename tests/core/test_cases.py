"""The training-case library: bounds, readiness, compact storage, coached cases, mirroring, the table."""

from __future__ import annotations

import numpy as np
import pytest

from roverd.core.cases import (
    CaseTable,
    RegionValues,
    TrainingCases,
    mirror_integrals,
    pack_cells,
)
from roverd.core.commands import Command
from roverd.core.regions import RegionLayout
from roverd.core.vision import HistogramSpec, RoadLibrary, region_probabilities_as_written
from roverd.errors import InputError, StateError


def frame_with(value: int, rng: np.random.Generator) -> np.ndarray:
    frame = rng.integers(0, 80, (480, 640, 3), dtype=np.uint8)
    frame[300:, 200:440] = (value, 150, 70)
    return frame


def numbered(i: int) -> np.ndarray:
    """A frame that no other number gives (its own random pattern)."""
    return np.random.default_rng(1000 + i).integers(0, 256, (480, 640, 3), dtype=np.uint8)


def kept_numbers(cases: TrainingCases, count: int) -> list[int]:
    """Which of numbered(0..count-1) the library holds, oldest first."""
    spec = cases.spec
    index = {pack_cells(spec.cell_histograms(numbered(i))): i for i in range(count)}
    return [index[packed] for packed, _ in cases.encoded()]


def test_bounded_per_command_and_ready_at_ten() -> None:
    rng = np.random.default_rng(0)
    cases = TrainingCases(per_command=15, min_per_command=10)
    for i in range(20):
        cases.add(numbered(i), Command.FORWARD)
    for _ in range(10):
        cases.add(frame_with(1, rng), Command.LEFT)
    assert cases.counts == (15, 10, 0)
    assert not cases.ready
    for _ in range(9):
        cases.add(frame_with(2, rng), Command.RIGHT)
    assert not cases.ready
    cases.add(frame_with(2, rng), Command.RIGHT)
    assert cases.ready
    assert len(cases) == 35
    forwards = [n for n, label in zip(kept_numbers_any(cases, 20), cases.labels, strict=True) if label == 0]
    assert forwards == list(range(5, 20))  # the oldest five forwards went


def kept_numbers_any(cases: TrainingCases, count: int) -> list[int]:
    """Like kept_numbers, with -1 for cases that are not numbered frames."""
    spec = cases.spec
    index = {pack_cells(spec.cell_histograms(numbered(i))): i for i in range(count)}
    return [index.get(packed, -1) for packed, _ in cases.encoded()]


def test_cases_keep_exact_cell_histograms_far_smaller_than_the_frame() -> None:
    rng = np.random.default_rng(1)
    cases = TrainingCases()
    frame = np.full((480, 640, 3), (60, 80, 100), np.uint8)
    frame[300:, 200:440] = (200, 150, 70)
    frame += rng.integers(0, 4, frame.shape, dtype=np.uint8)  # sensor noise, as a camera gives
    cases.add(frame, Command.LEFT)
    cells = next(cases.cells())
    assert cells.shape == (24, 32, 960)
    # each cell holds exactly the histogram of its 20 x 20 pixels
    spec = HistogramSpec()
    np.testing.assert_array_equal(cells[15, 10], spec.histogram(frame[300:320, 200:220]).ravel())
    packed, command = cases.encoded()[0]
    assert command == Command.LEFT and len(packed) < frame.nbytes / 20
    assert cases.stored_bytes == len(packed)
    again = TrainingCases.from_encoded(cases.encoded())
    assert again.counts == (0, 1, 0)


def test_corrupt_or_foreign_stored_cases_are_state_errors() -> None:
    with pytest.raises(StateError, match="not zlib data"):
        TrainingCases.from_encoded([(b"not zlib", 0)])
    cases = TrainingCases(spec=HistogramSpec(bins=(10, 8)))
    cases.add(numbered(0), Command.FORWARD)
    with pytest.raises(StateError, match="was \\[vision\\] changed"):
        TrainingCases.from_encoded(cases.encoded())  # binned for another spec


def test_table_matches_algorithm_1_for_every_layout() -> None:
    rng = np.random.default_rng(2)
    library = RoadLibrary()
    for _ in range(4):
        library.add_sample(frame_with(200, rng))
    cases = TrainingCases()
    frames = [frame_with(200 - 40 * i, rng) for i in range(3)]
    for i, frame in enumerate(frames):
        cases.add(frame, i)
    table = cases.table(library)
    assert table.integrals.shape == (3, 25, 33, 4)
    assert table.fingerprint == library.fingerprint()
    for name in ["static32", "fixed4", "variable3"]:
        layout = RegionLayout.parse(name)
        values = RegionValues(table, layout)
        coords = layout.random_coords(np.random.default_rng(3), 2)
        inputs = values.inputs(coords)
        assert inputs.shape == (2, 3, layout.n)
        for p in range(2):
            boxes = layout.boxes(coords[p])
            for c, frame in enumerate(frames):
                expected = region_probabilities_as_written(library, frame, boxes)
                np.testing.assert_allclose(inputs[p, c], expected, atol=1e-6)


def test_mirrored_table_is_the_table_of_mirrored_frames_with_turns_swapped() -> None:
    rng = np.random.default_rng(5)
    library = RoadLibrary()
    for _ in range(3):
        library.add_sample(frame_with(150, rng))
    frames = [frame_with(150 + 10 * i, rng) for i in range(3)]
    cases = TrainingCases()
    flipped = TrainingCases()
    for command, frame in zip((Command.FORWARD, Command.LEFT, Command.RIGHT), frames, strict=True):
        cases.add(frame, command)
        flipped.add(np.ascontiguousarray(frame[:, ::-1]), command)
    table = cases.table(library, mirror=True)
    assert len(table) == 6
    assert table.labels.tolist() == [0, 1, 2, 0, 2, 1]
    expected = flipped.table(library).integrals
    np.testing.assert_allclose(table.integrals[3:], expected, rtol=1e-6, atol=1e-2)
    np.testing.assert_array_equal(table.integrals[:3], cases.table(library).integrals)
    np.testing.assert_allclose(mirror_integrals(mirror_integrals(expected)), expected, atol=1e-2)


def test_table_is_cached_per_case_and_library_content() -> None:
    rng = np.random.default_rng(4)
    library = RoadLibrary()
    library.add_sample(frame_with(200, rng))
    cases = TrainingCases()
    cases.add(frame_with(200, rng), 0)
    first = cases.table(library)
    key = (cases.serials[0], library.fingerprint())
    cached = cases._cache[key]
    assert cases.table(library).integrals[0].tobytes() == cached.tobytes()
    assert list(cases._cache) == [key]  # built once, reused
    library.add_sample(frame_with(100, rng))
    second = cases.table(library)
    assert second.integrals.shape[3] == 2 and first.integrals.shape[3] == 1
    assert list(cases._cache) == [(cases.serials[0], library.fingerprint())]  # the old one went


def test_empty_and_bad_input() -> None:
    with pytest.raises(InputError, match="Training mode"):
        TrainingCases().table(RoadLibrary())
    with pytest.raises(InputError, match="min_per_command"):
        TrainingCases(per_command=5, min_per_command=10)
    with pytest.raises(InputError, match="uint8"):
        TrainingCases().add(np.zeros((480, 640, 3)), 0)  # type: ignore[arg-type]
    cases = TrainingCases()
    cases.add(numbered(0), 0)
    with pytest.raises(InputError, match="binned with"):
        cases.table(RoadLibrary(HistogramSpec(space="bgr", channels=(0, 1))))


@pytest.mark.parametrize(("width", "height"), [(1280, 720), (320, 240), (640, 400)])
def test_frames_of_another_size_are_refused_at_the_entry(width: int, height: int) -> None:
    frame = np.zeros((height, width, 3), np.uint8)
    with pytest.raises(InputError, match=f"expected a 640 x 480 BGR frame.*got {width} x {height}"):
        TrainingCases().add(frame, Command.FORWARD)


def test_oldest_replacement_keeps_the_newest_of_a_command() -> None:
    cases = TrainingCases(per_command=3, min_per_command=1)
    for i in range(6):
        cases.add(numbered(i), Command.FORWARD)
    assert kept_numbers(cases, 6) == [3, 4, 5]


def test_first_replacement_keeps_the_first_of_a_command() -> None:
    cases = TrainingCases(per_command=3, min_per_command=1, replacement="first")
    kept = [cases.add(numbered(i), Command.FORWARD) for i in range(6)]
    assert kept == [True, True, True, False, False, False]
    assert kept_numbers(cases, 6) == [0, 1, 2]


def test_spread_replacement_keeps_cases_spread_over_the_drive() -> None:
    cases = TrainingCases(per_command=4, min_per_command=1, replacement="spread")
    for i in range(40):
        cases.add(numbered(i), Command.FORWARD)
    kept = kept_numbers(cases, 40)
    assert len(kept) == 4
    assert kept[0] == 0 and kept[-1] == 39  # the first and the newest stay
    assert np.diff(kept).min() >= 6  # spread over the drive, not bunched at its end


def test_coached_cases_have_their_own_bound_and_never_push_demonstrations_out() -> None:
    cases = TrainingCases(per_command=2, min_per_command=1, replacement="oldest", coached_per_command=3)
    for i in range(2):
        cases.add(numbered(i), Command.LEFT)
    for i in range(2, 8):
        cases.add(numbered(i), Command.LEFT, source="correction" if i % 2 else "approval")
    assert cases.counts == (0, 2, 0) and cases.coached_counts == (0, 3, 0)
    assert kept_numbers(cases, 8) == [0, 1, 5, 6, 7]  # both demonstrations, the newest 3 coached
    assert cases.sources == ["demonstration", "demonstration", "correction", "approval", "correction"]
    assert cases.corrections == 2
    none_kept = TrainingCases(coached_per_command=0)
    assert not none_kept.add(numbered(0), Command.LEFT, source="correction")
    assert len(none_kept) == 0
    with pytest.raises(InputError, match="source"):
        cases.add(numbered(0), Command.LEFT, source="guess")  # type: ignore[arg-type]


def test_spacing_and_sources_survive_a_round_trip_through_encoded_form() -> None:
    cases = TrainingCases(per_command=3, min_per_command=1, replacement="spread", coached_per_command=2)
    for i in range(10):
        cases.add(numbered(i), Command(i % 3), source="approval" if i == 9 else "demonstration")
    again = TrainingCases.from_encoded(
        cases.encoded(), 3, 1, "spread", cases.serials, cases.sources, coached_per_command=2
    )
    assert again.serials == cases.serials and again.sources == cases.sources
    again.add(numbered(99), Command.FORWARD)
    cases.add(numbered(99), Command.FORWARD)
    assert again.serials == cases.serials
    with pytest.raises(StateError, match="serials"):
        TrainingCases.from_encoded(cases.encoded(), 3, 1, "spread", [1, 2])
    with pytest.raises(StateError, match="unknown case sources"):
        TrainingCases.from_encoded(cases.encoded(), 3, 1, "spread", None, ["x"] * len(cases))
    with pytest.raises(InputError, match="replacement"):
        TrainingCases(replacement="newest")  # type: ignore[arg-type]


def test_hand_built_table_is_untied() -> None:
    table = CaseTable(np.zeros((1, 25, 33, 1), np.float32), np.zeros(1, np.int64))
    assert table.fingerprint == ""
    assert len(table.with_mirrored()) == 2


@pytest.mark.parametrize("name", ["fixed4", "static32", "variable2"])
def test_case_values_equal_the_tables_box_values_mirrors_included(name: str) -> None:
    from roverd.core.cases import ValuesCache

    rng = np.random.default_rng(8)
    library = RoadLibrary()
    for _ in range(3):
        library.add_sample(frame_with(180, rng))
    cases = TrainingCases(per_command=2, min_per_command=1)
    for i in range(6):
        cases.add(frame_with(120 + 20 * i, rng), i % 3)
    layout = RegionLayout.parse(name)
    cache: ValuesCache = {}
    got = cases.packed().values(library, layout, cache, mirror=True)
    expected = RegionValues(cases.table(library, mirror=True), layout).values
    np.testing.assert_allclose(got.values.values, expected, atol=1e-6)
    assert got.labels.tolist() == cases.table(library, mirror=True).labels.tolist()
    assert len(cache) == 6 and got.fingerprint == library.fingerprint()
    coords = layout.random_coords(np.random.default_rng(1), 3)
    np.testing.assert_allclose(
        got.values.inputs(coords),
        RegionValues(cases.table(library, mirror=True), layout).inputs(coords),
        atol=1e-6,
    )
