"""The daemon's lifecycle: one TaskGroup owns every loop, one stop Event ends them all.

The loops (roverd/app/loops): control (the only consumer of the event queue), camera watch,
safety, status, the state saver, the motor link's run(), the evolution supervisor, the
remote hub's dead-man timer and each remote. They share one `Daemon` (roverd/app/daemon/shared.py).

Every path out stops the motors first. A stop request runs in two stages: stop the motors
and the evolution, save, then cancel the loops and wait up to `grace_s`; if that is not
enough, the motors get the out-of-band stop and `on_force` ends the process. A stop (or a
crash, which saves too) that leaves state unsaved logs `state_lost`; a stop then exits 1.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
from collections.abc import Callable, Coroutine, Sequence
from typing import TYPE_CHECKING, Any

from roverd.app.daemon.loops.camera_watch import CameraWatch
from roverd.app.daemon.loops.control import ControlLoop
from roverd.app.daemon.loops.learning import Learning
from roverd.app.daemon.loops.motors import Motors
from roverd.app.daemon.loops.safety import SafetyLoop
from roverd.app.daemon.loops.saver import StateSaver
from roverd.app.daemon.loops.status import StatusLoop
from roverd.app.daemon.notices import restored_notice
from roverd.app.daemon.remote_hub import RemoteHub
from roverd.app.daemon.sdnotify import Notifier
from roverd.app.daemon.shared import Daemon, DaemonState, Devices, QueueItem
from roverd.app.logs import EventLog
from roverd.app.state.case_files import restore_warning
from roverd.app.state.persistence import StateStore
from roverd.core.settings import mode_machine
from roverd.ports import Clock, MonotonicClock
from roverd.workers import spawn_pool

if TYPE_CHECKING:
    from concurrent.futures import Executor

    from roverd.app.config import RoverConfig

__all__ = ["Devices", "Runtime"]



class _Shutdown(Exception):
    """Raised inside the TaskGroup to end it after a clean stop."""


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
        clock: Clock | None = None,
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
        self.events: asyncio.Queue[QueueItem] = asyncio.Queue()
        self.state = DaemonState(config.vision.library(), config.cases.store(config.vision.spec()))
        self.machine = mode_machine(config.drive, config.learning, needs_watcher=True)
        self.daemon = Daemon(config, devices, self.state, self.machine, self.events, self.log,
                             self.clock, self._spawn)
        self.motors = Motors(self.daemon)
        # One remote policy (driver, rate limits, dead-man, supervision) shared by every remote;
        # a STOP reaches the motor gate before the queue.
        self.remote_hub = RemoteHub.from_config(
            config.remote, self.events, self.clock, self.motors, devices.boxes
        )
        self.saver = StateSaver(self.daemon, store, lambda: self.supervisor.lineage)
        self.learning = Learning(self.daemon, self.saver.mark, executor_factory)
        self.supervisor = self.learning.supervisor
        self.camera = CameraWatch(self.daemon)
        self.safety = SafetyLoop(self.daemon, self.motors)
        self.control = ControlLoop(self.daemon, self.motors, self.camera, self.learning, self.saver.mark,
                                   self.saver.set_aside)
        self.remote_hub.case_list = self.control.case_list  # a page reviews the stored cases
        self.status_loop = StatusLoop(self.daemon, self.notifier, self.control, self.camera,
                                      self.safety, self.healthy, self.saver.faults,
                                      self.remote_hub.status_published)
        self.stop_event = asyncio.Event()
        self.stop_reason = ""
        self.ready = asyncio.Event()
        self.exit_code = 0
        self._tasks: dict[str, asyncio.Task[Any]] = {}
        self._transient: set[asyncio.Task[Any]] = set()
        self._group: asyncio.TaskGroup | None = None

    # ------------------------------------------------------------------ public

    def request_stop(self, reason: str) -> None:
        """Begin the two-stage stop (safe to call more than once)."""
        if not self.stop_event.is_set():
            self.stop_reason = reason
            self.log("shutdown_requested", reason=reason)
            self.stop_event.set()

    def restore(self) -> None:
        """Load the state directory into the daemon's state (bad files are quarantined)."""
        self.store.prepare()
        c = self.config
        restored = self.store.restore(
            c.vision.spec(), c.vision.capacity, c.cases.per_command, c.cases.min_per_command,
            c.cases.replacement, c.cases.coached_per_command, self.supervisor.spec,
        )
        if restored.library is not None:
            self.state.library = restored.library
            self.state.road_camera = restored.library_camera
        if restored.cases is not None:
            self.state.cases = restored.cases
        self.state.restore_warning = restore_warning(restored.cases_lost, restored.cases_lost_reasons)
        self.saver.case_journal.restored(restored.cases_journal, restored.cases)
        if restored.controller is not None:
            self.state.controller = self.learning.restored = restored.controller
            made = restored.controller.provenance
            self.state.tell(restored_notice(made.get("generation", "?"), made.get("lineage", "?"),
                                            restored.controller.fitness))
        if restored.history is not None:
            self.state.history = restored.history
        self.supervisor.restore(restored.lineage, restored.lineage_number)
        self.learning.refresh_voters()  # a restored lineage votes at once
        self.machine.cases_ready = self.state.cases.ready
        self.machine.has_controller = self.state.controller is not None
        self.control.colours.restored()

    def rover_placed(self) -> None:
        """The rover was picked up and put down by hand (a put-back, a carry to another
        track): the decider forgets its last command, as after any placement. The input for a
        caller that drives the runtime from outside (docs/layout.md, "Seams")."""
        self.control.reset_decider()

    def status(self) -> dict[str, object]:
        """The status dict published to the remotes (docs/remote.md describes its keys)."""
        return self.status_loop.status()

    def emergency(self, reason: str) -> bool:
        """The out-of-band stop, now; False (logged `estop_failed`, a link fault) if it failed."""
        return self.motors.emergency(reason)

    def healthy(self) -> bool:
        """True while the control, camera and safety loops are alive and answering."""
        now = asyncio.get_running_loop().time()
        runtime = self.config.runtime
        limit = 3 * max(runtime.status_interval_s, runtime.watchdog_interval_s) + 0.5
        beats = self.daemon.beats  # every beat is the loop's time, like `now`
        control = beats.get("control")
        if control is None or now - control > limit:
            return False
        if now - beats.get("safety", now) > limit:
            return False
        wanted = ("control", "camera", "safety", "status", "link")
        return all(name in self._tasks and not self._tasks[name].done() for name in wanted)

    async def run(self) -> int:
        """Serve until stopped; returns the exit code (0 after a clean stop)."""
        loops: list[tuple[str, Callable[[], Coroutine[Any, Any, None]]]] = [
            ("stopper", self._stopper),
            ("link", self.devices.link.run),
            ("camera", self.camera.run),
            ("control", self.control.run),
            ("safety", self.safety.run),
            ("status", self.status_loop.run),
            ("persist", self.saver.run),
            ("evolution", self.supervisor.run),
            ("remote_hub", self.remote_hub.run),
        ]
        loops += [(f"remote{i}", functools.partial(remote.run, self.remote_hub))
                  for i, remote in enumerate(self.devices.remotes)]
        loops += [(f"side{i}", side) for i, side in enumerate(self.side_tasks)]
        try:
            async with asyncio.TaskGroup() as group:
                self._group = group
                for name, loop in loops:
                    self._tasks[name] = group.create_task(loop(), name=name)
                self.ready.set()
                self.notifier.ready(self.status_loop.text())
                self.log("ready", mode=self.machine.mode.value, remotes=len(self.devices.remotes))
        except* _Shutdown:
            pass
        except* BaseException as group_error:
            self.motors.emergency("crash")
            for error in group_error.exceptions:
                self.log("crashed", level="error", error=f"{type(error).__name__}: {error}")
            await self.saver.save_all(self.config.runtime.grace_s / 2)  # a crash saves what it can
            self.saver.report_lost("crash")
            raise
        finally:
            self.notifier.close()
        self.log("stopped", reason=self.stop_reason, code=self.exit_code)
        return self.exit_code

    def _spawn(self, name: str, coro: Coroutine[Any, Any, None]) -> None:
        """A short task beside the loops (a case stored, a sample, a decision); many at once,
        each kept until done, so the stopper can wait for every one."""
        if self._group is None:
            coro.close()
            return
        task = self._group.create_task(coro, name=name)
        self._transient.add(task)
        task.add_done_callback(self._transient.discard)

    # ------------------------------------------------------------------ stopping

    async def _stopper(self) -> None:
        await self.stop_event.wait()
        self.motors.closing = True
        self.notifier.stopping()
        # Stage 1: motors first, then evolution; then save what there is.
        await self.motors.stop(f"shutdown: {self.stop_reason}")
        self.supervisor.stop("shutdown")
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.runtime.grace_s
        storing = [t for t in self._transient if t.get_name() != "decision"]
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(self.config.runtime.grace_s / 2):
                # cases and samples taken before the stop are stored, then everything saved
                if storing:
                    await asyncio.wait(storing)
                await self.saver.save(self.saver.dirty())
                await self.saver.save(self.saver.dirty())  # what changed while that was written
        unstored = sum(1 for t in storing if t.get_name() == "record" and not t.done())
        if self.saver.report_lost("stop", unstored):
            self.exit_code = 1  # what was not saved is named in `state_lost`
        # Stage 2: every loop but the link ends, the final stop goes out, then the link ends.
        others = [t for n, t in self._tasks.items() if n not in ("stopper", "link")]
        others += list(self._transient)
        for task in others:
            task.cancel()
        _, pending = await asyncio.wait(others, timeout=max(0.1, deadline - loop.time()))
        if pending:
            self._force([t.get_name() for t in pending])
        await self.motors.stop("final")
        link = self._tasks["link"]
        link.cancel()
        _, pending = await asyncio.wait([link], timeout=max(0.1, deadline - loop.time()))
        if pending:
            self._force(["link"])
        raise _Shutdown

    def _force(self, names: list[str]) -> None:
        self.motors.emergency("forced")
        self.exit_code = 1
        self.log("shutdown_forced", level="error", pending=",".join(names))
        if self.on_force is not None:
            self.on_force()
