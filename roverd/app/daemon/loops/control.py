"""The control loop: the only consumer of the event queue; feeds the mode machine and carries
out its effects (drive steps, road samples, training cases, decisions, evolution, a person's
edits of the teaching data)."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections import deque
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from roverd.app.daemon.colour_lock import ColourLock
from roverd.app.daemon.loops.asking import Asking
from roverd.app.daemon.loops.camera_watch import CameraWatch
from roverd.app.daemon.loops.learning import Learning
from roverd.app.daemon.loops.motors import Motors
from roverd.app.daemon.notices import mode_notice, road_full_notice, untaught_notice
from roverd.app.daemon.shared import Beat, Daemon, QueueItem, translate
from roverd.app.state import teaching_data
from roverd.app.state.persistence import CASES_FILE, CONTROLLER_FILE, LIBRARY_FILE, LINEAGE_FILE
from roverd.core import mode_events
from roverd.core.case_frames import thumbnail
from roverd.core.cases import TrainingCases
from roverd.core.coaching import PressTally
from roverd.core.commands import Command
from roverd.core.controller import Controller
from roverd.errors import RoverError
from roverd.ports import CameraSettings, Frame, FrameArray

# A decision passes over at most this many frames captured before the motors stopped (a
# camera whose capture times never catch up decides on the newest anyway, and says so).
POST_STEP_FRAMES = 5
STORING_AT_ONCE = 2  # cases on their way to the store at once; more are refused, not queued
REJECTED_LOG_EVERY_S = 5.0
"""The same refusal (request and reason) is logged at most once in this long: a direction held
while e-stopped repeats every 100 ms. The next line counts the repeats left out (`repeats`)."""


class ControlLoop:
    """Events in, effects out; slow work (histograms, decisions) runs beside it, never in it."""

    def __init__(
        self, daemon: Daemon, motors: Motors, camera: CameraWatch, learning: Learning,
        mark: Callable[[str], None], set_aside: Callable[[str, str], None],
    ) -> None:
        """`mark(name)`: the state behind state file `name` changed; `set_aside(name, reason)`:
        move the file aside before it is next written (both the saver's)."""
        self.daemon = daemon
        self.motors = motors
        self.camera = camera
        self.learning = learning
        self.mark = mark
        self.set_aside = set_aside
        self.colours = ColourLock(daemon)  # [camera] lock, and what changed since the road was sampled
        self.cases_lock = asyncio.Lock()  # FIFO: cases are stored in the order they were taken
        self.samples_lock = asyncio.Lock()  # and road samples; an edit waits for those before it
        self.presses = PressTally()  # the coaching figures the page shows (presses, not cases)
        self.asking = Asking(daemon)  # how sure each decision is, and the question waiting
        self._last_decided_seq = -1
        # the frames of the newest decisions, by sequence number: an approval (recorded a
        # reaction time later) or a correction of a decision stores the frame decided on
        self._decision_frames: dict[int, Frame] = {}
        self._storing = 0  # cases between their effect and the store
        self._stored_frames: deque[int] = deque(maxlen=16)  # frames already given a case
        self.cases_refused = 0
        self.untaught_text = ""  # the latest press that stored no case, in a person's words
        self._refusal_logged_at = -math.inf
        # as many as a pending approval can still refer to (4 at the shipped 0.5 s and 0.7 s)
        machine = daemon.machine
        interval = machine.timing.interval_s
        self._frames_kept = 2 + math.ceil(max(machine.approval_margin_s, machine.press_lag_s) / interval)
        # the frames of held steps whose cases wait for a press lag (KeepFrame), by tag
        self._kept_frames: dict[int, Frame] = {}
        self._kept_bound = 2 + math.ceil(machine.press_lag_s / interval)
        self._interruptions = 0  # mode changes, faults and stops so far (see `_interrupted`)
        # the refusal last logged (request, reason), when, and its repeats not logged since
        self._rejected_logged: tuple[str, str, float] | None = None
        self._rejected_repeats = 0
        # when the motors were last told to stop (None: a step is driving): a decision is made
        # on a frame captured after it, never on one blurred by or taken before the last step
        self._still_since: float | None = None
        self.decision_wait_ms = 0.0  # how long the last decision waited for such a frame
        self._early_logged = False

    async def run(self) -> None:
        """Serve the event queue and the machine's deadlines until cancelled."""
        d = self.daemon
        while True:
            deadline = d.machine.next_deadline()
            item: QueueItem | None = None
            if deadline is None:
                item = await d.events.get()
            else:
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout_at(self._loop_time_of(deadline)):
                        item = await d.events.get()
            await self.serve(item)
            # A full queue is served without suspending (Queue.get returns at once): yield to
            # the other tasks after every item, so no burst of events stalls the loop.
            await asyncio.sleep(0)

    async def serve(self, item: QueueItem | None) -> None:
        """One item of the queue (None: a deadline of the machine passed) into the mode
        machine, and its effects carried out; a beat only says the loop is alive."""
        d = self.daemon
        if item is None:
            await self.apply(d.machine.tick(d.clock.now()))
            return
        event = translate(item)
        if isinstance(event, Beat):
            d.beat("control")
            return
        if isinstance(event, mode_events.FaultRaised):
            self._interrupted()
        await self.apply(d.machine.handle(event, d.clock.now()))
        await self.apply(d.machine.tick(d.clock.now()))
        self.motors.latch_served(d.machine.estop)

    def _loop_time_of(self, clock_time: float) -> float:
        return asyncio.get_running_loop().time() + (clock_time - self.daemon.clock.now())

    async def apply(self, effects: list[mode_events.Effect]) -> None:
        """Carry out the mode machine's effects, in order."""
        d = self.daemon
        supervisor = self.learning.supervisor
        for effect in effects:
            if isinstance(effect, mode_events.Drive):
                self._still_since = None
                await self.motors.drive(effect.command)
            elif isinstance(effect, mode_events.StopMotors):
                self._stopped()
                await self.motors.stop(effect.reason)
            elif isinstance(effect, mode_events.EmergencyStop):
                self._stopped()
                self.motors.emergency(effect.reason)
                self._interrupted()
                await self.motors.stop(effect.reason)
            elif isinstance(effect, mode_events.TakeRoadSample):
                frame = self.camera.fresh_frame("road sample")
                if frame is not None:
                    settings = d.devices.camera.colour_settings()  # what the frame was taken under
                    d.spawn("sample", self._store_sample(frame, d.clock.now(), settings))
            elif isinstance(effect, mode_events.KeepFrame):
                frame = self.camera.fresh_frame("training case")
                if frame is not None:
                    self._kept_frames[effect.tag] = frame
                    _keep_newest(self._kept_frames, self._kept_bound)
            elif isinstance(effect, mode_events.RecordCase):
                frame = self._frame_for(effect)
                if frame is not None and self._may_store(frame, effect):
                    # The frame is taken now; storing it runs beside this loop, which must never
                    # wait for the cell histograms (a stop would wait too, and the step's drive
                    # would follow the stop).
                    self._storing += 1
                    self._stored_frames.append(frame.seq)
                    self.asking.case_stored(effect.frame_seq, effect.kind)
                    d.spawn("record", self._store_case(frame, effect.command, effect.kind, d.clock.now()))
            elif isinstance(effect, mode_events.Untaught):
                self.untaught_text = untaught_notice(effect)
                d.log("press_untaught", command=effect.command.letter, reason=effect.reason,
                      total=sum(d.machine.labels.untaught.values()))
            elif isinstance(effect, mode_events.Intervened):
                self.presses.press(d.clock.now())
                d.log("intervention", command=effect.command.letter, total=d.machine.interventions)
            elif isinstance(effect, mode_events.Asked | mode_events.Answered):
                self.asking.effect(effect)
            elif isinstance(effect, mode_events.RequestDecision):
                d.spawn("decision", self._decide(self._interruptions))
            elif isinstance(effect, mode_events.StartEvolution):
                supervisor.start()
            elif isinstance(effect, mode_events.StopEvolution):
                supervisor.stop(effect.reason)
            elif isinstance(effect, mode_events.ModeChanged):
                d.log("mode", old=effect.old.value, new=effect.new.value, reason=effect.reason)
                library = d.state.library
                d.state.tell(mode_notice(effect, d.machine.coaching, (len(library), library.capacity)))
                self._interrupted()
                self.colours.mode_changed(effect.old, effect.new)
                self.presses.coaching(effect.new is mode_events.Mode.AUTONOMOUS and d.machine.coaching,
                                      d.clock.now())
            elif isinstance(effect, mode_events.ApplyEdit):
                # after the cases and samples already on their way (the locks are FIFO)
                d.spawn("edit", self._edit(effect.edit, d.clock.now()))
            elif isinstance(effect, mode_events.Rejected):
                self._log_rejected(effect)
                d.state.tell(f"{effect.request}: {effect.reason}")

    def _stopped(self) -> None:
        if self._still_since is None:
            self._still_since = self.daemon.clock.now()

    def _before_stop(self, frame: Frame) -> bool:
        """Whether `frame` was captured before the motors last stopped (while a step drove)."""
        return self._still_since is not None and frame.t < self._still_since

    async def _frame_after_step(self) -> Frame:
        """The next frame to decide on: newer than the last decided, and captured once the
        motors were stopped (a frame of the last step's motion is passed over)."""
        camera = self.daemon.devices.camera
        asked = self.daemon.clock.now()
        frame = await camera.next_frame(self._last_decided_seq)
        for _ in range(POST_STEP_FRAMES):
            if not self._before_stop(frame):
                break
            frame = await camera.next_frame(frame.seq)
        still, early = self._still_since, self._before_stop(frame)
        if still is not None and early and not self._early_logged:  # once, until a good frame
            self.daemon.log("decision_frame_early", level="warning", frame_t=round(frame.t, 3),
                            stopped=round(still, 3),
                            fix="the camera's capture times lag the stop; check [camera] and its clock")
        self._early_logged = early
        self.decision_wait_ms = round(1000.0 * max(0.0, self.daemon.clock.now() - asked), 1)
        return frame

    def _log_rejected(self, effect: mode_events.Rejected) -> None:
        """`rejected`, but a repeat of the refusal last logged only once per REJECTED_LOG_EVERY_S."""
        now = self.daemon.clock.now()
        last = self._rejected_logged
        if last is not None and last[:2] == (effect.request, effect.reason) and (
            now - last[2] < REJECTED_LOG_EVERY_S
        ):
            self._rejected_repeats += 1
            return
        extra: dict[str, object] = {}
        if last is not None and last[:2] == (effect.request, effect.reason):
            extra["repeats"] = self._rejected_repeats
        self.daemon.log("rejected", request=effect.request, reason=effect.reason, **extra)
        self._rejected_logged = (effect.request, effect.reason, now)
        self._rejected_repeats = 0

    def _frame_for(self, effect: mode_events.RecordCase) -> Frame | None:
        """The frame a case's label refers to: its decision's or the one kept for it, else the
        newest fresh one (a kept frame that is gone: none, the case is not stored)."""
        if effect.frame_tag is not None:
            kept = self._kept_frames.pop(effect.frame_tag, None)
            if kept is None:
                self.daemon.log("case_frame_missing", tag=effect.frame_tag, kind=effect.kind)
            return kept
        if effect.frame_seq is not None:
            frame = self._decision_frames.get(effect.frame_seq)
            if frame is not None:
                return frame
            self.daemon.log("case_frame_missing", seq=effect.frame_seq, kind=effect.kind)
        return self.camera.fresh_frame("training case")

    def reset_decider(self) -> None:
        """The decision rule forgets its last command (the rover was put down by hand)."""
        if self.daemon.state.decider is not None:
            self.daemon.state.decider.reset()

    def _interrupted(self) -> None:
        """A mode change, a fault or a stop: the decider starts afresh, and a decision under
        way when it came is not remembered by it (the machine does not drive that one)."""
        self._interruptions += 1
        self.reset_decider()

    async def _store_sample(self, frame: Frame, at: float, settings: CameraSettings | None = None) -> None:
        d = self.daemon
        library = d.state.library
        try:
            async with self.samples_lock:
                # the histogram is computed off the loop; the library changes only on the loop
                hist = await asyncio.to_thread(library.sample_histogram, frame.image, d.config.vision.patch)
                filled = len(d.state.library) == d.state.library.capacity - 1
                d.state.library.add_histogram(hist, at)
        except RoverError as error:
            d.log("rejected", request="road sample", reason=str(error))
            return
        except Exception as error:  # an OpenCV or numpy error: lose this sample, not the daemon
            d.log("road_sample_failed", level="error", error=f"{type(error).__name__}: {error}",
                  fix="the sample was not stored; press again, and report the error if it repeats")
            d.state.tell(f"road sample failed: {type(error).__name__}")
            return
        if filled and d.machine.mode is mode_events.Mode.TRAIN_VISION:  # "drive over the road" is done
            d.state.tell(road_full_notice(d.state.library.capacity))
        self.colours.sampled(settings, d.machine.mode)
        d.log("road_sample", road=len(d.state.library))
        self.mark(LIBRARY_FILE)
        self.learning.supervisor.data_changed()

    def _may_store(self, frame: Frame, effect: mode_events.RecordCase) -> bool:
        """At most STORING_AT_ONCE cases on their way to the store, one case per frame: the
        rest are refused and counted (never a queue of frames in memory)."""
        if self._storing < STORING_AT_ONCE and frame.seq not in self._stored_frames:
            return True
        self.cases_refused += 1
        now = self.daemon.clock.now()
        if now - self._refusal_logged_at >= 1.0:  # one line a second at most
            self._refusal_logged_at = now
            stored = frame.seq in self._stored_frames
            why = "its frame is stored already" if stored else f"{STORING_AT_ONCE} are being stored"
            self.daemon.log("case_refused", kind=effect.kind, command=effect.command.letter,
                            reason=why, total=self.cases_refused)
        return False

    async def _store_case(
        self, frame: Frame, command: Command, kind: mode_events.CaseKind, at: float
    ) -> None:
        d = self.daemon
        cases = d.state.cases
        try:
            async with self.cases_lock:
                # Binning, compression and the thumbnail run off the loop; the store changes
                # only on the loop.
                cells, thumb = await asyncio.to_thread(_pack, cases, frame.image)
                kept = cases.add_packed(cells, command, source=kind, thumbnail=thumb, at=at)
        except RoverError as error:
            d.log("rejected", request="training case", reason=str(error))
            return
        except Exception as error:  # an odd frame (an OpenCV error) must not end the daemon
            d.log("case_failed", level="error", reason=f"{type(error).__name__}: {error}")
            d.state.tell("a training case could not be stored; see the log")
            return
        finally:
            self._storing -= 1
        counts = cases.counts
        d.log("case", command=command.letter, kind=kind, kept=kept, F=counts[0], L=counts[1],
              R=counts[2], coached=sum(cases.coached_counts), frame=frame.seq)
        if not kept:
            return
        self.mark(CASES_FILE)
        self.learning.supervisor.data_changed()
        d.events.put_nowait(mode_events.CasesChanged(counts, cases.ready))

    async def _edit(self, edit: mode_events.TeachingEdit, now: float) -> None:
        """A person's change of the teaching data, once what was recorded before it is stored:
        saved, and evolution told at once."""
        d = self.daemon
        async with self.cases_lock, self.samples_lock:
            try:
                outcome = self._carry_out(edit, now)
            except RoverError as error:
                d.log("rejected", request=edit.request, reason=str(error))
                d.state.tell(f"{edit.request}: {error}")
                return
        d.log("teaching_edit", request=edit.request, cases_removed=outcome.cases_removed,
              cases_flagged=outcome.cases_flagged, road_removed=outcome.road_removed,
              cases_back=outcome.cases_back, road_back=outcome.road_back,
              F=d.state.cases.counts[0], L=d.state.cases.counts[1], R=d.state.cases.counts[2],
              road=len(d.state.library))
        d.state.tell(outcome.text)
        if outcome.cases_changed:
            self.mark(CASES_FILE)
        if outcome.road_changed:
            self.mark(LIBRARY_FILE)
        if outcome.cases_changed or outcome.road_changed:
            self.learning.supervisor.data_changed()
            cases = d.state.cases
            d.events.put_nowait(mode_events.CasesChanged(cases.counts, cases.ready))

    def _carry_out(self, edit: mode_events.TeachingEdit, now: float) -> teaching_data.EditOutcome:
        s = self.daemon.state
        if edit.kind == "undo":
            return teaching_data.undo_since(s.cases, s.library, now - edit.seconds, edit.seconds)
        if edit.kind in ("exclude", "include"):
            return teaching_data.exclude(s.cases, edit.serials, edit.kind == "exclude")
        if edit.kind == "clear_cases":
            return teaching_data.clear_cases(s.cases)
        if edit.kind == "clear_road":
            return teaching_data.clear_road(s.library)
        return self._fresh_lineage()

    def _fresh_lineage(self) -> teaching_data.EditOutcome:
        """Evolution starts over: the lineage and the controller it made are set aside (moved,
        never deleted); Autonomous waits for the fresh lineage's first controller."""
        d = self.daemon
        old = self.learning.supervisor.fresh_lineage()
        reason = f"a person asked for a fresh lineage (lineage {old or '-'})"
        had_controller = d.state.controller is not None
        d.state.controller = None
        d.state.decider = None
        d.events.put_nowait(mode_events.ControllerChanged(False))
        self.set_aside(LINEAGE_FILE, reason)
        self.set_aside(CONTROLLER_FILE, reason)
        what = f"lineage {old}" if old else "no lineage yet"
        if had_controller:
            what += " and its controller"
        return teaching_data.EditOutcome(text=f"fresh lineage: {what} set aside; evolution starts "
                                              "over with the next lineage")

    async def _decide(self, interruptions: int) -> None:
        """`interruptions`: `_interruptions` when the machine asked for this decision."""
        d = self.daemon
        command: Command | None = None
        seq: int | None = None
        sure = True
        try:
            async with asyncio.timeout(d.config.camera.stale_after_s):
                frame = await self._frame_after_step()
            controller = d.state.controller
            if controller is not None:
                # Algorithm 1, the net, the confidence and the road ahead (read by the decider's
                # turn_until_road) cost ~1 ms here, several on a Pi: off the loop, in one hop.
                assessment = await asyncio.to_thread(self.asking.judge(controller).assess, frame.image)
                if interruptions == self._interruptions:
                    command = self._choose(controller, assessment.outputs, frame, assessment.road_ahead)
                    seq = frame.seq
                    sure = self.asking.decided(assessment, int(command), seq)
                else:  # the machine no longer waits for it: the fresh decider must not see it
                    d.log("decision_skipped", reason="a mode change, fault or stop came while deciding")
        except (TimeoutError, RoverError) as error:
            d.log("decision_skipped", reason=str(error) or "no fresh frame in time")
        except Exception as error:  # an odd frame must not end the daemon: no decision, no drive
            d.log("decision_failed", level="error", reason=f"{type(error).__name__}: {error}")
            command = None
        d.events.put_nowait(mode_events.Decided(command, seq, sure))

    def _choose(
        self, controller: Controller, outputs: npt.NDArray[np.float64], frame: Frame,
        road_ahead: float | None = None,
    ) -> Command:
        d = self.daemon
        decider = d.state.decider
        if decider is None or decider.controller is not controller:
            decider = d.config.learning.decider(controller)
            d.state.decider = decider
        command = decider.choose(outputs, road_ahead)
        self._last_decided_seq = frame.seq
        self._decision_frames[frame.seq] = frame
        _keep_newest(self._decision_frames, self._frames_kept)
        d.state.outputs = [float(x) for x in outputs]
        d.state.decision = command
        return command

    def case_list(self, after: int) -> teaching_data.CasesMessage:
        """The stored cases for a page (the hub's `case_list`)."""
        return teaching_data.case_list(self.daemon.state.cases, after)


def _pack(cases: TrainingCases, image: FrameArray) -> tuple[bytes, bytes]:
    """A frame's packed cell histograms and its thumbnail (off the loop)."""
    return cases.pack(image), thumbnail(image)


def _keep_newest(frames: dict[int, Frame], bound: int) -> None:
    """Drop all but the `bound` newest frames (by key) of `frames`."""
    for old in sorted(frames)[:-bound]:
        del frames[old]
