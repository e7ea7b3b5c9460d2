"""Evolution beside the event loop: a spawn-context process pool runs chunks of generations.

The worker process keeps the Evolution between chunks (it never travels back: unpickling
it rebuilds large tables) and returns per chunk the progress and, when the best beat the
controller in use, a ready Controller. It is sent the compact case table (built off the
loop, cached per case), never the frames. The supervisor runs on the event loop: it sends new cases between
chunks, reports progress, hands every improved controller to `on_improved` (which swaps
it in, on the loop, in one assignment) and stops cleanly when asked or cancelled. Nothing
here blocks the loop: the loop only awaits futures.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import time
from collections.abc import Awaitable, Callable
from concurrent.futures import Executor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from roverd.app.logs import EventLog
from roverd.errors import RoverError
from roverd.workers import spawn_pool

if TYPE_CHECKING:
    from roverd.app.config import EvolutionConfig
    from roverd.core.cases import CaseValues, PackedCases, TrainingCases, ValuesCache
    from roverd.core.controller import Controller
    from roverd.core.evolve import Evolution, GAParams
    from roverd.core.regions import RegionLayout
    from roverd.core.vision import RoadLibrary

STATUS_HISTORY = 400  # points of the fitness curve sent in each status
MAX_WORKER_FAILURES = 3  # worker deaths in a row before a session gives up


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True)
class CaseSnapshot:
    """The training data of one moment as the worker needs it: the packed cases, the road models.

    The worker builds the case table itself (and keeps each case's integral between
    snapshots), so the daemon never holds a table: its memory stays the packed cases.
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


@dataclass(frozen=True)
class ChunkJob:
    """Run `generations` more generations of `session` (creating it from `data` if new)."""

    session: str
    layout: str
    params: GAParams
    seed: int
    generations: int
    data_version: int
    data: CaseSnapshot | None
    reference_fitness: float
    provenance: dict[str, Any]


@dataclass(frozen=True)
class ChunkResult:
    """What one chunk achieved."""

    session: str
    needs_data: bool = False
    generation: int = 0
    best_fitness: float = 1.0
    bests: list[float] = field(default_factory=list)
    controller: Controller | None = None
    seconds: float = 0.0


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


# --------------------------------------------------------------------------- the worker side


@dataclass
class _Session:
    evolution: Evolution
    library: RoadLibrary
    data_version: int
    cache: ValuesCache = field(default_factory=dict)  # each case's box values, kept between snapshots


_SESSIONS: dict[str, _Session] = {}


def run_chunk(job: ChunkJob) -> ChunkResult:
    """Worker-process entry point: one chunk of generations."""
    from roverd.core.evolve import Evolution
    from roverd.core.regions import RegionLayout

    started = time.perf_counter()
    session = _SESSIONS.get(job.session)
    if job.data is not None:
        cache = session.cache if session is not None else {}
        layout = RegionLayout.parse(job.layout)
        table, library = job.data.values(layout, cache)
        if session is None:
            _SESSIONS.clear()  # one session at a time; an old one is finished
            evolution = Evolution(layout, job.params, table, np.random.default_rng(job.seed))
            session = _Session(evolution, library, job.data.version, cache)
            _SESSIONS[job.session] = session
        else:
            session.evolution.set_table(table)
            session.library = library
            session.data_version = job.data.version
    elif session is None or session.data_version != job.data_version:
        return ChunkResult(job.session, needs_data=True)
    evolution = session.evolution
    reports = evolution.run(job.generations)
    _, best = evolution.best
    controller = None
    if best < job.reference_fitness:
        controller = evolution.controller(session.library, job.provenance)
    return ChunkResult(
        session=job.session,
        generation=evolution.generation,
        best_fitness=best,
        bests=[report.best_fitness for report in reports],
        controller=controller,
        seconds=time.perf_counter() - started,
    )


def _warm_up() -> int:
    import roverd.core.evolve  # noqa: F401  (import the heavy modules once, off the clock)

    return 0


# --------------------------------------------------------------------------- the loop side


@dataclass(frozen=True)
class Progress:
    """Evolution progress as the status shows it."""

    running: bool
    generation: int
    best_fitness: float | None
    history: list[float]

    def as_status(self) -> dict[str, object]:
        """The `evolution` entry of the status dict."""
        return {
            "running": self.running,
            "generation": self.generation,
            "best_fitness": self.best_fitness,
            "history": self.history[-STATUS_HISTORY:],
        }


