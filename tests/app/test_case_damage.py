"""One damaged byte costs one case: bit flips and bad lengths anywhere in cases.base and
cases.journal, tried by hypothesis, restore exactly the cases of the records left whole,
count the cases lost, and never overwrite a journal whose base could not be read."""

from __future__ import annotations

import functools
import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from app_fakes import make_runtime, road_image, small_config
from hypothesis import given, settings
from hypothesis import strategies as st

from roverd.app.logs import MemoryLog
from roverd.app.state.case_journal import CaseJournal
from roverd.app.state.case_records import scan
from roverd.app.state.persistence import (
    CASES_FILE,
    CASES_JOURNAL_FILE,
    LEGACY_CASES_FILE,
    StateStore,
    encode_legacy_training_cases,
)
from roverd.core.cases import TrainingCases
from roverd.core.commands import COMMANDS

BOUNDS = (4, 1, "spread", 3)  # per command, min per command, replacement, coached per command


@dataclass(frozen=True)
class Files:
    base: bytes
    journal: bytes
    final: TrainingCases


def _library() -> TrainingCases:
    per, least, replacement, coached = BOUNDS
    return TrainingCases(per, least, replacement, coached)  # type: ignore[arg-type]


@functools.cache
def written() -> Files:
    """A base of 12 demonstrations and 3 approvals, then 8 saves appended: each an approval
    (the full store drops one for it from the fourth on) and one an exclusion."""
    rng = np.random.default_rng(8)
    cells = [TrainingCases().pack(road_image(rng, shift)) for shift in (-150, -60, 0, 60, 150)]
    cases, journal = _library(), CaseJournal(min_bytes=10**9)
    with tempfile.TemporaryDirectory() as folder:
        store = StateStore(Path(folder), MemoryLog())
        store.prepare()
        for i in range(12):
            cases.add_packed(cells[i % 5], COMMANDS[i % 3])
        for i in range(3):
            cases.add_packed(cells[i % 5], COMMANDS[i % 3], source="approval")
        store.write(CASES_FILE, journal.update(cases, None, 1)())
        for version in range(2, 10):
            cases.add_packed(cells[version % 5], COMMANDS[version % 3], source="approval")
            if version == 6:
                cases.exclude([cases.serials[2]])
            store.write(CASES_FILE, journal.update(cases, version - 1, version)())
        assert journal.compactions_written == 1 and journal.appends_written == 8
        return Files(store.path(CASES_FILE).read_bytes(), store.path(CASES_JOURNAL_FILE).read_bytes(),
                     cases)


def _restore(base: bytes | None, journal: bytes | None) -> tuple[TrainingCases, MemoryLog, Path]:
    folder = Path(tempfile.mkdtemp())
    for name, data in ((CASES_FILE, base), (CASES_JOURNAL_FILE, journal)):
        if data is not None:
            (folder / name).write_bytes(data)
    log = MemoryLog()
    store = StateStore(folder, log)
    per, least, replacement, coached = BOUNDS
    restored = store.restore(TrainingCases().spec, 30, per, least, replacement, coached)  # type: ignore[arg-type]
    assert restored.cases is not None
    return restored.cases, log, folder


def _cases(library: TrainingCases) -> list[tuple[int, int, str, bool, bytes]]:
    return [(case.serial, int(case.command), case.source, case.excluded, case.thumbnail)
            for case in library.stored()]


def _span(data: bytes, at: int) -> tuple[int, int, dict[str, object]]:
    """The record of the intact `data` that byte `at` falls in: its start, end and head."""
    found = scan(data)
    starts = [offset for offset, _, _ in found.records] + [len(data)]
    for (offset, head, _), end in zip(found.records, starts[1:], strict=True):
        if offset <= at < end:
            return offset, end, head
    raise AssertionError(f"byte {at} is in no record")


def _lost(head: dict[str, object], files: Files) -> int:
    """The cases a record held that no later record dropped."""
    added = head.get("add")
    if not isinstance(added, list):
        return 0
    return len([entry for entry in added if entry[0] in files.final.serials])


def test_the_files_restore_exactly_when_whole() -> None:
    files = written()
    cases, log, _ = _restore(files.base, files.journal)
    assert _cases(cases) == _cases(files.final)
    (line,) = log.events("state_restored")
    assert line["cases_lost"] == "0" and not log.events("state_quarantined")


@settings(max_examples=40, deadline=None)
@given(in_journal=st.booleans(), where=st.floats(0, 1, exclude_max=True), bit=st.integers(0, 7))
def test_a_flipped_bit_costs_only_the_record_it_falls_in(in_journal: bool, where: float, bit: int) -> None:
    files = written()
    data = files.journal if in_journal else files.base
    at = int(where * len(data))
    start, end, head = _span(data, at)
    damaged = bytearray(data)
    damaged[at] ^= 1 << bit
    without = data[:start] + data[end:]  # the same files, the hit record never written
    if in_journal:
        got, log, _ = _restore(files.base, bytes(damaged))
        expected, _, _ = _restore(files.base, without)
    else:
        got, log, _ = _restore(bytes(damaged), files.journal)
        expected, _, _ = _restore(without, files.journal)
    assert _cases(got) == _cases(expected)
    (line,) = log.events("state_restored")
    assert int(line["cases_lost"]) == _lost(head, files)
    assert len(got) == len(files.final) - _lost(head, files) or "drop" in head or "excluded" in head
    if in_journal and end < len(data):  # damage before the end: the journal is kept aside
        (moved,) = log.events("state_quarantined")
        assert Path(moved["moved_to"]).read_bytes() == bytes(damaged)


