"""The operating-mode state machine: events in, effects out; pure, time is a parameter.

Modes: Idle (plain remote control), TrainVision (each step samples road), Training (each
step records a case; evolution runs once every command has enough), Autonomous (the
controller picks each step) and a latched EStop that only an explicit reset clears.

Coaching (`coaching=True`, the roverd profile): in Autonomous a held command overrides the
controller for the steps it is held, each recorded as a correction; evolution keeps running.
With an `approval_window_s`, a step the controller drives within that time after the last
correction is an approval, pending until the next decision plus `approval_margin_s` (a
person's reaction) and recorded only if no press came. Each is labelled on its decision's
frame. Which command a step's case takes and when (the press lag, `press_lag_s`) is the
`Labeller`'s (roverd.core.labels); the machine tells it each press, step, release and
interruption. Without coaching (the thesis), a press in Autonomous takes over to Idle.

Asking (`ask_for_help`, with coaching): a decision that is not sure (`Decided.sure`) is not
driven; the rover stands and asks (`Asked`) until the person answers with a press (the
question's frame is stored as `asked` with the press's command, and the press drives) or
"go on" (`GoOn`: an approval of the rover's command if the page showed its frame, then the
rover drives it). A stop, a fault, a mode change or the end of watching drops the question.
After a "go on" (`ask_quiet_after="go on"`) or any answer ("answer") the next
`ask_quiet_steps` decisions are driven without asking (an unsure one is then no approval:
nobody looked at it); a press still takes any of them over, and a stop, a fault, a mode
change or the end of watching ends the quiet as it drops a question.
Without `ask_forward` the rover asks only about a turn: an unsure forward step is driven
as a sure one is (an approval when nobody objects; the forward steps it doubts are nearly
always right, docs/experiment.md). Without `ask_silent_approvals` a rover that
asks takes no step nobody objected to for an approval (the person relies on the questions
and does not watch every step): only "go on" approves, and a press within the lag still
relabels a step as a correction.

Supervised autonomy (`needs_watcher=True`, the daemon): Autonomous needs a person watching
(SupervisionChanged). When none is left the rover stops and the mode goes to Idle saying
why; it drives itself again only when asked again. No approval is recorded while unwatched.

Driving is step-wise: a step drives one command for `step_s`, then the motors stop; the next
starts `interval_s` after the previous one began, whatever the message rate (a held command
repeats steps; in Autonomous the machine asks for a decision each interval). The one
exception: in coaching a press during a decided step takes it over at once, once.
Whole steps (`whole_step=True`, `[drive] whole_step_per_press`; the thesis's remote sent
commands, each one step): in a manual mode a press drives at least its one whole step. Let go
of during its first step, that step runs to its end and the motors stop then; let go of before
its first step began (a step of another press under way, or the interval not yet over), the
step is owed and begins when due (a new press replaces it; a repeat of another press's hold
under way stops at once, that press's first step runs on). Let go of after its first step, the
motors stop at once as always. Only the person's letting go (`Released.let_go`) waits: a
dead-man expiry, a lost driver, a stop, a fault and a mode change stop at once and drop an
owed step.
Teaching data (EditRequested) may change only while a person drives by hand; elsewhere the
request is refused with the reason. Safety wins every race: a fault stops the motors and
blocks driving until it clears; a release in a manual mode stops the motors (with whole
steps, once the press's first step is over); a stop latches.

The runtime feeds events with the current time to `handle`, calls `tick` at
`next_deadline()`, and carries out the returned effects in order.
"""

from __future__ import annotations

from typing import Literal

from roverd.core.commands import Command
from roverd.core.labels import Labeller
from roverd.core.mode_events import (
    STEP_END,
    Answered,
    ApplyEdit,
    Asked,
    CaseKind,
    CasesChanged,
    ControllerChanged,
    Decided,
    Drive,
    DriveHeld,
    DriveTiming,
    EditRequested,
    Effect,
    EmergencyStop,
    Event,
    FaultCleared,
    FaultRaised,
    GoOn,
    Intervened,
    Mode,
    ModeCause,
    ModeChanged,
    ModeRequested,
    Rejected,
    Released,
    RequestDecision,
    ResetPressed,
    StartEvolution,
    StopEvolution,
    StopMotors,
    StopPressed,
    SupervisionChanged,
    TakeRoadSample,
    TeachingEdit,
)
from roverd.errors import InputError

QuietAfter = Literal["go on", "answer"]  # what starts the quiet: a "go on", or any answer

# --------------------------------------------------------------------------- the machine


