"""An undo in a full library brings back what the undone entries replaced: the case store and the
road library end as they were before the undone seconds (25 of 25, not 23)."""

from __future__ import annotations

import numpy as np
import pytest

from roverd.core import remote as rm
from roverd.core.cases import TrainingCases, pack_cells
from roverd.core.commands import Command
from roverd.core.replaced import KEPT_S, Replaced
from roverd.core.vision import HistogramSpec, RoadLibrary

F, L = Command.FORWARD, Command.LEFT
SPEC = HistogramSpec()


def packed(i: int) -> bytes:
    rng = np.random.default_rng(i)
    return pack_cells(SPEC.cell_histograms(rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)))


CELLS = [packed(i) for i in range(4)]  # cases need not differ for the store: four kinds will do


def full_store(replacement: str, per_command: int = 5) -> TrainingCases:
    """`per_command` forward cases and two left ones, recorded at 0, 1, 2, ..."""
    cases = TrainingCases(per_command, 1, replacement, coached_per_command=3)  # type: ignore[arg-type]
    for i in range(per_command):
        assert cases.add_packed(CELLS[i % 4], F, thumbnail=b"t%d" % i, at=float(i))
    cases.add_packed(CELLS[0], L, at=0.5)
    cases.add_packed(CELLS[1], L, source="correction", at=1.5)
    return cases


@pytest.mark.parametrize("replacement", ["oldest", "spread"])
def test_an_undo_in_a_full_library_brings_back_what_it_replaced(replacement: str) -> None:
    cases = full_store(replacement)
    before = (cases.serials, cases.counts, cases.thumbnails, cases.sources)
    cases.exclude([cases.serials[2]])  # the excluded case goes first, and comes back excluded
    excluded = cases.excluded_serials
    for k in range(3):  # three more forward cases at 10, 11, 12: each replaces one
        assert cases.add_packed(CELLS[k % 4], F, at=10.0 + k)
    assert cases.counts[0] == 5 and len(cases) == 7  # still full
    removed, back = cases.undo_since(10.0)
    # oldest: three removed, three back; spread: a new case replaced another new one (two and two)
    assert (removed, back) == ((3, 3) if replacement == "oldest" else (2, 2))
    assert (cases.serials, cases.thumbnails, cases.sources) == (before[0], before[2], before[3])
    assert cases.excluded_serials == excluded and cases.counts == (4, 1, 0)
    version = cases.version
    assert cases.undo_since(10.0) == (0, 0) and cases.version == version  # nothing twice


def test_an_undo_reaching_further_back_keeps_only_what_was_there_before_it() -> None:
    cases = full_store("oldest")
    times = dict(zip(cases.serials, (0, 1, 2, 3, 4, 0.5, 1.5), strict=True))  # F 1..5, then L
    kept_before = [serial for serial in cases.serials if times[serial] < 2]
    for k in range(7):  # more than the library holds: new cases replace new cases too
        cases.add_packed(CELLS[k % 4], F, at=10.0 + k)
    assert cases.counts[0] == 5
    removed, back = cases.undo_since(2.0)  # the cases of 2, 3, 4 and all seven new ones
    assert removed == 5 and back == 2  # the five there now; 0 and 1 come back, 2..4 are undone
    assert cases.serials == kept_before and cases.counts == (2, 1, 0)


def test_a_library_that_keeps_the_first_cases_replaces_nothing_to_bring_back() -> None:
    cases = full_store("first")
    serials = cases.serials
    assert not cases.add_packed(CELLS[0], F, at=10.0)  # not kept: nothing was replaced
    assert cases.undo_since(10.0) == (0, 0) and cases.serials == serials


def test_cases_restored_from_disk_and_a_cleared_store_bring_nothing_back() -> None:
    cases = full_store("oldest")
    again = TrainingCases.from_encoded(cases.encoded(), 5, 1, serials=cases.serials, coached_per_command=3,
                                       sources=cases.sources)
    again.add_packed(CELLS[0], F)  # no time: never undone, nothing kept for it
    assert again.undo_since(-1e9) == (0, 0)
    cases.add_packed(CELLS[0], F, at=10.0)
    cases.clear()
    assert cases.undo_since(0.0) == (0, 0) and len(cases) == 0


def test_the_road_library_undo_brings_back_the_samples_it_replaced() -> None:
    library = RoadLibrary(SPEC, capacity=4)
    hists = [library.add_patch(np.full((50, 50, 3), (40 * i, 120, 200 - 30 * i), np.uint8))
             for i in range(6)]  # no times (as from the CLI): the first two went for good
    np.testing.assert_array_equal(library.histograms, np.stack(hists[2:]))
    for i, hist in enumerate(hists[:3]):  # sampled at 10, 11, 12: they replace 2, 3, 4
        library.add_histogram(hist, at=10.0 + i)
    assert library.undo_since(10.0) == (3, 3)
    np.testing.assert_array_equal(library.histograms, np.stack(hists[2:]))
    assert library.undo_since(10.0) == (0, 0)
    library.add_histogram(hists[0], at=20.0)
    assert library.clear() == 4 and library.undo_since(0.0) == (0, 0)


def test_the_memory_reaches_as_far_back_as_the_longest_undo() -> None:
    assert rm.MAX_UNDO_S == KEPT_S  # a page's longest undo finds everything it replaced
    memory: Replaced[str] = Replaced(kept_s=5.0)
    memory.record(0.0, None, "a")
    memory.record(4.0, 3.0, "b")
    memory.record(6.0, 1.0, "c")  # "a" was replaced more than 5 s before the newest: forgotten
    assert len(memory) == 2
    memory.record(7.0, None, "d")
    memory.record(8.0, 7.5, "e")  # recorded since 7 itself: an undo since 7 undoes it too
    assert memory.take_since(4.0) == ["b", "c", "d"] and len(memory) == 0
