"""Snapshots to the evolution worker as deltas: what a new case costs to send, the same
results as whole snapshots, and the whole snapshot again when the worker holds another."""

from __future__ import annotations

import asyncio
import contextlib
import pickle
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from roverd.app.learning import evolution_worker
from roverd.app.learning.evolution_supervisor import EvolutionSupervisor
from roverd.app.learning.evolution_worker import (
    CaseDelta,
    CaseSnapshot,
    ChunkJob,
    ChunkResult,
    hold_part,
    in_parts,
    run_chunk,
    snapshot_of,
)
from roverd.app.logs import EventLog
from roverd.bench.evolution import synthetic_training
from roverd.core.cases import TrainingCases
from roverd.core.commands import COMMANDS
from roverd.core.settings import EvolutionConfig
from roverd.core.vision import RoadLibrary

pytestmark = pytest.mark.timeout(120)
World = tuple[TrainingCases, RoadLibrary, list[bytes]]
# every chunk on the newest cases (the per-case schedule would run the first budget on the first)
CONFIG = EvolutionConfig(regions="fixed3", population=12, generations=1000, chunk_generations=3, seed=2,
                         generations_per_case=0)


@pytest.fixture(scope="module")
def world() -> World:
    cases, library = synthetic_training(seed=3, n_cases=12, n_samples=6, coached=9)
    extra, _ = synthetic_training(seed=4, n_cases=6, n_samples=1)
    return cases, library, [cells for cells, _ in extra.encoded()]


def shipped(job: ChunkJob) -> tuple[ChunkJob, int]:
    """The job as a pool worker receives it (pickled), and its size."""
    data = pickle.dumps(job)
    return pickle.loads(data), len(data)


def run(world: World, *, deltas: bool,
        tamper: bool = False) -> tuple[EvolutionSupervisor, list[tuple[str, int]], list[ChunkResult]]:
    """Four new cases, a chunk after each, every job and result pickled as the pool ships
    them; `deltas=False` sends the whole snapshot every time (as before deltas)."""
    base, library, new = world
    cases = base.copy()
    supervisor = EvolutionSupervisor(
        CONFIG, lambda version: snapshot_of(version, cases, library), lambda c, r: None,
        log=EventLog(echo=False),
    )
    evolution_worker._CACHE.held = None  # a fresh worker
    supervisor.begin()
    sent: list[tuple[str, int]] = []
    results = []
    for i in range(5):
        if i:
            cases.add_packed(new[i], COMMANDS[i % 3], source="approval")
            supervisor.data_changed()
        if not deltas:
            supervisor._held = None
        while True:
            job, size = shipped(supervisor.job(3))
            if tamper and isinstance(job.data, CaseDelta):
                job = replace(job, data=replace(job.data, added=(job.data.added[0][:-1] + b"\0",)))
                tamper = False
            if job.data is not None:  # what the cases cost to send, beside the lineage's state
                sent.append((type(job.data).__name__, size - shipped(replace(job, data=None))[1]))
            result = pickle.loads(pickle.dumps(run_chunk(job)))
            if supervisor.adopt(result):
                results.append(result)
                break
    return supervisor, sent, results


def states(results: list[ChunkResult]) -> list[tuple[object, ...]]:
    out: list[tuple[object, ...]] = []
    for result in results:
        s = result.state
        assert s is not None
        out.append((s.generation, s.population.tobytes(), s.fitness.tobytes(), tuple(s.history),
                    result.best_fitness))
    return out


def test_a_new_case_is_sent_as_a_delta_and_evolves_bit_identically(world: World) -> None:
    _, whole_sent, whole = run(world, deltas=False)
    _, sent, delta = run(world, deltas=True)
    assert [kind for kind, _ in whole_sent] == ["CaseSnapshot"] * 5
    assert [kind for kind, _ in sent] == ["CaseSnapshot"] + ["CaseDelta"] * 4
    full = whole_sent[-1][1]
    case = len(world[2][0])
    for _, size in sent[1:]:  # one new case and the places of the rest, not the whole library
        assert size < case + 1000 < full / 5
    assert states(delta) == states(whole)


