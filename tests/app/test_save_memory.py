"""What a compaction of the case store holds in memory while it writes: one record at a time,
never a second copy of the library (the roverd profile's full store is 7-28 MB)."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

from roverd.app.logs import MemoryLog
from roverd.app.state.case_journal import CaseJournal
from roverd.app.state.case_records import decode_base, library_cases
from roverd.app.state.persistence import CASES_FILE, CASES_JOURNAL_FILE, Rewritten, StateStore
from roverd.bench.evolution import synthetic_training


def test_a_compaction_writes_the_base_one_record_at_a_time(tmp_path: Path) -> None:
    cases, _ = synthetic_training(seed=5, n_cases=24, n_samples=2)
    library_bytes = sum(len(cells) for cells, _ in cases.encoded())
    case_bytes = max(len(cells) for cells, _ in cases.encoded())
    assert library_bytes > 2_000_000
    log = MemoryLog()
    store = StateStore(tmp_path, log)
    store.prepare()
    encode = CaseJournal().update(cases, None, 1)  # knows nothing on disk: a compaction
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        data = encode()
        store.write(CASES_FILE, data)
        held = tracemalloc.get_traced_memory()[1] - before
    finally:
        tracemalloc.stop()
    assert isinstance(data, Rewritten)
    # a record or two and their framing at once: before, the records, their join and the
    # hash's join of every case's cells were all held together (three copies of the library)
    assert held < 3 * case_bytes + 200_000 < library_bytes / 3
    written = (tmp_path / CASES_FILE).read_bytes()
    saved = {event["file"]: int(event["bytes"]) for event in log.events("state_saved")}
    assert saved[CASES_FILE] == len(written) == len(dict(data.files)[CASES_FILE])
    assert saved[CASES_JOURNAL_FILE] == (tmp_path / CASES_JOURNAL_FILE).stat().st_size
    base = decode_base(written, CASES_FILE)
    assert base.lost == 0 and base.cases == dict(library_cases(cases))