class ModeMachine:
    """The mode state; `handle(event, now)` and `tick(now)` return the effects to carry out."""

    def __init__(
        self,
        timing: DriveTiming,
        *,
        cases_ready: bool = False,
        has_controller: bool = False,
        coaching: bool = False,
        approval_window_s: float = 0.0,
        needs_watcher: bool = False,
        approval_margin_s: float = 0.7,
        press_lag_s: float = 0.0,
        ask_for_help: bool = False,
        whole_step: bool = False,
        ask_quiet_steps: int = 0,
        ask_quiet_after: QuietAfter = "go on",
        ask_silent_approvals: bool = True,
        ask_forward: bool = True,
    ) -> None:
        for name, value in (("approval_window_s", approval_window_s),
                            ("approval_margin_s", approval_margin_s), ("press_lag_s", press_lag_s),
                            ("ask_quiet_steps", ask_quiet_steps)):
            if value < 0:
                raise InputError(f"{name} {value}: must be >= 0")
        self.timing = timing
        self.coaching = coaching
        self.approval_window_s, self.approval_margin_s = approval_window_s, approval_margin_s
        self.press_lag_s, self.ask_for_help = press_lag_s, ask_for_help
        self.whole_step = whole_step  # a press in a manual mode drives at least one whole step
        self.labels = Labeller(press_lag_s)  # which command each teaching step's case takes
        self.needs_watcher = needs_watcher
        self.question: tuple[Command, int | None] | None = None  # (command, frame) asked about
        self.questions = {"asked": 0, "press": 0, "go on": 0, "quiet": 0, "forward": 0}
        # asked, answered how; "quiet": unsure decisions driven without asking after an answer;
        # "forward": unsure forward steps driven as sure ones (`ask_forward` off)
        self.ask_quiet_steps = ask_quiet_steps
        if ask_quiet_after not in ("go on", "answer"):
            raise InputError(f"ask_quiet_after {ask_quiet_after!r}: use \"go on\" or \"answer\"")
        self.ask_quiet_after = ask_quiet_after
        self.ask_silent_approvals = ask_silent_approvals
        self.ask_forward = ask_forward  # False: an unsure forward step is driven as a sure one
        self.quiet = 0  # decisions still to drive without asking (after an answer)
        self.watched = not needs_watcher  # a person watches (always, unless supervision is on)
        self.interventions = 0
        self.repeated_stops = 0  # STOPs that found the e-stop already latched
        self._last_correction_at: float | None = None
        self.mode = Mode.IDLE
        self.held: Command | None = None
        self.motion: Command | None = None
        self.faults: dict[str, str] = {}
        self.evolving = False
        self.cases_ready, self.has_controller = cases_ready, has_controller
        self.awaiting_decision = False
        self._step_ends_at: float | None = None
        self._next_step_at: float | None = None
        self._decided_step = False  # the step under way is the controller's (an override may take it)
        self._press_steps = 0  # manual steps begun since the command held was pressed
        self._first_of_press = False  # the manual step under way is the first of the press that began it
        self._owed: Command | None = None  # whole steps: a press let go of before its first step

    # ------------------------------------------------------------------ queries

    @property
    def estop(self) -> bool:
        """True while the e-stop is latched."""
        return self.mode is Mode.ESTOP

    @property
    def waiting_cases(self) -> int:
        """Cases waiting for the press lag or a person's chance to object."""
        return self.labels.waiting

    @property
    def cases_dropped(self) -> int:
        """Teaching steps whose case was dropped, whatever the reason (`labels.dropped`)."""
        return self.labels.dropped_total

    def next_deadline(self) -> float | None:
        """The time at which `tick` has something to do (None: nothing scheduled)."""
        deadlines = []
        if self._step_ends_at is not None:
            deadlines.append(self._step_ends_at)
        if self._wants_step() and self._next_step_at is not None:
            deadlines.append(self._next_step_at)
        labels = self.labels.next_deadline()
        if labels is not None:
            deadlines.append(labels)
        return min(deadlines) if deadlines else None

    # ------------------------------------------------------------------ inputs

    def handle(self, event: Event, now: float) -> list[Effect]:
        """Apply one event at time `now`; the effects to carry out, in order."""
        if isinstance(event, DriveHeld):
            return self._drive_held(event.command, now)
        if isinstance(event, Released):
            return self._released(event.reason, now, event.let_go)
        if isinstance(event, StopPressed):
            if self.mode is Mode.ESTOP:
                # Already latched, motors stopped, nothing can drive: a repeat costs nothing.
                self.repeated_stops += 1
                return []
            return self._estop(f"stop from {event.source}", now, event.source)
        if isinstance(event, ResetPressed):
            return self._reset(event.source)
        if isinstance(event, ModeRequested):
            return self._set_mode(event.mode, now, "operator")
        if isinstance(event, Decided):
            return self._decided(event.command, now, event.frame_seq, event.sure)
        if isinstance(event, GoOn):
            return self._go_on(event.frame, now)
        if isinstance(event, CasesChanged):
            self.cases_ready = event.ready
            if not event.ready and self.evolving:  # a person removed cases: wait for more
                self.evolving = False
                return [StopEvolution("too few cases: some command is below the minimum")]
            return self._maybe_start_evolution()
        if isinstance(event, ControllerChanged):
            self.has_controller = event.available
            return []
        if isinstance(event, FaultRaised):
            return self._fault(event.kind, event.detail, now)
        if isinstance(event, FaultCleared):
            return self._fault_cleared(event.kind, now)
        if isinstance(event, SupervisionChanged):
            return self._supervision(event.watched, event.reason, now)
        if isinstance(event, EditRequested):
            return self._edit(event.edit, now)
        raise InputError(f"mode machine: unknown event {event!r}")

    def tick(self, now: float) -> list[Effect]:
        """Advance time to `now`: end a drive step, start the next one, ask for a decision,
        record the approvals nobody objected to."""
        effects = self.labels.settle(now)
        if self._step_ends_at is not None and now >= self._step_ends_at:
            self._step_ends_at = None
            ending = self.motion
            self.motion = None
            continuing = (
                ending is not None
                and self.mode.manual
                and self.held == ending
                and self._next_step_at is not None
                and now >= self._next_step_at
                and not self.faults
            )
            if not continuing:
                effects.append(StopMotors(STEP_END))
        if self._wants_step() and self._next_step_at is not None and now >= self._next_step_at:
            if self.held is not None and (self.mode.manual or self._coached):
                effects.extend(self._begin_step(self.held, now))
            elif self._owed is not None and self.mode.manual:
                # the owed whole step of a press let go of: it begins, then the press is over
                effects.extend(self._begin_step(self._owed, now))
                self._owed = None
                if self._labels_presses:
                    effects.extend(self.labels.release(now))
            elif self.mode is Mode.AUTONOMOUS:
                self.awaiting_decision = True
                effects.append(RequestDecision())
        return effects

    # ------------------------------------------------------------------ handlers

    @property
    def _coached(self) -> bool:
        return self.coaching and self.mode is Mode.AUTONOMOUS

    @property
    def _labels_presses(self) -> bool:
        """Whether a press's command labels training cases in this mode."""
        return self.mode is Mode.TRAINING or self._coached

    def _wants_step(self) -> bool:
        if self.faults or self._step_ends_at is not None:
            return False
        if self.mode.manual:
            return self.held is not None or self._owed is not None
        return self.mode is Mode.AUTONOMOUS and not self.awaiting_decision and self.question is None

    def _begin_step(
        self, command: Command, now: float, decided: bool = False, frame_seq: int | None = None,
        at_press: bool = False, labelled: bool = True, approvable: bool = True,
    ) -> list[Effect]:
        effects: list[Effect] = []
        if self.mode is Mode.TRAIN_VISION:
            effects.append(TakeRoadSample())
        elif self.mode is Mode.TRAINING:
            effects.extend(self.labels.held_step(now, "demonstration", at_press=at_press))
        elif self._coached and not decided:
            self._last_correction_at = now
            effects.extend(self.labels.held_step(now, "correction", at_press=at_press))
        elif self._coached and labelled:
            # An approval only once a person could have objected: the next decision plus a
            # reaction; unwatched, the decision still waits a press lag in case a press relabels it.
            silent_ok = self.ask_silent_approvals or not self.ask_for_help
            watching = approvable and silent_ok and self._watching(now)
            commit_at = now + self.timing.interval_s + self.approval_margin_s if watching else None
            effects.extend(self.labels.rover_step(command, now, frame_seq, commit_at))
        self._decided_step = decided
        if self.mode.manual:
            self._first_of_press = self._press_steps == 0
            self._press_steps += 1
        effects.append(Drive(command))
        self.motion = command
        self._step_ends_at = now + self.timing.duration(command)
        self._next_step_at = now + self.timing.interval_s
        return effects

    def _drive_held(self, command: Command, now: float) -> list[Effect]:
        if self.mode is Mode.ESTOP:
            return [Rejected(f"drive {command.letter}", "e-stop latched; reset first")]
        effects: list[Effect] = []
        if self.mode is Mode.AUTONOMOUS and not self.coaching:
            effects.extend(self._set_mode(Mode.IDLE, now, "manual takeover", "takeover"))
        self._owed = None  # a new press replaces a step owed to the one before
        if self.held == command:
            return effects  # a repeat: the step schedule carries on in tick()
        self.held = command
        self._press_steps = 0
        if self._labels_presses:
            kind: CaseKind = "correction" if self._coached else "demonstration"
            effects.extend(self.labels.press(command, now, kind, refused=bool(self.faults)))
        if self.faults:
            effects.append(Rejected(f"drive {command.letter}", self._fault_text()))
            return effects
        if self._coached:
            self.interventions += 1
            effects.append(Intervened(command))
            if self.question is not None:  # the press answers the question (labels.press stored it)
                self.question = None
                self.questions["press"] += 1
                self.quiet = self.ask_quiet_steps if self.ask_quiet_after == "answer" else 0
                effects.append(Answered("press"))
            self.awaiting_decision = False  # a decision still on its way is not driven
            self._last_correction_at = now
        override = self._coached and self.motion is not None and self._decided_step
        if override or (self._step_ends_at is None and self._due(now)):
            # a step starts now; a change in the middle of a step waits for the next one
            self._step_ends_at = None
            effects.extend(self._begin_step(command, now, at_press=True))
        return effects

    def _edit(self, edit: TeachingEdit, now: float) -> list[Effect]:
        """A change of the teaching data: only while a person drives by hand (Idle, Train
        Vision, Training), never in Autonomous nor under a latched e-stop. An undo also drops
        the cases still waiting for their press lag (they are of the last moments)."""
        if self.mode is Mode.ESTOP:
            return [Rejected(edit.request, "e-stop latched; reset first")]
        if self.mode is Mode.AUTONOMOUS:
            return [Rejected(edit.request, "the rover drives itself; choose Idle or Training first")]
        effects = self.labels.undo(now) if edit.kind == "undo" else []
        return [*effects, ApplyEdit(edit)]

    def _watching(self, now: float) -> bool:
        last = self._last_correction_at
        return self.watched and last is not None and now - last <= self.approval_window_s

    def _supervision(self, watched: bool, reason: str, now: float) -> list[Effect]:
        self.watched = watched or not self.needs_watcher
        if self.watched:
            return []
        self._last_correction_at = None  # no approvals until a person corrects again
        kept = self.labels.interrupt(now, ends_press=False)
        if self.mode is not Mode.AUTONOMOUS:
            return kept
        return self._set_mode(Mode.IDLE, now, f"autonomy stopped, nobody watching: {reason}",
                              "unwatched", reason) + kept

    def _due(self, now: float) -> bool:
        return self._next_step_at is None or now >= self._next_step_at

    def _released(self, reason: str, now: float, let_go: bool = False) -> list[Effect]:
        if self.whole_step and let_go and self.mode.manual and self.held is not None and not self.faults:
            if self._press_steps == 1 and self.motion is not None:
                # the press's first step runs to its end; tick() stops the motors then
                self.held = None
                return self.labels.release(now) if self._labels_presses else []
            if self._press_steps == 0:  # its step has not begun: it is owed, and begins when due
                self._owed, self.held = self.held, None
                if self.motion is None or self._first_of_press:
                    return []  # (another press's first step runs on to its end)
                self.motion = None  # a repeat of another press's hold stops at once
                self._step_ends_at = None
                return [StopMotors(f"released: {reason}")]
        self._owed = None  # anything else stops at once, an owed step with it
        # letting go drops what the hold repeated within the press lag (labels.py)
        effects = self.labels.release(now) if self._labels_presses else []
        self.held = None
        if not self.mode.manual:
            return effects  # an override step in Autonomous runs to its end; the controller resumes
        self.motion = None
        self._step_ends_at = None
        return [StopMotors(f"released: {reason}"), *effects]

    def _estop(self, reason: str, now: float, source: str = "") -> list[Effect]:
        effects: list[Effect] = [EmergencyStop(reason)]
        effects.extend(self._halt(now))
        if self.evolving:
            self.evolving = False
            effects.append(StopEvolution("e-stop"))
        if self.mode is not Mode.ESTOP:
            effects.append(ModeChanged(self.mode, Mode.ESTOP, reason, "stop", source))
            self.mode = Mode.ESTOP
        return effects

    def _reset(self, source: str) -> list[Effect]:
        if self.mode is not Mode.ESTOP:
            return []
        self.mode = Mode.IDLE
        return [ModeChanged(Mode.ESTOP, Mode.IDLE, f"reset from {source}", "reset", source)]

    def _set_mode(
        self, mode: Mode, now: float, reason: str, cause: ModeCause = "operator", detail: str = ""
    ) -> list[Effect]:
        if mode is Mode.ESTOP:
            return self._estop(f"mode estop from {reason}", now)
        if self.mode is Mode.ESTOP:
            return [Rejected(f"mode {mode.value}", "e-stop latched; reset first")]
        if mode is self.mode:
            return []
        if mode is Mode.AUTONOMOUS and self.needs_watcher and not self.watched:
            return [
                Rejected(
                    "mode autonomous",
                    "nobody is watching: keep the page open (or the button box connected) to drive",
                )
            ]
        if mode is Mode.AUTONOMOUS and not self.has_controller:
            return [
                Rejected(
                    "mode autonomous",
                    "no controller yet; train first (Training mode until evolution has run)",
                )
            ]
        effects: list[Effect] = [StopMotors(f"mode {mode.value}")]
        effects.extend(self._halt(now))
        if self.evolving and mode is not Mode.TRAINING and not (self.coaching and mode is Mode.AUTONOMOUS):
            self.evolving = False
            effects.append(StopEvolution(f"mode {mode.value}"))
        effects.append(ModeChanged(self.mode, mode, reason, cause, detail))
        self.mode = mode
        if mode is Mode.AUTONOMOUS:
            self._next_step_at = now
            effects.extend(self.tick(now))
        effects.extend(self._maybe_start_evolution())
        return effects

    def _halt(self, now: float) -> list[Effect]:
        self._last_correction_at = None
        self.question = None
        self.quiet = 0
        effects = self.labels.interrupt(now, ends_press=True)
        self.held = None
        self._owed = None
        self.motion = None
        self.awaiting_decision = False
        self._step_ends_at = None
        self._next_step_at = None
        return effects

    def _decided(self, command: Command | None, now: float, seq: int | None, sure: bool) -> list[Effect]:
        if self.mode is not Mode.AUTONOMOUS or not self.awaiting_decision:
            return []
        self.awaiting_decision = False
        if self.faults:
            return []
        if command is None or (self.held is not None and self._coached):
            self._next_step_at = now + self.timing.interval_s
            return []
        asks = self.ask_for_help and self._coached
        quiet = asks and self.quiet > 0
        if quiet:
            self.quiet -= 1
        unsure = asks and not sure
        if unsure and not quiet:
            if self.ask_forward or command != Command.FORWARD:  # stand still and ask
                self.question = (command, seq)
                self.questions["asked"] += 1
                return [*self.labels.ask(command, now, seq), Asked(command, seq)]
            self.questions["forward"] += 1  # an unsure forward step, driven as a sure one
            return self._begin_step(command, now, decided=True, frame_seq=seq)
        self.questions["quiet"] += int(unsure)  # driven in the quiet after an answer: nobody approved it
        return self._begin_step(command, now, decided=True, frame_seq=seq, approvable=not unsure)

    def _go_on(self, frame: int, now: float) -> list[Effect]:
        """"Go on": drive the command asked about (an approval if the page showed its frame)."""
        if self.question is None or self.mode is not Mode.AUTONOMOUS:
            return [Rejected("go on", "the rover is not asking")]
        command, frame_seq = self.question
        self.question = None
        self.questions["go on"] += 1
        self.quiet = self.ask_quiet_steps
        seen = frame_seq is not None and frame >= frame_seq
        effects = [*self.labels.go_on(now, seen=seen), Answered("go on", seen)]
        drives = not self.faults and self.held is None
        return effects + (self._begin_step(command, now, decided=True, labelled=False) if drives else [])

    def _maybe_start_evolution(self) -> list[Effect]:
        learning = self.mode is Mode.TRAINING or self._coached
        if learning and self.cases_ready and not self.evolving:
            self.evolving = True
            return [StartEvolution()]
        return []

    def _fault(self, kind: str, detail: str, now: float) -> list[Effect]:
        new = kind not in self.faults
        self.faults[kind] = detail
        kept = self.labels.interrupt(now, ends_press=False)
        if self._owed is not None:  # a press let go of whose step had not begun: it never will
            self._owed = None
            if self._labels_presses:
                kept.extend(self.labels.release(now))
        self.motion = None
        self.question = None
        self.quiet = 0
        self.awaiting_decision = False
        self._step_ends_at = None
        return ([StopMotors(f"fault {kind}: {detail}")] if new else []) + kept

    def _fault_cleared(self, kind: str, now: float) -> list[Effect]:
        if self.faults.pop(kind, None) is None or self.faults:
            return []
        self._next_step_at = now
        return self.tick(now)

    def _fault_text(self) -> str:
        return "; ".join(f"{kind}: {detail}" for kind, detail in sorted(self.faults.items()))
