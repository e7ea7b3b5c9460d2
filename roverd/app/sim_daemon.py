"""The daemon's parts on the simulated rover, in simulated time: what `roverd sim` runs.

The operator is a remote client: its presses go through the `RemoteSession` (rate limits,
claim, dead-man) into the mode machine, whose effects are carried out here: a drive step
moves the simulated rover, a road sample or a training case is taken from the camera's
newest frame into the road library and the case store, a decision runs the controller in
use, and evolution runs through the `EvolutionSupervisor`'s jobs (its lineage, chunks and
hot-swap) on an executor: the daemon's process pool, or inline.

Time advances one decision interval per step, and evolution gets exactly the generations
the story grants, so the same seed gives the same numbers inline or in the pool.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import Executor, Future
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from roverd.app.daemon import translate
from roverd.app.evolution_supervisor import EvolutionSupervisor
from roverd.app.evolution_worker import CaseSnapshot, ChunkResult, run_chunk, snapshot_of
from roverd.app.logs import EventLog
from roverd.core import modes
from roverd.core import remote as remote_messages
from roverd.core.commands import Command
from roverd.core.remote_session import RemoteSession
from roverd.core.settings import mode_machine
from roverd.errors import InputError
from roverd.sim.track import Pose, wrap_angle

if TYPE_CHECKING:
    from roverd.app.config import RoverConfig
    from roverd.core.controller import Controller, Decider
    from roverd.sim.render import Renderer
    from roverd.sim.rover import SimRover
    from roverd.sim.settings import SimConfig

ImageU8 = npt.NDArray[np.uint8]
OPERATOR = "operator"


class SimulatedDaemon:
    """Mode machine, remote policy, road library, case store and evolution supervisor, with
    the simulated rover and camera standing in for the devices."""

    def __init__(
        self,
        config: RoverConfig,
        executor: Executor,
        *,
        on_swap: Callable[[Controller, ChunkResult], None] | None = None,
    ) -> None:
        self.config = config
        self.executor = executor
        self.now = 0.0
        self.library = config.vision.library()
        self.cases = config.cases.store(self.library.spec)
        self.machine = mode_machine(config.drive, config.learning)
        remote = config.remote
        self.remote = RemoteSession(remote.hold_timeout_s, remote.max_messages_per_s)
        self.supervisor = EvolutionSupervisor(
            config.evolution, self._snapshot, self._swap, log=EventLog(echo=False),
            resume=config.learning.coaching,
        )
        self.controller: Controller | None = None
        self.decider: Decider | None = None
        self.rover: SimRover | None = None  # the chassis a drive step moves
        self.frame: ImageU8 | None = None  # the camera's newest frame
        self.rejected: list[str] = []
        self._on_swap = on_swap
        self._pending: tuple[Future[ChunkResult], int] | None = None
        self._connect()

    # ------------------------------------------------------------------ the operator's remote

    def _connect(self) -> None:
        self.remote.connect(OPERATOR, self.now)
        self.send(remote_messages.ClaimMessage())

    def send(self, message: remote_messages.ClientMessage) -> None:
        """One message from the operator's phone, now."""
        # the operator reads no replies: it watches the rover
        self._deliver(self.remote.receive(OPERATOR, message, self.now).events)

    def set_mode(self, mode: remote_messages.ModeName) -> None:
        """The operator switches the mode."""
        self.send(remote_messages.ModeMessage(mode=mode))
        if self.machine.mode.value != mode:
            raise InputError(f"mode {mode}: refused ({'; '.join(self.rejected[-1:])})")

    def press(self, frame: ImageU8, command: Command) -> None:
        """The operator presses `command` for one step while the camera shows `frame`."""
        self.frame = frame
        self.send(remote_messages.DriveMessage(command=command.letter))
        self.send(remote_messages.ReleaseMessage())

    def _deliver(self, events: list[remote_messages.RemoteEvent]) -> None:
        for event in events:
            translated = translate(event)
            if isinstance(translated, modes.Event):
                self.handle(translated)

    # ------------------------------------------------------------------ the control loop's part

    def handle(self, event: modes.Event) -> None:
        """Feed one event to the mode machine and carry out what it says."""
        self._apply(self.machine.handle(event, self.now))
        self._apply(self.machine.tick(self.now))

    def advance(self, seconds: float) -> None:
        """Let `seconds` of simulated time pass (step ends, dead-man timers)."""
        self.now += seconds
        self._deliver(self.remote.tick(self.now))
        self._apply(self.machine.tick(self.now))

    def _apply(self, effects: list[modes.Effect]) -> None:
        for effect in effects:
            if isinstance(effect, modes.Drive):
                if self.rover is None:
                    raise InputError("simulated daemon: no rover to drive")
                self.rover.step(effect.command)  # one thesis-style drive step of the chassis
            elif isinstance(effect, modes.TakeRoadSample):
                self.library.add_sample(self._newest_frame(), self.config.vision.patch)
                self.supervisor.data_changed()
            elif isinstance(effect, modes.RecordCase):
                if self.cases.add(self._newest_frame(), effect.command, source=effect.kind):
                    self.supervisor.data_changed()
                    self.handle(modes.CasesChanged(self.cases.counts, self.cases.ready))
            elif isinstance(effect, modes.StartEvolution):
                self.supervisor.start()
                self.supervisor.begin()
            elif isinstance(effect, modes.StopEvolution):
                self.supervisor.stop(effect.reason)
            elif isinstance(effect, modes.Rejected):
                self.rejected.append(f"{effect.request}: {effect.reason}")

    def _newest_frame(self) -> ImageU8:
        if self.frame is None:
            raise InputError("simulated daemon: the camera has no frame yet")
        return self.frame

    # ------------------------------------------------------------------ Autonomous

    def decide(self, frame: ImageU8) -> Command | None:
        """The step's decision: the machine asks, the controller in use answers on `frame`
        (None when the machine asked for nothing: a step is under way, or a fault)."""
        self.frame = frame
        self._apply(self.machine.tick(self.now))
        if not self.machine.awaiting_decision or self.controller is None:
            return None
        if self.decider is None or self.decider.controller is not self.controller:
            self.decider = self.config.learning.decider(self.controller)
        return self.decider.decide(frame)

    def drive_decided(self, command: Command | None) -> None:
        """Hand the decision back: the machine drives it (or records an approval first)."""
        self.handle(modes.Decided(command))

    def decide_or_hold(self, frame: ImageU8) -> Command:
        """The rover's own command for the step starting now (coaching asks every step)."""
        command = self.decide(frame)
        if command is None:
            raise InputError("simulated daemon: Autonomous asked for no decision at a step")
        return command

    def coach_step(self, frame: ImageU8, own: Command, judged: Command) -> None:
        """One coached step: the operator presses `judged` when it differs from the rover's
        `own` (a correction, driven at once), else the rover's decision drives (an approval
        while the operator is watching); then the interval passes."""
        self.frame = frame
        if judged != own:
            self.send(remote_messages.DriveMessage(command=judged.letter))
            self.drive_decided(own)  # too late: the press took this step
            self.send(remote_messages.ReleaseMessage())
        else:
            self.drive_decided(own)
        self.advance(self.config.drive.decision_interval_s)

    def reset_decider(self) -> None:
        """The rover was put down by hand: the decision rule forgets its last command."""
        if self.decider is not None:
            self.decider.reset()

    # ------------------------------------------------------------------ evolution

    def _snapshot(self, version: int) -> CaseSnapshot:
        return snapshot_of(version, self.cases, self.library, self.config.learning.mirror)

    def _swap(self, controller: Controller, result: ChunkResult) -> None:
        self.controller = controller  # one assignment: the next decision uses it
        self.handle(modes.ControllerChanged(True))
        if self._on_swap is not None:
            self._on_swap(controller, result)

    def start_generations(self, generations: int) -> None:
        """Submit a chunk of `generations` on the cases as they are now; it runs while the
        rover drives on, and is adopted by `finish_generations`."""
        self.finish_generations()
        if generations > 0:
            job = self.supervisor.job(generations)
            self._pending = (self.executor.submit(run_chunk, job), generations)

    def finish_generations(self) -> None:
        """Adopt the chunk under way, if any (its hot-swap happens now)."""
        if self._pending is None:
            return
        (future, generations), self._pending = self._pending, None
        result = future.result()
        while result.needs_data:  # a fresh worker: the job goes again with the cases
            self.supervisor.adopt(result)
            result = self.executor.submit(run_chunk, self.supervisor.job(generations)).result()
        self.supervisor.adopt(result)

    def evolve(self, generations: int) -> None:
        """Run `generations` more now, chunk by chunk as the daemon does."""
        chunk = max(1, self.config.evolution.chunk_generations)
        target = self.supervisor.generation + generations
        while self.supervisor.generation < target:
            self.start_generations(min(chunk, target - self.supervisor.generation))
            self.finish_generations()

    @property
    def generation(self) -> int:
        """The lineage's generation."""
        return self.supervisor.generation