def test_a_worker_holding_another_snapshot_is_sent_the_whole_one(world: World) -> None:
    cases, library, _ = world
    supervisor = EvolutionSupervisor(
        CONFIG, lambda version: snapshot_of(version, cases, library), lambda c, r: None,
        log=EventLog(echo=False),
    )
    evolution_worker._CACHE.held = None
    supervisor.begin()
    assert supervisor.adopt(run_chunk(shipped(supervisor.job(3))[0]))
    # Another lineage's snapshot reached the worker in between (another supervisor, a pool
    # of several workers): its held fingerprint is not the one the delta extends.
    other, _ = synthetic_training(seed=9, n_cases=6, n_samples=6)
    run_chunk(replace(shipped(supervisor.job(3))[0], lineage="other",
                      data=snapshot_of(99, other, library)))
    supervisor.data_changed()
    job, _ = shipped(supervisor.job(3))
    assert isinstance(job.data, CaseDelta)
    result = run_chunk(job)
    assert result.needs_data and not supervisor.adopt(result)
    again, _ = shipped(supervisor.job(3))
    assert isinstance(again.data, CaseSnapshot)
    assert supervisor.adopt(run_chunk(again))


def test_a_delta_that_rebuilds_another_snapshot_is_refused(world: World) -> None:
    _, _, whole = run(world, deltas=False)
    _, sent, results = run(world, deltas=True, tamper=True)
    # the tampered delta was refused (needs_data), the whole snapshot sent, nothing changed
    assert [kind for kind, _ in sent][:3] == ["CaseSnapshot", "CaseDelta", "CaseSnapshot"]
    assert states(results) == states(whole)
    assert np.all(np.isfinite([r.best_fitness for r in results]))


def test_a_worker_keeps_each_layouts_values_apart(world: World) -> None:
    """One process may evolve one layout after another on the same cases (an experiment's
    worker runs fixed10 and then static32 on one seed): its cache of box values must not give
    one layout's values for another's."""
    from roverd.core.regions import RegionLayout

    cases, library, _ = world
    packed = cases.packed()
    cache: dict[tuple[int, str], tuple[np.ndarray, np.ndarray]] = {}
    fixed = packed.values(library, RegionLayout.parse("fixed3"), cache, mirror=True)
    static = packed.values(library, RegionLayout.parse("static32"), cache, mirror=True)
    alone = packed.values(library, RegionLayout.parse("static32"), {}, mirror=True)
    assert fixed.values.values.shape[1] == 24 * 32
    np.testing.assert_array_equal(static.values.values, alone.values.values)
    assert static.fingerprint == alone.fingerprint == library.fingerprint()


def test_a_worker_takes_no_values_from_another_story_with_the_same_serials(world: World) -> None:
    """An experiment's worker runs one training set after another, each numbering its cases
    from 1 under the same lineage name and, from the same Train Vision, the same road library:
    the box values it keeps must be of each case's content, not only of its serial."""
    base, library, new = world
    other = TrainingCases.from_encoded(
        [(cells, int(command)) for cells, (_, command) in zip(new, base.encoded(), strict=False)],
        base.per_command, base.min_per_command, base.replacement, base.serials[: len(new)],
        base.sources[: len(new)], base.coached_per_command, base.spec)
    first = TrainingCases.from_encoded(
        [(cells, int(command)) for cells, command in base.encoded()[: len(new)]],
        base.per_command, base.min_per_command, base.replacement, base.serials[: len(new)],
        base.sources[: len(new)], base.coached_per_command, base.spec)
    assert first.serials == other.serials and first.encoded() != other.encoded()

    def job(cases: TrainingCases) -> ChunkJob:
        supervisor = EvolutionSupervisor(
            CONFIG, lambda version: snapshot_of(version, cases, library), lambda c, r: None,
            log=EventLog(echo=False))
        supervisor.begin()
        return shipped(supervisor.job(3))[0]

    evolution_worker._CACHE = evolution_worker._Cache()
    run_chunk(job(first))  # the story before, in the same worker
    after = run_chunk(job(other))
    evolution_worker._CACHE = evolution_worker._Cache()  # a fresh worker
    alone = run_chunk(job(other))
    assert after.best_fitness == alone.best_fitness
    assert after.state is not None and alone.state is not None
    np.testing.assert_array_equal(after.state.population, alone.state.population)


