"""The training-case library: bounds, readiness, compression, the evolution table."""

from __future__ import annotations

import numpy as np
import pytest

from roverd.core.cases import RegionValues, TrainingCases
from roverd.core.commands import Command
from roverd.core.regions import RegionLayout
from roverd.core.vision import RoadLibrary, region_probabilities_as_written
from roverd.errors import InputError, StateError


def frame_with(value: int, rng: np.random.Generator) -> np.ndarray:
    frame = rng.integers(0, 80, (480, 640, 3), dtype=np.uint8)
    frame[300:, 200:440] = (value, 150, 70)
    return frame


def test_bounded_per_command_and_ready_at_ten() -> None:
    rng = np.random.default_rng(0)
    cases = TrainingCases(per_command=15, min_per_command=10)
    for i in range(20):
        cases.add(frame_with(i, rng), Command.FORWARD)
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
    # the oldest forwards went: the first kept one has value 5 in the road band
    first_forward = next(f for f, c in zip(cases.frames(), cases.labels, strict=True) if c == 0)
    assert int(first_forward[400, 300, 0]) == 5


def test_frames_are_stored_losslessly_and_compressed() -> None:
    rng = np.random.default_rng(1)
    cases = TrainingCases()
    frame = np.full((480, 640, 3), (60, 80, 100), np.uint8)
    frame[300:, 200:440] = (200, 150, 70)
    frame += rng.integers(0, 4, frame.shape, dtype=np.uint8)  # sensor noise, as a camera gives
    cases.add(frame, Command.LEFT)
    np.testing.assert_array_equal(next(cases.frames()), frame)
    png, command = cases.encoded()[0]
    assert command == Command.LEFT and len(png) < frame.nbytes / 2
    again = TrainingCases.from_encoded(cases.encoded())
    assert again.counts == (0, 1, 0)


def test_corrupt_encoded_frame_is_a_state_error() -> None:
    with pytest.raises(StateError, match="not a readable image"):
        TrainingCases.from_encoded([(b"not a png", 0)])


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
                np.testing.assert_allclose(inputs[p, c], expected, atol=2e-3)


def test_table_is_cached_per_library_content() -> None:
    rng = np.random.default_rng(4)
    library = RoadLibrary()
    library.add_sample(frame_with(200, rng))
    cases = TrainingCases()
    cases.add(frame_with(200, rng), 0)
    first = cases.table(library)
    assert cases.table(library).integrals[0] is not None
    library.add_sample(frame_with(100, rng))
    second = cases.table(library)
    assert second.integrals.shape[3] == 2 and first.integrals.shape[3] == 1


def test_empty_and_bad_input() -> None:
    with pytest.raises(InputError, match="Training mode"):
        TrainingCases().table(RoadLibrary())
    with pytest.raises(InputError, match="min_per_command"):
        TrainingCases(per_command=5, min_per_command=10)
    with pytest.raises(InputError, match="uint8"):
        TrainingCases().add(np.zeros((480, 640, 3)), 0)  # type: ignore[arg-type]


def _tiny_frame(value: int) -> np.ndarray:
    frame = np.zeros((40, 40, 3), np.uint8)
    frame[0, 0, 0] = value
    return frame


def test_oldest_replacement_keeps_the_newest_of_a_command() -> None:
    cases = TrainingCases(per_command=3, min_per_command=1)
    for i in range(6):
        cases.add(_tiny_frame(i), Command.FORWARD)
    assert [int(f[0, 0, 0]) for f in cases.frames()] == [3, 4, 5]


def test_spread_replacement_keeps_cases_spread_over_the_drive() -> None:
    cases = TrainingCases(per_command=4, min_per_command=1, replacement="spread")
    for i in range(40):
        cases.add(_tiny_frame(i), Command.FORWARD)
    kept = [int(f[0, 0, 0]) for f in cases.frames()]
    assert len(kept) == 4
    assert kept[0] == 0 and kept[-1] == 39  # the first and the newest stay
    gaps = np.diff(kept)
    assert gaps.min() >= 6  # spread over the drive, not bunched at its end
    oldest = TrainingCases(per_command=4, min_per_command=1)
    for i in range(40):
        oldest.add(_tiny_frame(i), Command.FORWARD)
    assert [int(f[0, 0, 0]) for f in oldest.frames()] == [36, 37, 38, 39]


def test_spread_spacing_survives_a_round_trip_through_encoded_form() -> None:
    cases = TrainingCases(per_command=3, min_per_command=1, replacement="spread")
    for i in range(10):
        cases.add(_tiny_frame(i), Command(i % 3))
    again = TrainingCases.from_encoded(cases.encoded(), 3, 1, "spread", cases.serials)
    assert again.serials == cases.serials
    again.add(_tiny_frame(99), Command.FORWARD)
    cases.add(_tiny_frame(99), Command.FORWARD)
    assert again.serials == cases.serials
    with pytest.raises(StateError, match="serials"):
        TrainingCases.from_encoded(cases.encoded(), 3, 1, "spread", [1, 2])
    with pytest.raises(InputError, match="replacement"):
        TrainingCases(replacement="newest")  # type: ignore[arg-type]
