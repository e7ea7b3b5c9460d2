"""The state directories the daemon benchmarks start from: full libraries, and what an hour
of coaching leaves (each file at its bound)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from roverd.app.logs import EventLog
from roverd.app.state.fitness_history import FitnessHistory
from roverd.app.state.persistence import (
    CASES_FILE,
    CONTROLLER_FILE,
    HISTORY_FILE,
    LIBRARY_FILE,
    StateStore,
    encode_library,
    encode_training_cases,
)

if TYPE_CHECKING:
    from roverd.core.cases import TrainingCases


def write_full_state(state: Path) -> TrainingCases:
    """A state directory with full libraries: 30 road samples, the roverd profile's whole case
    library (demonstrations and coached cases), a controller and its history."""
    import numpy as np

    from roverd.app.config import RoverConfig
    from roverd.bench.evolution import synthetic_training
    from roverd.core.evolve import Evolution, GAParams
    from roverd.core.regions import RegionLayout

    full = RoverConfig().cases
    cases, library = synthetic_training(
        seed=11, n_cases=3 * full.per_command, n_samples=30, coached=3 * full.coached_per_command
    )
    evolution = Evolution(
        RegionLayout.parse("fixed10"), GAParams(), cases.table(library), np.random.default_rng(2)
    )
    evolution.run(20)
    store = StateStore(state, EventLog(echo=False))
    store.prepare()
    store.write(LIBRARY_FILE, encode_library(library))
    store.write(CASES_FILE, encode_training_cases(cases))
    store.write(CONTROLLER_FILE, evolution.controller(library).to_json().encode("utf-8"))
    history = FitnessHistory()
    history.extend("s1", evolution.generation, evolution.history)
    store.write(HISTORY_FILE, history.encode())
    return cases


def write_hour_state(state: Path, journal_fill: float = 1.0) -> TrainingCases:
    """The state an hour of coaching leaves (each file at its bound): `write_full_state`'s
    full libraries, the case base with its journal grown to just under `journal_fill` of its
    compaction bound (1: the largest journal a restore replays), and a history of
    HISTORY_LIMIT points with its swaps."""
    import numpy as np

    from roverd.app.state.case_journal import JOURNAL_RATIO, CaseJournal
    from roverd.app.state.persistence import HISTORY_LIMIT
    from roverd.core.commands import COMMANDS

    cases = write_full_state(state)
    store = StateStore(state, EventLog(echo=False))
    journal = CaseJournal()
    written, version = None, 0
    pool = [cells for cells, _ in cases.encoded()]
    base = journal_bytes = 0
    k = 0
    while True:
        version += 1
        data = journal.update(cases, written, version)()
        store.write(CASES_FILE, data)
        written = version
        if base == 0:
            base = (state / CASES_FILE).stat().st_size
        journal_bytes = (state / "cases.journal").stat().st_size
        if journal_bytes + 2 * len(pool[0]) > journal_fill * JOURNAL_RATIO * base:
            break
        cases.add_packed(bytes(bytearray(pool[k % len(pool)])), COMMANDS[k % 3], source="approval")
        k += 1
    history = FitnessHistory()
    history.extend("s1", HISTORY_LIMIT, list(np.linspace(1.0, 0.2, HISTORY_LIMIT)))
    for g in range(200):
        history.swap(g * 10 + 1, 0.5, 1.0e9 + g)
    store.write(HISTORY_FILE, history.encode())
    return cases