class AutonomousDriver:
    """The rover in Autonomous on a test lap: the camera renders, the daemon decides and drives.

    The `Driver` of the test procedure (`roverd.sim.course.run_lap`); the operator only puts
    the rover down by hand (placement noise) after a failed corner.
    """

    def __init__(
        self, daemon: SimulatedDaemon, renderer: Renderer, rover: SimRover, sim: SimConfig,
        rng: np.random.Generator,
    ) -> None:
        self.daemon = daemon
        self.renderer = renderer
        self.rover = rover
        self.sim = sim
        self.rng = rng
        self.commands = [0, 0, 0]

    def place(self, pose: Pose) -> Pose:
        """Put the rover down by hand: centred and aligned up to the placement noise."""
        sim = self.sim
        dx, dy = self.rng.normal(0.0, sim.placement_noise_m, 2)
        dh = math.radians(float(self.rng.normal(0.0, sim.placement_noise_deg)))
        placed = Pose(pose.x + float(dx), pose.y + float(dy), wrap_angle(pose.heading + dh))
        self.rover.place(placed)
        self.renderer.reset()
        self.daemon.reset_decider()
        return placed

    def step(self) -> Pose:
        """One decision interval: render, decide, drive the step, let the interval pass."""
        daemon = self.daemon
        daemon.rover = self.rover
        frame = self.renderer.render(self.rover.pose, self.rng, self.rover.yaw_rate)
        command = daemon.decide(frame)
        if command is not None:
            self.commands[int(command)] += 1
        daemon.drive_decided(command)
        daemon.advance(daemon.config.drive.decision_interval_s)
        return self.rover.pose