def test_a_whole_snapshot_goes_in_parts_each_one_message_and_evolves_bit_identically(world: World) -> None:
    """A snapshot of more than PART_BYTES of cells reaches a pool worker in parts, each one
    pickled message of about that size (the pool's feeder thread keeps the last message it
    pickled, the worker a message's pickle and what it unpickles): the same chunk as the
    whole snapshot, bit for bit."""
    cases, library, _ = world
    supervisor = EvolutionSupervisor(
        CONFIG, lambda version: snapshot_of(version, cases, library), lambda c, r: None,
        log=EventLog(echo=False))
    supervisor.begin()
    job = supervisor.job(3)
    assert isinstance(job.data, CaseSnapshot)
    case = max(len(cells) for cells in cases.packed().cells)
    part_bytes = 3 * case
    parts, last = in_parts(job, {}, part_bytes)
    assert len(parts) >= 3 and isinstance(parts[0], CaseSnapshot)
    assert all(isinstance(part, CaseDelta) for part in parts[1:]) and isinstance(last.data, CaseDelta)
    whole = len(pickle.dumps(job.data))
    models = library.histograms.nbytes  # the first part carries the road models too
    for message in [*parts, last.data]:
        assert len(pickle.dumps(message)) < part_bytes + case + models + 2000 < whole / 2
    assert in_parts(job, {}, 10 * whole) == ([], job)  # small enough: sent whole

    evolution_worker._CACHE = evolution_worker._Cache()
    assert all(hold_part(pickle.loads(pickle.dumps(part))) for part in parts)
    parted = run_chunk(shipped(last)[0])
    evolution_worker._CACHE = evolution_worker._Cache()
    alone = run_chunk(shipped(job)[0])
    assert parted.data_fingerprint == alone.data_fingerprint != ""
    assert states([parted]) == states([alone])
    # a worker that lost a part (another snapshot in between) asks for the whole one
    evolution_worker._CACHE = evolution_worker._Cache()
    assert all(hold_part(part) for part in parts[:-1])
    assert run_chunk(last).needs_data


class PickledPool(ProcessPoolExecutor):
    """A process pool as its queue sees it, without the process: every call is pickled (its
    size kept, by function) and run here."""

    def __init__(self) -> None:
        super().__init__(max_workers=1)
        self.messages: list[tuple[str, int]] = []

    def submit(self, fn: Any, /, *args: Any, **kwargs: Any) -> Future[Any]:
        data = pickle.dumps((fn, args, kwargs))
        self.messages.append((fn.__name__, len(data)))
        call, given, named = pickle.loads(data)
        future: Future[Any] = Future()
        future.set_result(call(*given, **named))
        return future


async def test_the_supervisor_sends_a_pool_worker_a_whole_snapshot_in_parts(
    world: World, monkeypatch: pytest.MonkeyPatch
) -> None:
    cases, library, _ = world
    case = max(len(cells) for cells in cases.packed().cells)
    monkeypatch.setattr(evolution_worker, "PART_BYTES", 3 * case)
    pools: list[PickledPool] = []

    def pool() -> PickledPool:
        pools.append(PickledPool())
        return pools[-1]

    evolution_worker._CACHE = evolution_worker._Cache()
    supervisor = EvolutionSupervisor(
        CONFIG, lambda version: snapshot_of(version, cases, library), lambda c, r: None,
        log=EventLog(echo=False), executor_factory=pool)
    task = asyncio.create_task(supervisor.run())
    try:
        supervisor.start()
        for _ in range(500):
            if supervisor.chunks >= 2:
                break
            await asyncio.sleep(0.01)
        assert supervisor.chunks >= 2 and supervisor.snapshots_sent == 1
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    messages = pools[0].messages
    names = [name for name, _ in messages]
    first = names.index("run_chunk")
    assert names[:first] == ["warm_up"] + ["hold_part"] * (first - 1) and first >= 4
    whole = len(pickle.dumps(snapshot_of(0, cases, library)))
    assert max(size for _, size in messages) < 3 * case + case + library.histograms.nbytes + 5000 < whole / 2
