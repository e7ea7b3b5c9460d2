"""Evolution beside the event loop: a lineage evolved chunk by chunk in a process pool.

A lineage is one GA run: its name, seed and generation budget, and its `EvolutionState`
value, which every chunk job carries to the worker and every result brings back. The
supervisor keeps it (the daemon saves it with its state, so a restart resumes the same
lineage), sends the cases when they changed, reports progress and hands every improved
controller to `on_improved`, which swaps it in on the loop in one assignment.

The schedule is `[evolution] generations_per_case`'s (docs/core.md, "The schedule"): 0, a
new budget of `generations` after each change of the cases; N, N more generations per
change, spent as fast as the pool goes, then idle until the next.

Two drivers share the job and result logic (`job`, `adopt`): the daemon's `run()`, which
evolves as fast as the pool goes and never blocks the loop, and the simulator, which asks
for exactly the generations its case-counted schedule grants (`job` / `adopt` around any
executor), so the same seed gives the same numbers inline or in the pool.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections import deque
from collections.abc import Callable
from concurrent.futures import Executor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import TYPE_CHECKING

from roverd.app.learning.case_schedule import CaseSchedule
from roverd.app.learning.evolution_worker import (
    CaseDelta,
    CaseSnapshot,
    ChunkJob,
    ChunkResult,
    cell_crcs,
    delta_of,
    run_chunk,
    send_in_parts,
    snapshot_fingerprint,
    warm_up,
)
from roverd.app.logs import EventLog
from roverd.app.state.lineage import Lineage as Lineage
from roverd.app.state.lineage import LineageSpec
from roverd.errors import InputError, RoverError
from roverd.workers import spawn_pool

if TYPE_CHECKING:
    from roverd.core.controller import Controller
    from roverd.core.settings import EvolutionConfig

STATUS_HISTORY = 400  # points of the fitness curve sent in each status
MAX_WORKER_FAILURES = 3  # worker deaths in a row before a lineage gives up


@dataclass(frozen=True)
class Progress:
    """Evolution progress as the status shows it."""

    running: bool
    generation: int
    best_fitness: float | None
    history: list[float]  # the best fitness of each generation, the newest `generation` last
    case_sets: tuple[int, ...] = ()  # the first generations evolved on a changed case set

    def as_status(self) -> dict[str, object]:
        """The `evolution` entry of the status dict: the newest STATUS_HISTORY points, and
        `breaks`, the indices into them where a changed case set begins (a fitness on other
        cases is not comparable with the one before it)."""
        shown = self.history[-STATUS_HISTORY:]
        first = self.generation - len(shown) + 1  # the generation of shown[0]
        return {
            "running": self.running,
            "generation": self.generation,
            "best_fitness": self.best_fitness,
            "history": shown,
            "breaks": [g - first for g in self.case_sets if 0 < g - first < len(shown)],
        }


class EvolutionSupervisor:
    """Runs lineages in a process pool while the event loop goes on."""

    def __init__(
        self,
        config: EvolutionConfig,
        snapshot: Callable[[int], CaseSnapshot],
        on_improved: Callable[[Controller, ChunkResult], None],
        *,
        on_progress: Callable[[Progress], None] | None = None,
        reference_fitness: Callable[[], float] = lambda: math.inf,
        log: EventLog | None = None,
        executor_factory: Callable[[], Executor] = spawn_pool,
        resume: bool = False,
        spec: LineageSpec | None = None,
    ) -> None:
        """`snapshot(version)`: the cases now (an instant, on the loop). `resume`: a new start
        carries on the last lineage instead of a fresh one (coaching refines a controller).
        `spec`: what lineages are evolved under (by default `config` with the default
        histogram spec, unmirrored)."""
        from roverd.core.vision import HistogramSpec

        self.config = config
        self.params = config.ga_params()
        self.spec = spec if spec is not None else LineageSpec.of(config, HistogramSpec(), mirror=False)
        self._snapshot = snapshot
        self._on_improved = on_improved
        self._on_progress = on_progress
        self._reference = reference_fitness
        self.log = log or EventLog()
        self._executor_factory = executor_factory
        self._executor: Executor | None = None
        self._wake = asyncio.Event()
        # set while the running lineage has spent what it is owed and waits for new cases (the
        # public "budget spent" signal a caller driving the runtime from outside awaits)
        self.budget_spent = asyncio.Event()
        self._active = False
        self._data_version = 0
        self._sent_version: int | None = None  # the cases the worker has
        # The snapshot the worker confirmed it holds (a delta extends it), the one on its way,
        # and each case's CRC-32 by its cells object (for the fingerprints).
        self._held: tuple[CaseSnapshot, str] | None = None
        self._pending: tuple[CaseSnapshot, str] | None = None
        self._crcs: dict[int, tuple[bytes, int]] = {}
        self.deltas_sent = 0
        self.snapshots_sent = 0
        self._scored_version: int | None = None  # the cases the lineage's state was scored on
        # the open lineage's first generations on a changed case set, newest last (a status
        # shows the breaks within its STATUS_HISTORY points only)
        self._case_sets: deque[int] = deque(maxlen=STATUS_HISTORY)
        self._numbered = 0  # the newest lineage number given (or restored): the next is one more
        self._resume = resume
        self.lineage: Lineage | None = None
        self._carry_on = False
        self._fresh = False  # a person asked for a fresh lineage: the next begin opens one
        self._idle_at: tuple[str, int] | None = None  # the lineage and generation last idle
        self._schedule = CaseSchedule()  # the per-case schedule's generations owed
        self._reference_now = math.inf
        self.swaps = 0
        self.chunks = 0
        self.running = False
        self.last_error = ""

    # ------------------------------------------------------------------ requests (on the loop)

    def restore(self, lineage: Lineage | None, numbered: int = 0) -> None:
        """A lineage from the state directory: the next start carries it on. `numbered`: the
        newest lineage number the directory recorded (of a lineage set aside, too), so a
        fresh lineage never takes an earlier one's name and seed."""
        self._numbered = max(self._numbered, numbered, lineage.number if lineage is not None else 0)
        if lineage is None:
            return
        if lineage.spec is not None and (changed := lineage.spec.differences(self.spec)):
            raise InputError(f"lineage {lineage.name}: evolved under other settings ({'; '.join(changed)}); "
                             "restore those settings or start a fresh lineage")
        lineage.spec = self.spec
        self.lineage = lineage
        self._carry_on = True
        self._scored_version = -1  # scored on cases this process never saw: score anew

    def start(self) -> None:
        """Run evolution on the current cases (a running lineage carries on)."""
        self._active = True
        self._wake.set()

    def stop(self, reason: str) -> None:
        """End the running lineage after its current chunk."""
        if self._active:
            self.log("evolution_stop_requested", reason=reason)
        self._active = False
        self._wake.set()

    def data_changed(self) -> None:
        """New cases or road samples, or some taken away: the next chunk evolves on them (per
        case, the chunks of this change's generations do, after those owed before)."""
        self._data_version += 1
        if self.lineage is not None and self._active and self.config.generations_per_case:
            self._grant(self.lineage)
        self._wake.set()

    def fresh_lineage(self) -> str | None:
        """Drop the lineage (a person asked evolution to start over): a running one ends after
        its current chunk, whose result is not taken, and the next start (at once, when
        evolution runs) opens a fresh lineage with the next number and seed. The name of the
        lineage dropped, if any."""
        old = self.lineage
        self.lineage = None
        self._schedule.owed.clear()
        self._case_sets.clear()
        self._carry_on = False
        self._fresh = True
        self._wake.set()
        self.log("lineage_dropped", lineage=old.name if old is not None else "-",
                 generation=old.generation if old is not None else 0, running=self.running)
        return old.name if old is not None else None

    @property
    def active(self) -> bool:
        """Whether evolution was asked to run (start) and not to stop since."""
        return self._active

    @property
    def generation(self) -> int:
        """The current lineage's generation (0 before any)."""
        return self.lineage.generation if self.lineage is not None else 0

    @property
    def best_fitness(self) -> float | None:
        """The current lineage's best fitness so far."""
        return self.lineage.best_fitness if self.lineage is not None else None

    @property
    def progress(self) -> Progress:
        """Where evolution stands."""
        history = self.lineage.history if self.lineage is not None else []
        return Progress(self.running, self.generation, self.best_fitness, history, tuple(self._case_sets))

    # ------------------------------------------------------------------ jobs and results

    def begin(self) -> Lineage:
        """Open a lineage: the last one carried on (resume, or restored), else a fresh one."""
        restored = self._carry_on
        carry = self.lineage is not None and (self._resume or restored)  # (None after fresh_lineage)
        self._carry_on = self._fresh = False
        self.last_error = ""  # a new start: an earlier failure is no longer the news
        if carry and self.lineage is not None:
            lineage = self.lineage
            if not restored and not self.config.generations_per_case:
                # a new budget on resuming (a restart keeps the saved one: it finishes the same
                # run); per case, only the cases changed since the last grant add to it
                lineage.budget = max(lineage.budget, lineage.generation + self.config.generations)
        else:
            # The name and seed follow from the configured seed and a count kept with the
            # lineage: a fresh lineage after a restart is s4, not s1 again with s1's seed.
            self._numbered += 1
            number = self._numbered
            lineage = Lineage(f"s{number}", self.config.seed + number - 1, self.config.regions,
                              self.config.generations, number=number, spec=self.spec)
            self.lineage = lineage
            self._scored_version = None
            self._case_sets.clear()
        self._sent_version = None
        if not carry or restored:
            # the first budget (a restored one's rest) is owed on the cases so far
            self._schedule.reset(self._data_version)
            if self.config.generations_per_case and lineage.budget > lineage.generation:
                owed = lineage.budget - lineage.generation
                self._schedule.owe(self._snapshot(self._data_version), owed)
        self._reference_now = self._reference()
        self.log("evolution_started", resumed=carry, lineage=lineage.name, layout=lineage.layout,
                 seed=lineage.seed, generation=lineage.generation,
                 population=self.params.population, generations=lineage.budget)
        return lineage

    def job(self, generations: int) -> ChunkJob:
        """The next chunk of the open lineage: `generations` more, on the newest cases."""
        lineage = self.lineage
        if lineage is None:
            raise InputError("evolution: no lineage open; call begin() first")
        data: CaseSnapshot | CaseDelta | None = None
        head = self._schedule.head
        owed = head.snapshot if head is not None else None
        if owed is not None and self._sent_version != owed.version:
            data = self._data(owed)
            self._sent_version = data.version
        elif owed is None and self._sent_version != self._data_version:
            data = self._data(self._snapshot(self._data_version))
            self._sent_version = data.version
        rescore = lineage.state is not None and self._scored_version != self._sent_version
        if rescore and self._scored_version is not None:
            # Judged on new cases, the lineage's best is the measure from now on.
            self._reference_now = math.inf
        if rescore and self._scored_version is not None and self._scored_version >= 0:
            # The curve restarts: this chunk's generations are scored on other cases. (Not a
            # restored lineage's first chunk: rescored on the cases it was saved with.)
            starts = lineage.generation + 1
            if not self._case_sets or self._case_sets[-1] != starts:  # (a retried chunk)
                self._case_sets.append(starts)
        return ChunkJob(
            lineage=lineage.name, layout=lineage.layout, params=self.params, seed=lineage.seed,
            state=lineage.state, generations=generations, data_version=self._sent_version or 0,
            data=data, reference_fitness=self._reference_now, rescore=rescore,
            provenance={"lineage": lineage.name, "seed": lineage.seed},
        )

    def _data(self, snapshot: CaseSnapshot) -> CaseSnapshot | CaseDelta:
        """What to send of `snapshot`: a delta on the snapshot the worker holds when it has
        one and fewer than half the cases are new, else the whole snapshot."""
        fingerprint = snapshot_fingerprint(snapshot, cell_crcs(snapshot.cases.cells, self._crcs))
        self._pending = (snapshot, fingerprint)
        if self._held is not None:
            delta = delta_of(snapshot, *self._held, fingerprint)
            if 2 * len(delta.added) < len(snapshot.cases):
                self.deltas_sent += 1
                return delta
        self.snapshots_sent += 1
        return snapshot

    def adopt(self, result: ChunkResult) -> bool:
        """Take a chunk's result: the lineage moves on, an improved controller is swapped in.
        False when the worker lacked the cases (the next job sends them)."""
        lineage = self.lineage
        if lineage is None or result.lineage != lineage.name:
            return False
        if result.needs_data:
            self._sent_version = None
            self._held = self._pending = None  # the whole snapshot goes next
            return False
        if self._pending is not None:  # the worker now holds what it was sent, if it says so
            self._held = self._pending if result.data_fingerprint == self._pending[1] else None
            self._pending = None
        self._scored_version = self._sent_version
        self._schedule.spend(result.generation - lineage.generation)
        lineage.state = result.state
        self.chunks += 1
        if result.controller is not None:
            self._reference_now = result.best_fitness
            self.swaps += 1
            self._on_improved(result.controller, result)
        self._report()
        return True

    # ------------------------------------------------------------------ the daemon's task

    async def run(self) -> None:
        """Serve start/stop requests until cancelled; the pool is shut down on the way out."""
        try:
            while True:
                await self._wake.wait()
                self._wake.clear()
                if self._active:
                    await self._evolve()
        finally:
            self.running = False
            await self._shutdown()

    async def _ensure_executor(self) -> Executor:
        if self._executor is None:
            # The pool starts its worker on the first submit, in the submitting thread: do both
            # in a thread so the loop never waits for a process to be spawned.
            executor = await asyncio.to_thread(self._executor_factory)
            await asyncio.to_thread(lambda: executor.submit(warm_up).result())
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

    async def _evolve(self) -> None:
        lineage = self.begin()
        failures = 0
        self.running = True
        self._report()
        loop = asyncio.get_running_loop()
        try:
            while self._active and not self._fresh:
                self._wake.clear()  # what woke this loop is read below; a later wake is news
                scored = self._scored_version
                if self.config.generations_per_case:
                    self._grant(lineage)
                elif scored is not None and scored >= 0 and scored != self._data_version:
                    # New cases for a running lineage (not a restored one's first): a new budget.
                    # A worker that lost its cases (needs_data, a new worker) brings none.
                    lineage.budget = lineage.generation + self.config.generations
                left = lineage.budget - lineage.generation
                head = self._schedule.head
                if head is not None:  # per case: a chunk evolves on one change's cases
                    left = min(left, head.generations)
                unscored = lineage.state is not None and scored != self._data_version
                if left <= 0 and not unscored:
                    await self._idle(lineage)
                    continue
                try:
                    # A restored lineage that used its budget is rescored (0 generations), never
                    # run a chunk past it.
                    job = self.job(max(0, min(self.config.chunk_generations, left)))
                except RoverError as error:
                    self._fail(lineage, str(error), "send new cases or switch mode to start again")
                    break
                try:
                    executor = await self._ensure_executor()
                    job = await send_in_parts(executor, job, self._crcs)
                    result = await loop.run_in_executor(executor, run_chunk, job)
                except BrokenProcessPool:
                    self._executor = None
                    self._sent_version = None
                    self._held = self._pending = None
                    failures += 1
                    if failures >= MAX_WORKER_FAILURES:
                        self._fail(lineage, f"the worker process died {failures} times in a row",
                                   "check memory and the journal; a new start retries")
                        break
                    self.log("evolution_worker_lost", level="warning", lineage=lineage.name,
                             fix="a new worker starts; the lineage carries on from its last state")
                    continue
                except Exception as error:  # a failing chunk ends evolution, never the daemon
                    self._fail(lineage, f"{type(error).__name__}: {error}",
                               "driving goes on; switch mode or send new cases to start again")
                    break
                failures = 0
                if self._active and not self._fresh:
                    self.adopt(result)
        finally:
            self.running = False
            if self._fresh and self._active:
                self._wake.set()  # run() opens the fresh lineage at once
            self.log("evolution_ended", lineage=lineage.name, generation=lineage.generation,
                     best_fitness=lineage.best_fitness, swaps=self.swaps)
            self._report()

    def _grant(self, lineage: Lineage) -> None:
        """The per-case schedule: what the changes of the cases since the last grant owe
        (`CaseSchedule.grant`) is the lineage's budget."""
        owed = self._schedule.grant(self._data_version, self._snapshot,
                                    self.config.generations_per_case, self.config.generations)
        if owed is not None:
            lineage.budget = lineage.generation + owed

    async def _idle(self, lineage: Lineage) -> None:
        self.running = False
        self._report()
        if self._idle_at != (lineage.name, lineage.generation):  # once per budget reached
            self._idle_at = (lineage.name, lineage.generation)
            self.log("evolution_idle", lineage=lineage.name, generation=lineage.generation,
                     best_fitness=lineage.best_fitness, reason="generation budget reached")
        self.budget_spent.set()
        await self._wake.wait()
        self.budget_spent.clear()
        self.running = self._active

    def _fail(self, lineage: Lineage, reason: str, fix: str) -> None:
        self.last_error = reason
        self.log("evolution_failed", level="error", lineage=lineage.name, reason=reason, fix=fix)
        self._active = False

    def _report(self) -> None:
        if self._on_progress is not None:
            self._on_progress(self.progress)
