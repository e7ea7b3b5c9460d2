"""The daemon's lifecycle: one TaskGroup owns every loop, one stop Event ends them all.

Loops: camera (fresh frames, staleness, video to the remotes), control (the only consumer
of the event queue; feeds the mode machine and carries out its effects), each remote, the
motor link's run(), the evolution supervisor, safety (loop lag and link health), status
(remotes, sd_notify STATUS and WATCHDOG) and persistence (coalesced atomic saves).

Every path out stops the motors first. A stop request runs in two stages: stop the motors
and the evolution, save, then cancel the loops and wait up to `grace_s`; if that is not
enough, the motors get the out-of-band stop and `on_force` ends the process.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import deque
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from roverd.app.evolution_supervisor import EvolutionSupervisor, Progress
from roverd.app.evolution_worker import CaseSnapshot, ChunkResult, snapshot_of
from roverd.app.logs import EventLog
from roverd.app.persistence import (
    CASES_FILE,
    CONTROLLER_FILE,
    HISTORY_FILE,
    LIBRARY_FILE,
    LINEAGE_FILE,
    StateStore,
    encode_history,
    encode_library,
    encode_training_cases,
)
from roverd.app.sdnotify import Notifier
from roverd.core import modes
from roverd.core import remote as remote_events
from roverd.core.commands import Command
from roverd.core.settings import mode_machine
from roverd.errors import RoverError
from roverd.ports import Camera, Frame, MonotonicClock, MotorLink, RemoteChannel
from roverd.workers import spawn_pool

if TYPE_CHECKING:
    from concurrent.futures import Executor

    from roverd.app.config import RoverConfig
    from roverd.core.cases import TrainingCases
    from roverd.core.controller import Controller, Decider
    from roverd.core.vision import RoadLibrary

LINK_CALL_TIMEOUT_S = 0.5  # a drive/stop call that takes longer counts as a link fault
MOTOR_LOG_KEEP = 10_000  # newest motor actions kept in memory (a day of steps would be ~350k)
TRANSIENT_TASKS = ("record", "sample", "decision")  # short tasks the control loop starts
LAG_SAMPLES = 3000  # safety-loop lag samples kept (5 minutes at the default 0.1 s)
LAG_WINDOW_S = 5.0  # the status's loop lag figures cover this much of the recent past
INTERVENTIONS_KEPT = 1000  # newest coaching presses kept for the interventions-per-minute figure
INTERVENTION_WINDOW_S = 60.0  # interventions per minute are counted over this much time


@dataclass
class Devices:
    """The outside world as the runtime sees it, chosen by configuration."""

    camera: Camera
    link: MotorLink
    remotes: Sequence[RemoteChannel] = ()


@dataclass(frozen=True, slots=True)
class _Beat:
    """Liveness probe sent through the event queue by the status loop."""

    sent: float


@dataclass
class Session:
    """The mutable state the runtime owns (changed only on the event loop)."""

    library: RoadLibrary
    cases: TrainingCases
    controller: Controller | None = None
    history: dict[str, Any] = field(default_factory=dict)
    decision: Command | None = None
    outputs: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    notice: str = ""
    decider: Decider | None = None


class _Shutdown(Exception):
    """Raised inside the TaskGroup to end it after a clean stop."""


def translate(item: object) -> modes.Event | _Beat | None:
    """A remote event (roverd.core.remote) or an internal event as a mode-machine event."""
    if isinstance(item, remote_events.Drive):
        return modes.DriveHeld(item.command)
    if isinstance(item, remote_events.Release):
        return modes.Released(item.reason)
    if isinstance(item, remote_events.Stop):
        return modes.StopPressed(item.client)
    if isinstance(item, remote_events.Reset):
        return modes.ResetPressed(item.client)
    if isinstance(item, remote_events.SetMode):
        return modes.ModeRequested(modes.Mode(item.mode))
    if isinstance(item, _Beat):
        return item
    if isinstance(item, modes.Event):
        return item
    return None


class Runtime:
    """Runs the daemon until `request_stop` (or a signal handler calling it)."""

    def __init__(
        self,
        config: RoverConfig,
        devices: Devices,
        store: StateStore,
        *,
        log: EventLog | None = None,
        notifier: Notifier | None = None,
        clock: MonotonicClock | None = None,
        executor_factory: Callable[[], Executor] = spawn_pool,
        on_force: Callable[[], None] | None = None,
        side_tasks: Sequence[Callable[[], Coroutine[Any, Any, None]]] = (),
    ) -> None:
        self.config = config
        self.devices = devices
        self.store = store
        self.log = log or EventLog()
        self.notifier = notifier or Notifier(None)
        self.clock = clock or MonotonicClock()
        self.on_force = on_force
        self.side_tasks = tuple(side_tasks)
        self.spec = config.vision.spec()
        self.session = Session(library=config.vision.library(), cases=config.cases.store(self.spec))
        self.machine = mode_machine(config.drive, config.learning)
        self._interventions: deque[float] = deque(maxlen=INTERVENTIONS_KEPT)
        self.events: asyncio.Queue[Any] = asyncio.Queue()
        from roverd.app.remote_hub import RemoteHub

        # One remote policy (driver, rate limits, dead-man) shared by every remote.
        self.remote_hub = RemoteHub.from_config(config.remote, self.events, self.clock)
        self.stop_event = asyncio.Event()
        self.stop_reason = ""
        self.ready = asyncio.Event()
        self.supervisor = EvolutionSupervisor(
            config.evolution,
            self._snapshot,
            self._hot_swap,
            on_progress=self._progress,
            reference_fitness=self._reference_fitness,
            log=self.log,
            executor_factory=executor_factory,
            resume=config.learning.coaching,
        )
        self._cases_lock = asyncio.Lock()
        self._save_lock = asyncio.Lock()
        # Every change of a state file bumps its version; a save records the version it copied.
        # A file is dirty while its newest version is not the one written, so a change made
        # during a write is never marked clean by that write.
        self._changed: dict[str, int] = {}
        self._written: dict[str, int] = {}
        self._dirty_event = asyncio.Event()
        self._beats: dict[str, float] = {}
        self._camera_stale = False
        self._last_frame_rx: float | None = None
        self._last_decided_seq = -1
        self._last_status_text = ""
        self._tasks: dict[str, asyncio.Task[Any]] = {}
        self._transient: set[asyncio.Task[Any]] = set()
        self._stops_reported = 0
        self._lags: deque[tuple[float, float]] = deque(maxlen=LAG_SAMPLES)  # (loop time, lag)
        self.motor_log: list[tuple[str, int, int]] = []  # (action, left, right), newest last
        self.exit_code = 0
        self._stopping = False
        self._group: asyncio.TaskGroup | None = None

    # ------------------------------------------------------------------ public

    def request_stop(self, reason: str) -> None:
        """Begin the two-stage stop (safe to call more than once)."""
        if not self.stop_event.is_set():
            self.stop_reason = reason
            self.log("shutdown_requested", reason=reason)
            self.stop_event.set()

    def restore(self) -> None:
        """Load the state directory into the session (bad files are quarantined)."""
        self.store.prepare()
        c = self.config
        restored = self.store.restore(
            self.spec, c.vision.capacity, c.cases.per_command, c.cases.min_per_command,
            c.cases.replacement, c.cases.coached_per_command,
        )
        if restored.library is not None:
            self.session.library = restored.library
        if restored.cases is not None:
            self.session.cases = restored.cases
        if restored.controller is not None:
            self.session.controller = restored.controller
        self.session.history = restored.history or {"fitness": [], "swaps": []}
        if restored.lineage is not None:
            self.supervisor.restore(restored.lineage)
        self.machine.cases_ready = self.session.cases.ready
        self.machine.has_controller = self.session.controller is not None

    async def run(self) -> int:
        """Serve until stopped; returns the exit code (0 after a clean stop)."""
        try:
            async with asyncio.TaskGroup() as group:
                self._group = group
                self._start(group, "stopper", self._stopper())
                self._start(group, "link", self.devices.link.run())
                self._start(group, "camera", self._camera_loop())
                self._start(group, "control", self._control_loop())
                self._start(group, "safety", self._safety_loop())
                self._start(group, "status", self._status_loop())
                self._start(group, "persist", self._persist_loop())
                self._start(group, "evolution", self.supervisor.run())
                self._start(group, "remote_hub", self.remote_hub.run())
                for i, remote in enumerate(self.devices.remotes):
                    self._start(group, f"remote{i}", remote.run(self.remote_hub))
                for i, side in enumerate(self.side_tasks):
                    self._start(group, f"side{i}", side())
                self.ready.set()
                self.notifier.ready(self._status_text())
                self.log("ready", mode=self.machine.mode.value, remotes=len(self.devices.remotes))
        except* _Shutdown:
            pass
        except* BaseException as group_error:
            self._emergency("crash")
            for error in group_error.exceptions:
                self.log("crashed", level="error", error=f"{type(error).__name__}: {error}")
            raise
        finally:
            self.notifier.close()
        self.log("stopped", reason=self.stop_reason, code=self.exit_code)
        return self.exit_code

    def _start(self, group: asyncio.TaskGroup, name: str, coro: Any) -> None:
        task = group.create_task(coro, name=name)
        if name in TRANSIENT_TASKS:
            # many at once: each is kept until done, so the stopper can wait for every one
            self._transient.add(task)
            task.add_done_callback(self._transient.discard)
        else:
            self._tasks[name] = task

    # ------------------------------------------------------------------ stopping

    async def _stopper(self) -> None:
        await self.stop_event.wait()
        self._stopping = True
        self.notifier.stopping()
        # Stage 1: motors first, then evolution; then save what there is.
        await self._motor_stop(f"shutdown: {self.stop_reason}")
        self.supervisor.stop("shutdown")
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.runtime.grace_s
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(self.config.runtime.grace_s / 2):
                # cases and samples taken before the stop are stored, then everything saved
                storing = [t for t in self._transient if t.get_name() != "decision"]
                if storing:
                    await asyncio.wait(storing)
                await self._save(self.dirty())
        # Stage 2: every loop but the link ends, the final stop goes out, then the link ends.
        others = [t for n, t in self._tasks.items() if n not in ("stopper", "link")]
        others += list(self._transient)
        for task in others:
            task.cancel()
        _, pending = await asyncio.wait(others, timeout=max(0.1, deadline - loop.time()))
        if pending:
            self._force([t.get_name() for t in pending])
        await self._motor_stop("final")
        link = self._tasks["link"]
        link.cancel()
        _, pending = await asyncio.wait([link], timeout=max(0.1, deadline - loop.time()))
        if pending:
            self._force(["link"])
        raise _Shutdown

    def _force(self, names: list[str]) -> None:
        self._emergency("forced")
        self.exit_code = 1
        self.log("shutdown_forced", level="error", pending=",".join(names))
        if self.on_force is not None:
            self.on_force()

    def emergency(self, reason: str) -> bool:
        """The out-of-band stop, now; False (logged `estop_failed`, a link fault) if it failed."""
        return self._emergency(reason)

    def _emergency(self, reason: str) -> bool:
        try:
            self.devices.link.emergency_stop()
        except Exception as error:  # any failure is reported, never taken for a stop
            detail = f"{type(error).__name__}: {error}"
            self._motor_record("estop_failed", 0, 0)
            self.log("estop_failed", level="error", reason=reason, error=detail,
                     fix="the firmware stops the motors 0.5 s after the last line; check the link")
            self.events.put_nowait(modes.FaultRaised("link", f"e-stop failed: {detail}"))
            return False
        self._motor_record("estop", 0, 0)
        self.log("motor", action="estop", reason=reason)
        return True

    # ------------------------------------------------------------------ motors

    def _motor_record(self, action: str, left: int, right: int) -> None:
        self.motor_log.append((action, left, right))
        if len(self.motor_log) > 2 * MOTOR_LOG_KEEP:
            del self.motor_log[:-MOTOR_LOG_KEEP]  # trimmed in bulk: appends stay O(1)

    async def _motor_stop(self, reason: str) -> None:
        self._motor_record("stop", 0, 0)
        self.log("motor", action="stop", reason=reason)
        try:
            async with asyncio.timeout(LINK_CALL_TIMEOUT_S):
                await self.devices.link.stop()
        except (TimeoutError, RoverError, OSError) as error:
            self._emergency(f"stop failed: {error or type(error).__name__}")
            self.events.put_nowait(modes.FaultRaised("link", f"stop failed: {error}"))

    async def _motor_drive(self, command: Command) -> None:
        if self._stopping:
            return  # once a stop began nothing drives again
        left, right = self.config.drive.wheels(command)
        self._motor_record("drive", left, right)
        self.log("motor", action="drive", command=command.letter, left=left, right=right)
        try:
            async with asyncio.timeout(LINK_CALL_TIMEOUT_S):
                await self.devices.link.drive(left, right)
        except (TimeoutError, RoverError, OSError) as error:
            self._emergency(f"drive failed: {error or type(error).__name__}")
            self.events.put_nowait(modes.FaultRaised("link", f"drive failed: {error}"))

    # ------------------------------------------------------------------ control

    async def _control_loop(self) -> None:
        while True:
            deadline = self.machine.next_deadline()
            item: Any = None
            if deadline is None:
                item = await self.events.get()
            else:
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout_at(self._loop_time_of(deadline)):
                        item = await self.events.get()
            now = self.clock.now()
            if item is None:
                await self._apply(self.machine.tick(now))
                continue
            event = translate(item)
            if isinstance(event, _Beat):
                self._beats["control"] = asyncio.get_running_loop().time()
                continue
            if event is None:
                self.log("event_ignored", level="warning", item=type(item).__name__)
                continue
            await self._apply(self.machine.handle(event, now))
            await self._apply(self.machine.tick(self.clock.now()))

    def _loop_time_of(self, clock_time: float) -> float:
        loop = asyncio.get_running_loop()
        return loop.time() + (clock_time - self.clock.now())

    async def _apply(self, effects: list[modes.Effect]) -> None:
        for effect in effects:
            if isinstance(effect, modes.Drive):
                await self._motor_drive(effect.command)
            elif isinstance(effect, modes.StopMotors):
                await self._motor_stop(effect.reason)
            elif isinstance(effect, modes.EmergencyStop):
                self._emergency(effect.reason)
                await self._motor_stop(effect.reason)
            elif isinstance(effect, modes.TakeRoadSample):
                self._take_sample()
            elif isinstance(effect, modes.RecordCase):
                self._record_case(effect.command, effect.kind)
            elif isinstance(effect, modes.Intervened):
                self._interventions.append(self.clock.now())
                self.log("intervention", command=effect.command.letter, total=self.machine.interventions)
            elif isinstance(effect, modes.RequestDecision):
                self._start_decision()
            elif isinstance(effect, modes.StartEvolution):
                self.supervisor.start()
            elif isinstance(effect, modes.StopEvolution):
                self.supervisor.stop(effect.reason)
            elif isinstance(effect, modes.ModeChanged):
                self.log("mode", old=effect.old.value, new=effect.new.value, reason=effect.reason)
                self.session.notice = f"mode {effect.new.value}: {effect.reason}"
            elif isinstance(effect, modes.Rejected):
                self.log("rejected", request=effect.request, reason=effect.reason)
                self.session.notice = f"{effect.request}: {effect.reason}"

    def _fresh_frame(self, what: str) -> Frame | None:
        frame = self.devices.camera.latest()
        if frame is None or self._camera_stale:
            self.session.notice = f"{what}: no fresh camera frame"
            self.log("rejected", request=what, reason="no fresh camera frame")
            return None
        return frame

    def _take_sample(self) -> None:
        frame = self._fresh_frame("road sample")
        if frame is not None and self._group is not None:
            self._start(self._group, "sample", self._store_sample(frame))

    async def _store_sample(self, frame: Frame) -> None:
        library = self.session.library
        try:
            # the histogram is computed off the loop; the library changes only on the loop
            hist = await asyncio.to_thread(library.sample_histogram, frame.image, self.config.vision.patch)
            self.session.library.add_histogram(hist)
        except RoverError as error:
            self.log("rejected", request="road sample", reason=str(error))
            return
        self.log("road_sample", road=len(self.session.library))
        self._mark_dirty(LIBRARY_FILE)
        self.supervisor.data_changed()

    def _record_case(self, command: Command, kind: modes.CaseKind = "demonstration") -> None:
        frame = self._fresh_frame("training case")
        if frame is not None and self._group is not None:
            # The frame is taken now; storing it runs beside the control loop, which must never
            # wait for the cell histograms or for the case table being built (a stop would
            # wait too, and the step's drive would follow the stop).
            self._start(self._group, "record", self._store_case(frame, command, kind))

    async def _store_case(
        self, frame: Frame, command: Command, kind: modes.CaseKind = "demonstration"
    ) -> None:
        cases = self.session.cases
        try:
            async with self._cases_lock:  # FIFO: cases are stored in the order they were taken
                # Binning and compression run off the loop; the store changes only on the loop.
                cells = await asyncio.to_thread(cases.pack, frame.image)
                kept = cases.add_packed(cells, command, source=kind)
        except RoverError as error:
            self.log("rejected", request="training case", reason=str(error))
            return
        counts = cases.counts
        self.log("case", command=command.letter, kind=kind, kept=kept, F=counts[0], L=counts[1],
                 R=counts[2], coached=sum(cases.coached_counts))
        if not kept:
            return
        self._mark_dirty(CASES_FILE)
        self.supervisor.data_changed()
        self.events.put_nowait(modes.CasesChanged(counts, cases.ready))

    def _start_decision(self) -> None:
        if self._group is not None:
            self._start(self._group, "decision", self._decide())

    async def _decide(self) -> None:

        command: Command | None = None
        try:
            async with asyncio.timeout(self.config.camera.stale_after_s):
                frame = await self.devices.camera.next_frame(self._last_decided_seq)
            controller = self.session.controller
            if controller is not None:
                # Algorithm 1 and the net cost ~1 ms here, several on a Pi: off the loop.
                outputs = await asyncio.to_thread(controller.outputs, frame.image)
                decider = self.session.decider
                if decider is None or decider.controller is not controller:
                    decider = self.config.learning.decider(controller)
                    self.session.decider = decider
                command = decider.choose(outputs)
                self._last_decided_seq = frame.seq
                self.session.outputs = [float(x) for x in outputs]
                self.session.decision = command
        except (TimeoutError, RoverError) as error:
            self.log("decision_skipped", reason=str(error) or "no fresh frame in time")
        except Exception as error:  # an odd frame must not end the daemon: no decision, no drive
            self.log("decision_failed", level="error", reason=f"{type(error).__name__}: {error}")
            command = None
        self.events.put_nowait(modes.Decided(command))

    # ------------------------------------------------------------------ evolution

    def _snapshot(self, version: int) -> CaseSnapshot:
        # An instant on the loop, where alone cases are added (the packed bytes are shared, not
        # copied); the worker computes the box values, so recording never waits for evolution.
        return snapshot_of(version, self.session.cases, self.session.library, self.config.learning.mirror)

    def _reference_fitness(self) -> float:
        controller = self.session.controller
        return controller.fitness if controller is not None else float("inf")

    def _hot_swap(self, controller: Controller, result: ChunkResult) -> None:
        previous = self.session.controller
        self.session.controller = controller  # one assignment on the loop: atomic for readers
        self.events.put_nowait(modes.ControllerChanged(True))
        swaps = self.session.history.setdefault("swaps", [])
        swaps.append({"generation": result.generation, "fitness": result.best_fitness, "t": time.time()})
        del swaps[:-200]
        self.log(
            "controller_swapped",
            generation=result.generation,
            fitness=result.best_fitness,
            previous=previous.fitness if previous is not None else None,
        )
        self.session.notice = (
            f"new controller: generation {result.generation}, fitness {result.best_fitness:.4f}"
        )
        self._mark_dirty(CONTROLLER_FILE)

    def _progress(self, progress: Progress) -> None:
        if progress.history:
            self.session.history["fitness"] = list(progress.history)
            self._mark_dirty(HISTORY_FILE)
        if self.supervisor.lineage is not None and self.supervisor.lineage.state is not None:
            self._mark_dirty(LINEAGE_FILE)

    # ------------------------------------------------------------------ camera

    async def _camera_loop(self) -> None:
        camera = self.devices.camera
        await camera.start()
        loop = asyncio.get_running_loop()
        stale_after = self.config.camera.stale_after_s
        seq = -1
        started = loop.time()
        frame_period = 1.0 / self.config.remote.frame_rate
        next_video = 0.0
        try:
            while True:
                self._beats["camera"] = loop.time()
                since = self._last_frame_rx if self._last_frame_rx is not None else started
                if self._camera_stale:
                    frame = await camera.next_frame(seq)
                else:
                    try:
                        async with asyncio.timeout_at(since + stale_after):
                            frame = await camera.next_frame(seq)
                    except TimeoutError:
                        self._camera_stale = True
                        detail = f"no frame for {stale_after:g} s"
                        self.log("camera_stale", level="warning", detail=detail)
                        self.events.put_nowait(modes.FaultRaised("camera", detail))
                        continue
                seq = frame.seq
                self._last_frame_rx = loop.time()
                if self._camera_stale:
                    self._camera_stale = False
                    self.log("camera_fresh", seq=seq)
                    self.events.put_nowait(modes.FaultCleared("camera"))
                if self.devices.remotes and self._last_frame_rx >= next_video:
                    next_video = self._last_frame_rx + frame_period
                    await self._publish_video(frame)
        finally:
            with contextlib.suppress(Exception):
                await camera.close()

    async def _publish_video(self, frame: Frame) -> None:
        from roverd.adapters.web_remote import encode_jpeg

        jpeg = await asyncio.to_thread(encode_jpeg, frame.image, self.config.remote.jpeg_quality)
        for remote in self.devices.remotes:
            remote.publish_frame(jpeg)

    # ------------------------------------------------------------------ safety

    async def _safety_loop(self) -> None:
        loop = asyncio.get_running_loop()
        interval = self.config.runtime.watchdog_interval_s
        limit = self.config.runtime.loop_lag_limit_s
        lagging = False
        link_down = False
        while True:
            due = loop.time() + interval
            await asyncio.sleep(interval)
            lag = loop.time() - due
            self._beats["safety"] = loop.time()
            self._lags.append((loop.time(), max(0.0, lag)))
            if lag > limit and not lagging:
                lagging = True
                self.log("watchdog_miss", level="warning", lag_s=lag)
                self.events.put_nowait(modes.FaultRaised("watchdog", f"loop stalled {lag:.3f} s"))
            elif lag <= limit and lagging:
                lagging = False
                self.events.put_nowait(modes.FaultCleared("watchdog"))
            # The MotorLink port reports health as a property, not an event: it is read here.
            health = self.devices.link.health
            if not health.connected and not link_down:
                link_down = True
                self.log("link_lost", level="warning", detail=health.detail)
                self.events.put_nowait(modes.FaultRaised("link", health.detail or "disconnected"))
            elif health.connected and link_down:
                link_down = False
                self.log("link_up", detail=health.detail, firmware=health.firmware)
                self.events.put_nowait(modes.FaultCleared("link"))

    # ------------------------------------------------------------------ status

    def status(self) -> dict[str, object]:
        """The status dict published to the remotes (docs/remote.md describes its keys)."""
        from roverd.core.vision import sample_box

        s, m = self.session, self.machine
        camera = self.devices.camera
        health = self.devices.link.health
        frame = camera.latest()
        h, w = (frame.image.shape[:2]) if frame is not None else (480, 640)
        counts = s.cases.counts
        coached = s.cases.coached_counts
        return {
            "mode": m.mode.value,
            "estop": m.estop,
            "road": len(s.library),
            "road_capacity": s.library.capacity,
            "cases": {"F": counts[0], "L": counts[1], "R": counts[2]},
            "cases_capacity": s.cases.per_command,
            "coaching": {
                "enabled": m.coaching,
                "corrections": s.cases.corrections,
                "coached": {"F": coached[0], "L": coached[1], "R": coached[2]},
                "interventions": m.interventions,
                "per_minute": self.interventions_per_minute(),
            },
            "evolution": {
                **self.supervisor.progress.as_status(),
                "error": self.supervisor.last_error,
            },
            "decision": s.decision.letter if s.decision is not None else None,
            "outputs": list(s.outputs),
            "link": {"connected": health.connected, "detail": health.detail},
            "camera": {"fps": round(float(camera.fps), 1), "stale": self._camera_stale},
            "regions": s.controller.boxes.tolist() if s.controller is not None else [],
            "sample_box": list(sample_box(h, w, self.config.vision.patch)),
            "faults": dict(m.faults),
            "loop_lag_ms": self.loop_lag_ms(),
            "notice": s.notice,
        }

    def loop_lag_ms(self, window_s: float = LAG_WINDOW_S) -> dict[str, float]:
        """How late the safety loop woke over the last `window_s`: p99 and max, in ms."""
        now = asyncio.get_running_loop().time()
        recent = sorted(lag for t, lag in self._lags if now - t <= window_s)
        if not recent:
            return {"p99": 0.0, "max": 0.0, "samples": 0.0}
        p99 = recent[min(len(recent) - 1, int(0.99 * len(recent)))]
        samples = float(len(recent))
        return {"p99": round(1000 * p99, 2), "max": round(1000 * recent[-1], 2), "samples": samples}

    def interventions_per_minute(self) -> float:
        """Coaching presses in the last minute (over the time since the first, if shorter)."""
        now = self.clock.now()
        recent = [t for t in self._interventions if now - t <= INTERVENTION_WINDOW_S]
        if not recent:
            return 0.0
        span = min(max(now - self._interventions[0], 1.0), INTERVENTION_WINDOW_S)
        return round(60.0 * len(recent) / span, 2)

    def _status_text(self) -> str:
        road = len(self.session.library)
        f, left, right = self.session.cases.counts
        progress = self.supervisor.progress
        text = (
            f"mode={self.machine.mode.value} road={road}/{self.session.library.capacity} "
            f"cases={f}/{left}/{right}"
        )
        if progress.running or progress.generation:
            text += f" generation={progress.generation}"
        if self.machine.faults:
            text += " faults=" + ",".join(sorted(self.machine.faults))
        return text

    def healthy(self) -> bool:
        """True while the control, camera and safety loops are alive and answering."""
        loop = asyncio.get_running_loop()
        now = loop.time()
        period = self.config.runtime.status_interval_s
        limit = 3 * max(period, self.config.runtime.watchdog_interval_s) + 0.5
        control = self._beats.get("control")  # every beat is the loop's time, like `now`
        if control is None or now - control > limit:
            return False
        if now - self._beats.get("safety", now) > limit:
            return False
        wanted = ("control", "camera", "safety", "status", "link")
        return all(name in self._tasks and not self._tasks[name].done() for name in wanted)

    def _report_repeated_stops(self) -> None:
        """One line per burst of STOPs that found the e-stop latched (they did nothing)."""
        count = self.machine.repeated_stops
        if count != self._stops_reported:
            self.log("stop_repeated", count=count - self._stops_reported, total=count)
            self._stops_reported = count

    async def _status_loop(self) -> None:
        interval = self.config.runtime.status_interval_s
        self._beats["control"] = asyncio.get_running_loop().time()
        while True:
            self._report_repeated_stops()
            self.events.put_nowait(_Beat(self.clock.now()))
            status = self.status()
            for remote in self.devices.remotes:
                remote.publish_status(status)
            text = self._status_text()
            if text != self._last_status_text:
                self._last_status_text = text
                self.notifier.status(text)
            if self.healthy():
                self.notifier.watchdog()
            await asyncio.sleep(interval)

    # ------------------------------------------------------------------ persistence

    def _mark_dirty(self, name: str) -> None:
        self._changed[name] = self._changed.get(name, 0) + 1
        self._dirty_event.set()

    def dirty(self) -> set[str]:
        """The state files whose newest change is not on disk yet."""
        return {name for name, version in self._changed.items() if self._written.get(name) != version}

    async def _persist_loop(self) -> None:
        while True:
            await self._dirty_event.wait()
            await asyncio.sleep(self.config.runtime.save_delay_s)  # coalesce a burst of changes
            self._dirty_event.clear()
            await self._save(self.dirty())

    def _write(self, name: str, encode: Callable[[], bytes]) -> None:
        self.store.write(name, encode())

    async def _save(self, names: set[str]) -> None:
        async with self._save_lock:  # one writer at a time: the persist loop or the stopper
            await self._save_unlocked(names)

    async def _save_unlocked(self, names: set[str]) -> None:
        jobs: list[tuple[str, int, Callable[[], bytes]]] = []
        s = self.session
        if LIBRARY_FILE in names:
            version = self._changed.get(LIBRARY_FILE, 0)  # taken with the copy, on the loop
            library = s.library.copy()
            jobs.append((LIBRARY_FILE, version, lambda: encode_library(library)))
        if CASES_FILE in names:
            version = self._changed.get(CASES_FILE, 0)
            cases = s.cases.copy()  # an instant on the loop: the cases themselves are shared
            jobs.append((CASES_FILE, version, lambda: encode_training_cases(cases)))
        if CONTROLLER_FILE in names and s.controller is not None:
            version = self._changed.get(CONTROLLER_FILE, 0)
            text = s.controller.to_json()
            jobs.append((CONTROLLER_FILE, version, lambda: text.encode("utf-8")))
        lineage = self.supervisor.lineage
        if LINEAGE_FILE in names and lineage is not None:
            version = self._changed.get(LINEAGE_FILE, 0)
            saved = replace(lineage, history=[])  # the state is a value: the copy is an instant
            jobs.append((LINEAGE_FILE, version, saved.to_npz))
        if HISTORY_FILE in names:
            version = self._changed.get(HISTORY_FILE, 0)
            history = {
                "fitness": list(s.history.get("fitness", [])),
                "swaps": list(s.history.get("swaps", [])),
            }
            jobs.append((HISTORY_FILE, version, lambda: encode_history(history)))
        for name, version, encode in jobs:
            try:
                await asyncio.to_thread(self._write, name, encode)
            except OSError as error:
                self._dirty_event.set()  # still dirty: the persist loop tries again
                self.log(
                    "state_save_failed",
                    level="error",
                    file=name,
                    error=str(error),
                    fix="check free space and permissions of the state directory",
                )
            else:
                self._written[name] = max(self._written.get(name, 0), version)