class EvolutionSupervisor:
    """Runs evolution sessions in a process pool while the event loop goes on."""

    def __init__(
        self,
        config: EvolutionConfig,
        snapshot: Callable[[int], Awaitable[CaseSnapshot]],
        on_improved: Callable[[Controller, ChunkResult], None],
        *,
        on_progress: Callable[[Progress], None] | None = None,
        reference_fitness: Callable[[], float] = lambda: math.inf,
        log: EventLog | None = None,
        executor_factory: Callable[[], Executor] = spawn_pool,
        resume: bool = False,
    ) -> None:
        """`resume`: a new start carries on the last session's lineage (its population, in the
        worker) instead of a fresh one: coaching adds cases to a controller being refined."""
        from roverd.core.evolve import GAParams

        self.config = config
        self.params = GAParams.from_config(config)
        self._snapshot = snapshot
        self._on_improved = on_improved
        self._on_progress = on_progress
        self._reference = reference_fitness
        self.log = log or EventLog()
        self._executor_factory = executor_factory
        self._executor: Executor | None = None
        self._wake = asyncio.Event()
        self._active = False
        self._data_version = 0
        self._sessions = itertools.count(1)
        self._resume = resume
        self._last_session: tuple[str, int] | None = None
        self.generation = 0
        self.best_fitness: float | None = None
        self.history: list[float] = []
        self.swaps = 0
        self.chunks = 0
        self.running = False
        self.last_error = ""

    # ------------------------------------------------------------------ requests (on the loop)

    def start(self) -> None:
        """Run evolution on the current cases (a running session carries on)."""
        self._active = True
        self._wake.set()

    def stop(self, reason: str) -> None:
        """End the running session after its current chunk; its result is discarded."""
        if self._active:
            self.log("evolution_stop_requested", reason=reason)
        self._active = False
        self._wake.set()

    def data_changed(self) -> None:
        """New cases or road samples: the next chunk evolves on them."""
        self._data_version += 1
        self._wake.set()

    @property
    def progress(self) -> Progress:
        """Where evolution stands."""
        return Progress(self.running, self.generation, self.best_fitness, self.history)

    # ------------------------------------------------------------------ the task

    async def run(self) -> None:
        """Serve start/stop requests until cancelled; the pool is shut down on the way out."""
        try:
            while True:
                await self._wake.wait()
                self._wake.clear()
                if self._active:
                    await self._session()
        finally:
            self.running = False
            await self._shutdown()

    async def _ensure_executor(self) -> Executor:
        if self._executor is None:
            # The pool starts its worker on the first submit, in the submitting thread: do both
            # in a thread so the loop never waits for a process to be spawned.
            executor = await asyncio.to_thread(self._executor_factory)
            await asyncio.to_thread(lambda: executor.submit(_warm_up).result())
            self._executor = executor
        return self._executor

    async def _shutdown(self) -> None:
        executor, self._executor = self._executor, None
        if executor is None:
            return
        executor.shutdown(wait=False, cancel_futures=True)
        with contextlib.suppress(TimeoutError, asyncio.CancelledError):
            await asyncio.wait_for(asyncio.shield(asyncio.to_thread(executor.shutdown, True)), timeout=2.0)
            return
        # A chunk outlived the grace: end the worker (chunks are short; this is the last resort).
        for process in list(getattr(executor, "_processes", {}).values()):
            process.terminate()

    async def _session(self) -> None:
        resumed = self._resume and self._last_session is not None
        if resumed and self._last_session is not None:
            session, seed = self._last_session
            budget = self.generation + self.config.generations
        else:
            session = f"s{next(self._sessions)}"
            seed = self.config.seed + int(session[1:]) - 1
            budget = self.config.generations
            self.generation, self.history, self.best_fitness = 0, [], None
        self._last_session = (session, seed)
        layout = self.config.regions
        sent_version: int | None = None
        failures = 0
        reference = self._reference()
        self.running = True
        self.log(
            "evolution_started",
            resumed=resumed,
            session=session,
            layout=layout,
            seed=seed,
            population=self.params.population,
            generations=budget,
        )
        self._report()
        loop = asyncio.get_running_loop()
        try:
            while self._active:
                data = None
                if sent_version != self._data_version:
                    try:
                        data = await self._snapshot(self._data_version)
                    except RoverError as error:
                        self.last_error = str(error)
                        self.log("evolution_failed", level="error", session=session, reason=str(error))
                        self._active = False
                        break
                    if sent_version is not None:
                        # Judged on new cases, the lineage's best is the measure from now on.
                        reference = math.inf
                        budget = self.generation + self.config.generations
                    sent_version = data.version
                if data is None and self.generation >= budget:
                    self.running = False
                    self._report()
                    self.log(
                        "evolution_idle",
                        session=session,
                        generation=self.generation,
                        best_fitness=self.best_fitness,
                        reason="generation budget reached",
                    )
                    await self._wake.wait()
                    self._wake.clear()
                    self.running = self._active
                    continue
                job = ChunkJob(
                    session=session,
                    layout=layout,
                    params=self.params,
                    seed=seed,
                    generations=min(self.config.chunk_generations, budget - self.generation)
                    or self.config.chunk_generations,
                    data_version=sent_version,
                    data=data,
                    reference_fitness=reference,
                    provenance={"session": session, "seed": seed},
                )
                try:
                    executor = await self._ensure_executor()
                    result = await loop.run_in_executor(executor, run_chunk, job)
                except BrokenProcessPool:
                    self._executor = None
                    sent_version = None
                    failures += 1
                    if failures >= MAX_WORKER_FAILURES:
                        self.log(
                            "evolution_failed",
                            level="error",
                            session=session,
                            reason=f"the worker process died {failures} times in a row",
                            fix="check memory and the journal; a new start retries",
                        )
                        self._active = False
                        break
                    self.log(
                        "evolution_worker_lost",
                        level="warning",
                        session=session,
                        fix="a new worker starts; the session restarts from the cases",
                    )
                    continue
                except Exception as error:  # a failing chunk ends evolution, never the daemon
                    self.last_error = f"{type(error).__name__}: {error}"
                    self.log(
                        "evolution_failed",
                        level="error",
                        session=session,
                        reason=self.last_error,
                        fix="driving goes on; switch mode or send new cases to start again",
                    )
                    self._active = False
                    break
                failures = 0
                if not self._active:
                    break
                if result.needs_data:
                    sent_version = None
                    continue
                self.chunks += 1
                self.generation = result.generation
                self.history.extend(result.bests)
                self.best_fitness = result.best_fitness
                if result.controller is not None:
                    reference = result.best_fitness
                    self.swaps += 1
                    self._on_improved(result.controller, result)
                self._report()
        finally:
            self.running = False
            self.log(
                "evolution_ended",
                session=session,
                generation=self.generation,
                best_fitness=self.best_fitness,
                swaps=self.swaps,
            )
            self._report()

    def _report(self) -> None:
        if self._on_progress is not None:
            self._on_progress(self.progress)