@settings(max_examples=15, deadline=None)
@given(record=st.integers(0, 10**6), past=st.integers(1, 10**6))
def test_a_length_past_the_end_with_records_after_it_is_damage_not_a_cut_tail(record: int, past: int) -> None:
    files = written()
    found = scan(files.journal)
    offsets = [offset for offset, _, _ in found.records]
    start = offsets[record % (len(offsets) - 1)]  # never the last: records follow it
    end = offsets[offsets.index(start) + 1]
    damaged = bytearray(files.journal)
    struct.pack_into("<I", damaged, start + 4, len(files.journal) - start + past)
    got, log, _ = _restore(files.base, bytes(damaged))
    expected, _, _ = _restore(files.base, files.journal[:start] + files.journal[end:])
    assert _cases(got) == _cases(expected)
    (moved,) = log.events("state_quarantined")
    assert "past the file's end" in moved["reason"] and moved["file"].endswith(CASES_JOURNAL_FILE)
    head = found.records[offsets.index(start)][1]
    assert int(log.events("state_restored")[0]["cases_lost"]) == _lost(head, files)


def test_a_journal_whose_base_cannot_be_read_is_restored_and_kept() -> None:
    """An older cases.npz with a flipped bit is lost whole; the journal's cases stand alone,
    and the journal is set aside, not compacted over."""
    files = written()
    base, journal = _restore(files.base, None)[0], files.journal
    legacy = bytearray(encode_legacy_training_cases(base))
    legacy[len(legacy) // 2] ^= 0x10
    folder = Path(tempfile.mkdtemp())
    (folder / LEGACY_CASES_FILE).write_bytes(bytes(legacy))
    (folder / CASES_JOURNAL_FILE).write_bytes(journal)
    log = MemoryLog()
    per, least, replacement, coached = BOUNDS
    restored = StateStore(folder, log).restore(TrainingCases().spec, 30, per, least, replacement, coached)  # type: ignore[arg-type]
    assert restored.cases is not None
    added = {serial for _, head, _ in scan(journal).records for serial, *_ in head.get("add", [])}
    assert set(restored.cases.serials) == added & set(files.final.serials)
    moved = {Path(line["moved_to"]).name.split(".")[0] + "." + Path(line["file"]).suffix.lstrip(".")
             for line in log.events("state_quarantined")}
    assert moved == {"cases.npz", "cases.journal"}
    kept = [p for p in folder.iterdir() if p.name.startswith(f"{CASES_JOURNAL_FILE}.")]
    assert len(kept) == 1 and kept[0].read_bytes() == journal
    (line,) = log.events("state_restored")
    # every case of the base is lost but those the journal dropped since
    dropped = {serial for _, head, _ in scan(journal).records for serial in head.get("drop", [])}
    assert int(line["cases_lost"]) == len(set(base.serials) - dropped)
    assert "cases.npz" in line["cases_lost_why"] and "CRC" in line["cases_lost_why"]


async def test_the_page_and_the_command_line_say_how_many_cases_were_lost(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    files = written()
    found = scan(files.journal)
    offset, _, _ = next(r for r in found.records[1:] if r[1].get("add") and r[1]["add"][0][0] in
                           files.final.serials)
    damaged = bytearray(files.journal)
    damaged[offset + 60] ^= 0x04  # inside the JSON head of a case record still in the store
    (tmp_path / CASES_FILE).write_bytes(files.base)
    (tmp_path / CASES_JOURNAL_FILE).write_bytes(bytes(damaged))
    per, least, replacement, coached = BOUNDS
    bounds = {"per_command": per, "min_per_command": least, "replacement": replacement,
              "coached_per_command": coached}
    rt = make_runtime(tmp_path, small_config(cases=bounds))
    warning = rt.status()["restore_warning"]
    assert isinstance(warning, str)
    assert warning.startswith("1 training case could not be read back at start: ")
    assert "fails its checksum" in warning and "set aside" in warning
    assert len(rt.state.cases) == len(files.final) - 1
    # the command line, on the same damaged files, says it too
    from roverd.app.cli.command import main

    (tmp_path / CASES_JOURNAL_FILE).write_bytes(bytes(damaged))
    assert main(["cases", "list", "--state-dir", str(tmp_path)]) == 0
    assert "1 training case could not be read back" in capsys.readouterr().err


def test_a_reason_that_itself_holds_a_semicolon_counts_as_one_place() -> None:
    from roverd.app.state.case_files import restore_warning

    one = restore_warning(3, ["cases.base record 4: bad length; past the end of the file"])
    assert "(and" not in one and "bad length; past the end" in one
    two = restore_warning(3, ["record 4: bad CRC", "record 9: bad magic"])
    assert "record 4: bad CRC (and 1 more damaged places)" in two
    assert restore_warning(0, []) == ""
