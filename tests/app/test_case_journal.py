"""Case saves: what changed is appended to cases.journal, the base is compacted now and then,
and a restore rebuilds the library exactly, whatever a crash cut short."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from app_fakes import Running, make_runtime, road_image, small_config, wait_until

from roverd.app.daemon.runtime import Runtime
from roverd.app.logs import MemoryLog
from roverd.app.state.case_records import scan
from roverd.app.state.persistence import (
    CASES_FILE,
    CASES_JOURNAL_FILE,
    LEGACY_CASES_FILE,
    LIBRARY_FILE,
    Appended,
    LogFn,
    Rewritten,
    StateStore,
    encode_legacy_training_cases,
    encode_training_cases,
)
from roverd.core.cases import TrainingCases
from roverd.core.commands import COMMANDS

pytestmark = pytest.mark.timeout(90)
BOUNDS = {"per_command": 4, "min_per_command": 1, "coached_per_command": 4, "replacement": "spread"}


@pytest.fixture(scope="module")
def cells() -> list[bytes]:
    """Packed cells of a few distinct frames (packing is the slow half of adding a case)."""
    store = TrainingCases()
    rng = np.random.default_rng(4)
    return [store.pack(road_image(rng, shift)) for shift in (-150, -60, 0, 60, 150, 90)]


def runtime(path: Path, log: MemoryLog | None = None) -> Runtime:
    return make_runtime(path, small_config(cases=BOUNDS), log=log or MemoryLog())


class Counted:
    """Counts the bytes a store writes, by kind."""

    def __init__(self, rt: Runtime) -> None:
        self.appended = self.rewritten = 0
        self.real = rt.store.write
        rt.store.write = self.write  # type: ignore[method-assign]

    def write(self, name: str, data: bytes | Appended | Rewritten, log: LogFn | None = None) -> None:
        self.real(name, data, log)
        if isinstance(data, Appended):
            self.appended += len(data.data)
        elif isinstance(data, Rewritten):
            self.rewritten += sum(len(content) for _, content in data.files)
        else:
            self.rewritten += len(data)


async def save(rt: Runtime) -> None:
    rt.saver.mark(CASES_FILE)
    await rt.saver.save(rt.saver.dirty())


def fill(rt: Runtime, cells: list[bytes], coached: int, start: int = 0) -> None:
    for i in range(start, start + coached):
        rt.state.cases.add_packed(cells[i % len(cells)], COMMANDS[i % 3], source="approval")


def demonstrations(rt: Runtime, cells: list[bytes]) -> None:
    for i in range(12):
        rt.state.cases.add_packed(cells[i % len(cells)], COMMANDS[i % 3])


def same(a: TrainingCases, b: TrainingCases) -> None:
    assert a.serials == b.serials
    assert a.sources == b.sources
    assert a.labels.tolist() == b.labels.tolist()
    assert [c for c, _ in a.encoded()] == [c for c, _ in b.encoded()]


def same_cases(a: TrainingCases, b: TrainingCases, serials: list[int]) -> None:
    """`a` holds exactly the cases of `b` with these serials."""
    assert a.serials == serials
    cases = {case.serial: case for case in b.stored()}
    assert [(case.serial, case.source, case.command) for case in a.stored()] == [
        (s, cases[s].source, cases[s].command) for s in serials]


async def test_coaching_appends_each_approval_and_restores_exactly(
    tmp_path: Path, cells: list[bytes]
) -> None:
    rt = runtime(tmp_path)
    demonstrations(rt, cells)
    fill(rt, cells, 12)
    await save(rt)  # the first save writes the base in full
    full = len(encode_training_cases(rt.state.cases))
    counted = Counted(rt)
    approvals = 30
    for i in range(approvals):  # the library is full: every approval replaces one
        fill(rt, cells, 1, start=12 + i)
        await save(rt)
    case = len(cells[0])
    # A whole rewrite per approval would be `approvals * full`; each append carries one case.
    assert counted.appended < approvals * (case + 200)
    # The journal may grow to JOURNAL_RATIO times the base's size (at least JOURNAL_MIN_BYTES)
    # before a compaction.
    assert counted.rewritten <= (approvals * case // full + 1) * (full + 100)
    assert counted.appended + counted.rewritten < approvals * full / 4
    same(runtime(tmp_path).state.cases, rt.state.cases)


async def test_compaction_comes_once_per_base_size_of_journal(tmp_path: Path, cells: list[bytes]) -> None:
    rt = runtime(tmp_path)
    rt.saver.case_journal.min_bytes = 0  # the base's size alone bounds the journal
    rt.saver.case_journal.ratio = 1.0
    demonstrations(rt, cells)
    fill(rt, cells, 12)
    await save(rt)
    counted = Counted(rt)
    before = rt.saver.case_journal.compactions_written
    approvals = 60
    for i in range(approvals):
        fill(rt, cells, 1, start=12 + i)
        await save(rt)
    compactions = rt.saver.case_journal.compactions_written - before
    full = len(encode_training_cases(rt.state.cases))
    expected = approvals * len(cells[0]) / full  # ~ one per base-size of new cases
    assert 1 <= compactions <= expected + 1
    assert counted.rewritten < (expected + 2) * (full + 100)
    same(runtime(tmp_path).state.cases, rt.state.cases)


async def test_a_record_cut_short_is_dropped_logged_and_the_next_save_compacts(
    tmp_path: Path, cells: list[bytes]
) -> None:
    rt = runtime(tmp_path)
    demonstrations(rt, cells)
    fill(rt, cells, 12)
    await save(rt)
    for i in range(3):
        fill(rt, cells, 1, start=12 + i)
        await save(rt)
    before_last = rt.state.cases.copy()
    fill(rt, cells, 1, start=20)
    await save(rt)
    journal = tmp_path / CASES_JOURNAL_FILE
    data = journal.read_bytes()
    journal.write_bytes(data[:-7])  # the crash cut the last append short
    # The full store drops a case for each one added: a save is a drop record, then a case
    # record, so the cut leaves the last save's drop and loses only its case.
    logged = [s for s in before_last.serials if s in rt.state.cases.serials]
    assert len(logged) == len(before_last) - 1
    log = MemoryLog()
    second = runtime(tmp_path, log)
    same_cases(second.state.cases, before_last, logged)
    (dropped,) = log.events("state_record_dropped")
    assert "cut short" in dropped["reason"] and dropped["records"] == "7"
    await save(second)  # never appends after a torn record: base and journal are rewritten
    assert second.saver.case_journal.compactions_written == 1
    assert journal.stat().st_size < 200
    log = MemoryLog()
    same_cases(runtime(tmp_path, log).state.cases, before_last, logged)
    assert not log.events("state_record_dropped")


async def test_a_journal_older_than_its_base_is_ignored(tmp_path: Path, cells: list[bytes]) -> None:
    rt = runtime(tmp_path)
    demonstrations(rt, cells)
    fill(rt, cells, 12)
    await save(rt)
    fill(rt, cells, 1, start=12)
    await save(rt)
    journal = tmp_path / CASES_JOURNAL_FILE
    shutil.copy(journal, tmp_path / "old-journal")
    rt.saver.case_journal.min_bytes, rt.saver.case_journal.ratio = 0, 1.0
    for i in range(40):  # past a compaction
        fill(rt, cells, 1, start=13 + i)
        await save(rt)
        if rt.saver.case_journal.compactions_written > 1:
            break
    assert rt.saver.case_journal.compactions_written > 1
    # The crash came between the compaction's two writes: the new base, the old journal.
    shutil.copy(tmp_path / "old-journal", journal)
    log = MemoryLog()
    same(runtime(tmp_path, log).state.cases, rt.state.cases)
    (stale,) = log.events("state_record_dropped")
    assert "not the case base's" in stale["reason"]


async def test_a_bad_record_before_the_end_sets_the_journal_aside_after_the_good_ones(
    tmp_path: Path, cells: list[bytes]
) -> None:
    rt = runtime(tmp_path)
    demonstrations(rt, cells)
    fill(rt, cells, 12)
    await save(rt)
    fill(rt, cells, 1, start=12)
    await save(rt)
    first_append = rt.state.cases.copy()
    journal = tmp_path / CASES_JOURNAL_FILE
    for i in range(2):
        fill(rt, cells, 1, start=13 + i)
        await save(rt)
    second_append = next(s for s in rt.state.cases.serials if s not in first_append.serials)
    data = bytearray(journal.read_bytes())
    (at,) = [offset for offset, head, _ in scan(bytes(data)).records
             if head.get("add", [[0]])[0][0] == second_append]
    data[at + 100] ^= 0xFF  # a bad sector in the second append's case record
    journal.write_bytes(bytes(data))
    log = MemoryLog()
    second = runtime(tmp_path, log)
    # the damaged record costs its case; the third append, after it, is kept
    kept = [s for s in rt.state.cases.serials if s != second_append]
    same_cases(second.state.cases, rt.state.cases, kept)
    (moved,) = log.events("state_quarantined")
    assert "checksum" in moved["reason"] and moved["file"].endswith(CASES_JOURNAL_FILE)
    (restored,) = log.events("state_restored")
    assert restored["cases_lost"] == "1" and "checksum" in restored["cases_lost_why"]


async def test_an_append_that_failed_half_way_is_followed_by_a_compaction(
    tmp_path: Path, cells: list[bytes]
) -> None:
    rt = runtime(tmp_path)
    demonstrations(rt, cells)
    fill(rt, cells, 12)
    await save(rt)
    real = rt.store.write

    def full_disk(name: str, data: bytes | Appended | Rewritten, log: LogFn | None = None) -> None:
        assert isinstance(data, Appended)
        with open(tmp_path / CASES_JOURNAL_FILE, "ab") as handle:
            handle.write(data.data[: len(data.data) // 2])
        raise OSError(28, "No space left on device")

    rt.store.write = full_disk  # type: ignore[method-assign]
    fill(rt, cells, 1, start=12)
    await save(rt)
    assert rt.saver.failures
    rt.store.write = real  # type: ignore[method-assign]
    fill(rt, cells, 1, start=13)
    await save(rt)
    assert not rt.saver.failures and rt.saver.case_journal.compactions_written == 2
    same(runtime(tmp_path).state.cases, rt.state.cases)


async def test_an_older_cases_file_loads_and_is_replaced_by_a_case_base_at_its_first_save(
    tmp_path: Path, cells: list[bytes]
) -> None:
    rt = runtime(tmp_path / "a")
    demonstrations(rt, cells)
    fill(rt, cells, 12)
    store = StateStore(tmp_path, MemoryLog())
    store.prepare()
    store.write(LEGACY_CASES_FILE, encode_legacy_training_cases(rt.state.cases))  # no journal
    second = runtime(tmp_path)
    same(second.state.cases, rt.state.cases)
    fill(second, cells, 1, start=12)
    await save(second)
    assert second.saver.case_journal.compactions_written == 1
    assert (tmp_path / CASES_FILE).exists() and not (tmp_path / LEGACY_CASES_FILE).exists()
    fill(second, cells, 1, start=13)
    await save(second)
    assert second.saver.case_journal.appends_written == 1
    same(runtime(tmp_path).state.cases, second.state.cases)


async def test_while_running_cases_are_saved_at_most_every_case_save_interval(
    tmp_path: Path, cells: list[bytes]
) -> None:
    config = small_config(cases=BOUNDS, runtime={"case_save_interval_s": 3600.0})
    rt = make_runtime(tmp_path, config, log=MemoryLog())
    saves = Counted(rt)
    async with Running(rt):
        demonstrations(rt, cells)
        rt.saver.mark(CASES_FILE)
        await wait_until(lambda: not rt.saver.dirty(), 10.0, "the first save of the cases")
        written = saves.appended + saves.rewritten
        for i in range(6):  # coaching goes on: each case marks the case base dirty
            fill(rt, cells, 1, start=i)
            rt.saver.mark(CASES_FILE)
            rt.saver.mark(LIBRARY_FILE)  # saved at once: the saver's rounds went on meanwhile
            await wait_until(lambda: LIBRARY_FILE not in rt.saver.dirty(), 10.0, "a save round")
        assert rt.saver.dirty() == {CASES_FILE}
        assert saves.appended + saves.rewritten - written == sum(
            (tmp_path / LIBRARY_FILE).stat().st_size for _ in range(6)
        )
    # the stop saves what was held back
    assert not rt.saver.dirty()
    same(runtime(tmp_path).state.cases, rt.state.cases)