# --------------------------------------------------------------------------- the benchmark


def synthetic_training(
    seed: int = 7, n_cases: int = 45, n_samples: int = 30, coached: int = 0
) -> tuple[TrainingCases, RoadLibrary]:
    """Cases and a road library from synthetic road images (a blue band on a grey floor).

    `n_cases` demonstrations, then `coached` approvals (as coaching in Autonomous stores).
    The floor is per-pixel noise: the worst case for the compressed case store.
    """
    from roverd.core.cases import TrainingCases
    from roverd.core.commands import Command
    from roverd.core.vision import RoadLibrary

    rng = np.random.default_rng(seed)
    library = RoadLibrary(capacity=n_samples)
    cases = TrainingCases(
        per_command=max(1, n_cases // 3), min_per_command=1, coached_per_command=-(-coached // 3)
    )
    total = n_cases + coached
    for i in range(max(total, n_samples)):
        command = Command(i % 3)
        image = rng.integers(90, 140, size=(480, 640, 3), dtype=np.uint8)
        centre = 320 + {Command.FORWARD: 0, Command.LEFT: -150, Command.RIGHT: 150}[command]
        centre += int(rng.integers(-30, 31))
        x0, x1 = max(0, centre - 120), min(640, centre + 120)
        noise = rng.integers(-15, 16, size=(280, x1 - x0, 3))
        image[200:, x0:x1] = np.array([200, 150, 60]) + noise
        image[420:, 270:370] = (200, 150, 60)
        if i < n_samples:
            library.add_sample(image)
        if i < total:
            cases.add(image, command, source="demonstration" if i < n_cases else "approval")
    return cases, library


def bench_loop_lag(seconds: float = 4.0, population: int = 75, regions: str = "fixed10") -> dict[str, float]:
    """Run evolution for `seconds` and measure the event loop's lag meanwhile (milliseconds).

    A 5 ms ticker measures how late the loop wakes; `loop_lag_max_ms` covers the whole run
    (worker start included), `loop_lag_max_evolving_ms` only the time after the first chunk.
    On a busy machine both include the OS scheduling the loop's thread late.
    """
    from roverd.app.config import EvolutionConfig

    cases, library = synthetic_training()
    config = EvolutionConfig(
        regions=regions, population=population, generations=100_000, chunk_generations=10
    )
    lags: list[float] = []
    running: list[float] = []  # after the first chunk: the worker is up, evolution runs
    swaps: list[float] = []

    async def main() -> dict[str, float]:
        async def snapshot(version: int) -> CaseSnapshot:
            return snapshot_of(version, cases, library)  # an instant: nothing is computed

        supervisor = EvolutionSupervisor(
            config, snapshot, lambda c, r: swaps.append(r.best_fitness), log=EventLog(echo=False)
        )
        task = asyncio.create_task(supervisor.run())
        loop = asyncio.get_running_loop()
        supervisor.start()
        end = loop.time() + seconds
        period = 0.005
        while loop.time() < end:
            due = loop.time() + period
            await asyncio.sleep(period)
            lag = max(0.0, loop.time() - due)
            lags.append(lag)
            if supervisor.chunks:
                running.append(lag)
        supervisor.stop("bench done")
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        ordered = sorted(lags)
        return {
            "seconds": seconds,
            "generations": float(supervisor.generation),
            "chunks": float(supervisor.chunks),
            "hot_swaps": float(len(swaps)),
            "best_fitness": float(supervisor.best_fitness or 1.0),
            "loop_lag_max_ms": 1000.0 * ordered[-1],
            "loop_lag_p99_ms": 1000.0 * ordered[int(0.99 * (len(ordered) - 1))],
            "loop_lag_mean_ms": 1000.0 * float(np.mean(ordered)),
            "loop_lag_max_evolving_ms": 1000.0 * max(running, default=0.0),
        }

    return asyncio.run(main())
