"""Learning: the evolution supervisor wired to the daemon's cases, controller and state files."""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Executor

from roverd.app.daemon.notices import swap_line
from roverd.app.daemon.shared import Daemon
from roverd.app.learning.evolution_supervisor import EvolutionSupervisor, Progress
from roverd.app.learning.evolution_worker import CaseSnapshot, ChunkResult, snapshot_of
from roverd.app.state.lineage import LineageSpec
from roverd.app.state.persistence import CONTROLLER_FILE, HISTORY_FILE, LINEAGE_FILE
from roverd.core import mode_events
from roverd.core.confidence import Voters, best_genomes
from roverd.core.controller import Controller
from roverd.core.regions import RegionLayout


class Learning:
    """Owns the `EvolutionSupervisor`: sends it the cases, swaps in what it improves, saves."""

    def __init__(
        self, daemon: Daemon, mark: Callable[[str], None], executor_factory: Callable[[], Executor]
    ) -> None:
        """`mark(name)`: the state behind state file `name` changed (the saver's)."""
        self.daemon = daemon
        self.mark = mark
        self.restored: Controller | None = None  # the controller read back at start, if any
        c = daemon.config
        self.supervisor = EvolutionSupervisor(
            c.evolution,
            self.snapshot,
            self.hot_swap,
            on_progress=self._progress,
            reference_fitness=self._reference_fitness,
            log=daemon.log,
            executor_factory=executor_factory,
            resume=daemon.config.learning.coaching,
            spec=LineageSpec.of(c.evolution, c.vision.spec(), c.learning.mirror),
        )

    def snapshot(self, version: int) -> CaseSnapshot:
        """The cases now: an instant on the loop, where alone cases are added (the packed
        bytes are shared); the worker computes the box values, so recording never waits."""
        s = self.daemon.state
        return snapshot_of(version, s.cases, s.library, self.daemon.config.learning.mirror)

    def _reference_fitness(self) -> float:
        controller = self.daemon.state.controller
        return controller.fitness if controller is not None else float("inf")

    def hot_swap(self, controller: Controller, result: ChunkResult) -> None:
        """Swap in an improved controller: one assignment on the loop, atomic for readers."""
        d = self.daemon
        previous = d.state.controller
        d.state.controller = controller
        d.state.familiar = result.familiar  # the cases' values under its regions (the worker's)
        d.events.put_nowait(mode_events.ControllerChanged(True))
        d.state.history.swap(result.generation, result.best_fitness, time.time())
        # no generation evolved since the one in use: the same lineage's best, scored on the
        # cases now (a restored controller's first chunk, or new cases): not a new controller
        rescored = previous is not None and result.generation <= previous.provenance.get("generation", -1)
        cases = d.state.cases
        d.state.routine = swap_line(result.generation, result.best_fitness,
                                    sum(cases.counts) + sum(cases.coached_counts),
                                    rescored=rescored, restored=previous is self.restored)
        # the routine line too: the status carries only the newest, so a swap straight after
        # another is on the page for less than a status interval, and the journal keeps it
        d.log("controller_swapped", generation=result.generation, fitness=result.best_fitness,
              previous=previous.fitness if previous is not None else None, line=d.state.routine)
        self.mark(CONTROLLER_FILE)
        self.mark(HISTORY_FILE)

    def _progress(self, progress: Progress) -> None:
        lineage = self.supervisor.lineage
        # Only the generations since the last report are looked at: a report costs the same
        # at generation 10 and at generation 1,000,000.
        history = self.daemon.state.history
        if lineage is not None and history.extend(lineage.name, progress.generation, progress.history):
            self.mark(HISTORY_FILE)
        if lineage is not None:  # a fresh one too: its number must outlive a restart
            self.mark(LINEAGE_FILE)
        self.refresh_voters()

    def refresh_voters(self) -> None:
        """The lineage's best few nets, who vote on each decision (`[learning] ask_voters`)."""
        lineage = self.supervisor.lineage
        state = lineage.state if lineage is not None else None
        if state is None or not state.evaluated:
            self.daemon.state.voters = None
            return
        genomes = best_genomes(state.population, state.fitness, self.daemon.config.learning.ask_voters)
        self.daemon.state.voters = Voters.of(RegionLayout.parse(state.layout), genomes)
