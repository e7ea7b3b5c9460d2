"""Benchmarks of what coaching costs the SD card and the worker pipe: bytes written per hour
of case saves, and bytes pickled per new case, each against the old whole-file way."""

from __future__ import annotations

import pickle
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from roverd.app.logs import EventLog
from roverd.app.state.case_journal import CaseJournal
from roverd.app.state.persistence import CASES_FILE, StateStore, encode_training_cases
from roverd.app.state.state_files import Appended, Rewritten
from roverd.core.cases import TrainingCases
from roverd.core.commands import COMMANDS, Command


def realistic_cells(n: int = 24, seed: int = 0) -> list[tuple[bytes, Command]]:
    """Packed cells of `n` felt-track views (about 21 kB a case, as the rover's frames give)."""
    from roverd.bench.core import felt_track_frame

    rng = np.random.default_rng(seed)
    packer = TrainingCases()
    return [(packer.pack(felt_track_frame(rng, COMMANDS[i % 3])), COMMANDS[i % 3]) for i in range(n)]


def _own(cells: bytes) -> bytes:
    """A case's own copy of packed cells (no two cases share one object, as in the daemon)."""
    return bytes(bytearray(cells))


def full_library(pool: list[tuple[bytes, Command]]) -> TrainingCases:
    """The roverd profile's case store, full: its demonstrations and its coached cases."""
    from roverd.app.config import RoverConfig

    config = RoverConfig()
    cases = config.cases.store(config.vision.spec())
    for i in range(3 * config.cases.per_command):
        cells, command = pool[i % len(pool)]
        cases.add_packed(_own(cells), command)
    for i in range(3 * config.cases.coached_per_command):
        cells, command = pool[i % len(pool)]
        cases.add_packed(_own(cells), command, source="approval")
    return cases


def bench_case_saves(hours: float = 1.0, decision_s: float = 0.5, correction_every: int = 10,
                     seed: int = 0) -> dict[str, float]:
    """Bytes written to the state directory by an hour of ordinary coaching (MB an hour).

    The roverd profile's full case store; coaching stores a case at every decision (an
    approval at every `decision_s`, a correction every `correction_every`-th: one every 5 s),
    commands drawn 60/20/20 F/L/R. Time is simulated; the saves are real (fsynced, in a
    temporary directory). The daemon's way: the journal saved every
    `[runtime] case_save_interval_s`. In the same process, from the same stream: the
    journal saved every `save_delay_s` (no hold-back), and the baseline, the whole case base
    rewritten at every save (the saver before journals).
    """
    from roverd.app.config import RoverConfig

    runtime = RoverConfig().runtime
    pool = realistic_cells(seed=seed)
    steps = int(hours * 3600 / decision_s)
    rng = np.random.default_rng(seed + 1)
    stream = [(k % len(pool), Command(int(rng.choice(3, p=[0.6, 0.2, 0.2]))),
               "correction" if k % correction_every == 0 else "approval") for k in range(steps)]

    def replay(interval_s: float, directory: Path | None) -> dict[str, float]:
        cases = full_library(pool)
        store = StateStore(directory, EventLog(echo=False)) if directory is not None else None
        if store is not None:
            store.prepare()
        journal = CaseJournal()
        every = max(1, round(interval_s / decision_s))
        written_version: int | None = None
        version = 0
        stats = {"bytes": 0.0, "saves": 0.0, "whole_bytes": 0.0}
        overhead = len(encode_training_cases(cases)) - cases.stored_bytes
        for k, (frame, command, source) in enumerate(stream):
            cases.add_packed(_own(pool[frame][0]), command, source=source)  # type: ignore[arg-type]
            if (k + 1) % every:
                continue
            version += 1
            data = journal.update(cases, written_version, version)()
            if store is not None:
                store.write(CASES_FILE, data)
            written_version = version
            stats["saves"] += 1
            stats["bytes"] += _size(data)
            stats["whole_bytes"] += overhead + cases.stored_bytes  # what a whole rewrite writes
        stats["compactions"] = float(journal.compactions_written)
        return stats

    with tempfile.TemporaryDirectory(prefix="roverd-bench-saves-") as tmp:
        daemon = replay(runtime.case_save_interval_s, Path(tmp))
    eager = replay(runtime.save_delay_s, None)
    scale = 1e6 * hours
    case_kb = float(np.mean([len(cells) for cells, _ in pool])) / 1e3
    return {
        "hours_simulated": hours,
        "cases_stored": float(steps),
        "case_kb": case_kb,
        "case_store_mb": full_library(pool).stored_bytes / 1e6,
        "case_save_interval_s": runtime.case_save_interval_s,
        "journal_mb_per_hour": daemon["bytes"] / scale,
        "journal_saves": daemon["saves"],
        "journal_compactions": daemon["compactions"],
        "journal_every_save_delay_mb_per_hour": eager["bytes"] / scale,
        "whole_rewrite_mb_per_hour": eager["whole_bytes"] / scale,
        "whole_rewrite_saves": eager["saves"],
        "ratio_to_whole_rewrite": daemon["bytes"] / eager["whole_bytes"],
    }


