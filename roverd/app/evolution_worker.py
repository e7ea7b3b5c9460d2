"""The worker side of evolution: chunk jobs, their results, and `run_chunk`, which a process
pool (the daemon) or an inline executor (the simulator, tests) runs.

A job carries the lineage's whole `EvolutionState`, and its result the next one: the lineage
lives with the daemon, which saves it, never in the worker. The worker keeps only a cache,
the box values of the newest case snapshot, so a chunk without new cases costs no rebuild; a
fresh worker answers `needs_data` and is sent the snapshot again.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import Executor, Future
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from collections.abc import Callable

    from roverd.core.cases import CaseValues, PackedCases, TrainingCases, ValuesCache
    from roverd.core.controller import Controller
    from roverd.core.evolve import EvolutionState, GAParams
    from roverd.core.regions import RegionLayout
    from roverd.core.vision import RoadLibrary

T = TypeVar("T")


@dataclass(frozen=True)
class CaseSnapshot:
    """The training data of one moment as the worker needs it: the packed cases, the road models.

    The worker computes the box values itself (and keeps each case's between snapshots), so
    the daemon never holds a case table: its memory stays the packed cases.
    """

    version: int
    cases: PackedCases
    spec: dict[str, Any]
    histograms: npt.NDArray[np.float32]
    capacity: int
    mirror: bool = False  # the worker appends the mirrored cases

    def values(
        self, layout: RegionLayout, cache: ValuesCache | None = None
    ) -> tuple[CaseValues, RoadLibrary]:
        """The cases' box values under `layout` (mirrors added when asked) and the road
        library they were computed with; `cache` keeps each case's values between snapshots."""
        from roverd.core.vision import HistogramSpec, RoadLibrary

        spec = HistogramSpec.from_dict(self.spec)
        library = RoadLibrary.from_histograms(spec, self.histograms, self.capacity)
        values = self.cases.values(library, layout, cache if cache is not None else {}, mirror=self.mirror)
        return values, library


def snapshot_of(
    version: int, cases: TrainingCases, library: RoadLibrary, mirror: bool = False
) -> CaseSnapshot:
    """A snapshot of cases and road library, cheap enough for the loop (nothing is computed;
    the packed bytes are shared). `mirror`: the worker adds every case mirrored."""
    return CaseSnapshot(
        version=version,
        cases=cases.packed(),
        mirror=mirror,
        spec=library.spec.to_dict(),
        histograms=library.histograms,
        capacity=library.capacity,
    )


@dataclass(frozen=True)
class ChunkJob:
    """Run `generations` more generations of a lineage from `state` (a new one from `seed`).

    `data` is sent when the cases changed since the worker last saw them (`data_version`);
    `rescore`: the state was scored on older cases, so its generation is scored anew first.
    """

    lineage: str
    layout: str
    params: GAParams
    seed: int
    state: EvolutionState | None
    generations: int
    data_version: int
    data: CaseSnapshot | None
    reference_fitness: float
    provenance: dict[str, Any]
    rescore: bool = False


@dataclass(frozen=True)
class ChunkResult:
    """What one chunk achieved: the lineage's next state, and a Controller when its best beat
    the reference (the controller in use)."""

    lineage: str
    needs_data: bool = False
    state: EvolutionState | None = None
    best_fitness: float = 1.0
    controller: Controller | None = None
    seconds: float = 0.0

    @property
    def generation(self) -> int:
        """The lineage's generation after this chunk."""
        return self.state.generation if self.state is not None else 0


@dataclass
class _Prepared:
    lineage: str
    data_version: int
    values: CaseValues
    library: RoadLibrary
    cache: ValuesCache  # each case's box values, kept between snapshots


class _Cache(threading.local):
    """The newest lineage's prepared cases, per thread: a pool worker has one thread, and
    inline executors in several threads (a Dask worker's) must not share one."""

    prepared: dict[str, _Prepared]

    def __init__(self) -> None:
        self.prepared = {}  # one entry, never the lineage itself


_CACHE = _Cache()


def run_chunk(job: ChunkJob) -> ChunkResult:
    """Worker entry point: one chunk of generations, from the job's state to the next."""
    from roverd.core.evolve import Evolution
    from roverd.core.regions import RegionLayout

    started = time.perf_counter()
    layout = RegionLayout.parse(job.layout)
    cached = _CACHE.prepared
    prepared = cached.get(job.lineage)
    if job.data is not None:
        cache = prepared.cache if prepared is not None else {}
        values, library = job.data.values(layout, cache)
        prepared = _Prepared(job.lineage, job.data.version, values, library, cache)
        cached.clear()  # one lineage at a time
        cached[job.lineage] = prepared
    elif prepared is None or prepared.data_version != job.data_version:
        return ChunkResult(job.lineage, needs_data=True)
    if job.state is None:
        evolution = Evolution(layout, job.params, prepared.values, job.seed)
    else:
        evolution = Evolution.resume(layout, job.params, prepared.values, job.state)
        if job.rescore:
            evolution.set_table(prepared.values)
    evolution.run(job.generations)
    _, best = evolution.best
    controller = None
    if best < job.reference_fitness:
        controller = evolution.controller(prepared.library, job.provenance)
    return ChunkResult(
        lineage=job.lineage,
        state=evolution.state,
        best_fitness=best,
        controller=controller,
        seconds=time.perf_counter() - started,
    )


def warm_up() -> int:
    """Import the heavy modules once, off the clock (the pool's first job)."""
    import roverd.core.evolve  # noqa: F401

    return 0


class InlineExecutor(Executor):
    """Runs every job in this process when it is submitted: the same chunks, no pool."""

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> Future[T]:
        future: Future[T] = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as error:
            future.set_exception(error)
        return future