def _size(data: bytes | Appended | Rewritten) -> int:
    if isinstance(data, Appended):
        return len(data.data)
    if isinstance(data, Rewritten):
        return sum(len(content) for _, content in data.files)
    return len(data)


def bench_snapshot_deltas(new_cases: int = 10, seed: int = 0) -> dict[str, float]:
    """Bytes pickled to the evolution worker per new case: the delta on the snapshot it holds
    against the whole snapshot (what every new case cost before), the roverd profile's full
    case store and 30 road samples. Each job goes through pickle as the pool ships it and is
    run (0 generations: the lineage is rescored on the new cases)."""
    from roverd.app.config import RoverConfig
    from roverd.app.learning.evolution_supervisor import EvolutionSupervisor
    from roverd.app.learning.evolution_worker import CaseDelta, run_chunk, snapshot_of
    from roverd.bench.core import felt_track_frame
    from roverd.core.vision import RoadLibrary

    pool = realistic_cells(seed=seed)
    cases = full_library(pool)
    rng = np.random.default_rng(seed + 2)
    library = RoadLibrary()
    for _ in range(30):
        library.add_sample(felt_track_frame(rng))
    # every job on the newest cases (the per-case schedule sends them only when it grants the
    # generations they are owed, which the supervisor's task does, not `job`)
    config = RoverConfig().evolution.model_copy(update={"population": 12, "generations_per_case": 0})
    supervisor = EvolutionSupervisor(config, lambda version: snapshot_of(version, cases, library, True),
                                     lambda c, r: None, log=EventLog(echo=False))
    supervisor.begin()
    whole: list[int] = []
    deltas: list[int] = []
    for i in range(new_cases + 1):
        if i:
            cells, command = pool[i % len(pool)]
            cases.add_packed(_own(cells), command, source="approval")
            supervisor.data_changed()
        job = supervisor.job(0)
        data = pickle.dumps(job.data)
        if job.data is not None:
            (deltas if isinstance(job.data, CaseDelta) else whole).append(len(data))
        supervisor.adopt(pickle.loads(pickle.dumps(run_chunk(pickle.loads(pickle.dumps(job))))))
    full = len(pickle.dumps(snapshot_of(0, cases, library, True)))
    per_case = float(np.mean(deltas)) if deltas else float(full)
    return {
        "cases": float(len(cases)),
        "whole_snapshot_kb": full / 1e3,
        "delta_kb_per_new_case": per_case / 1e3,
        "deltas_sent": float(len(deltas)),
        "whole_snapshots_sent": float(len(whole)),
        "ratio": per_case / full,
    }


def printable(result: dict[str, Any]) -> list[str]:
    """The lines `roverd bench` prints of `bench_case_saves`."""
    r = result
    return [
        f"Case saves, an hour of coaching simulated ({r['cases_stored']:.0f} cases stored, "
        f"{r['case_kb']:.0f} kB a case, the full {r['case_store_mb']:.1f} MB store):",
        f"  journal, saved every {r['case_save_interval_s']:.0f} s: "
        f"{r['journal_mb_per_hour']:.0f} MB an hour "
        f"({r['journal_saves']:.0f} saves, {r['journal_compactions']:.0f} compactions); at every save "
        f"{r['journal_every_save_delay_mb_per_hour']:.0f} MB; the whole file at every save (before): "
        f"{r['whole_rewrite_mb_per_hour']:,.0f} MB ({r['ratio_to_whole_rewrite']:.4f}x)",
    ]
