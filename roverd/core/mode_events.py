"""The mode machine's vocabulary: modes, drive timing, the events it takes and the effects it returns."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Literal, TypeAlias

from roverd.core.commands import Command
from roverd.errors import InputError


class Mode(StrEnum):
    """An operating mode; the value is the name used on the remote channel."""

    IDLE = "idle"
    TRAIN_VISION = "train_vision"
    TRAINING = "training"
    AUTONOMOUS = "autonomous"
    ESTOP = "estop"

    @property
    def manual(self) -> bool:
        """True for the modes in which the operator drives."""
        return self in (Mode.IDLE, Mode.TRAIN_VISION, Mode.TRAINING)


@dataclass(frozen=True, slots=True)
class DriveTiming:
    """Step-wise driving: a forward step drives `step_s`, a turn step `turn_step_s`
    (`step_s` when None); steps start `interval_s` apart."""

    step_s: float
    interval_s: float
    turn_step_s: float | None = None

    def __post_init__(self) -> None:
        for name, value in (("step_s", self.step_s), ("turn_step_s", self.turn)):
            if not 0.0 < value <= self.interval_s:
                raise InputError(
                    f"drive timing: need 0 < {name} <= interval_s, got {name}={value} "
                    f"interval_s={self.interval_s}; set [drive] {name} and decision_interval_s"
                )

    @property
    def turn(self) -> float:
        """How long a left or right step drives."""
        return self.step_s if self.turn_step_s is None else self.turn_step_s

    def duration(self, command: Command) -> float:
        """How long a step of `command` drives."""
        return self.step_s if command is Command.FORWARD else self.turn


# --------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class DriveHeld:
    """The operator holds `command` (repeats of the same command change nothing)."""

    command: Command


@dataclass(frozen=True, slots=True)
class Released:
    """Nothing is held any more (button let go, dead-man expiry, driver gone); `let_go`: the
    person let go of the button (with whole steps, a press's first step then runs to its end)."""

    reason: str
    let_go: bool = False


@dataclass(frozen=True, slots=True)
class StopPressed:
    """Emergency stop: latches EStop."""

    source: str


@dataclass(frozen=True, slots=True)
class ResetPressed:
    """Clear a latched EStop (back to Idle)."""

    source: str


@dataclass(frozen=True, slots=True)
class ModeRequested:
    """The operator asks for `mode`."""

    mode: Mode


@dataclass(frozen=True, slots=True)
class Decided:
    """The controller's choice on a fresh frame (None: no fresh frame, try next interval);
    `frame_seq` is that frame's sequence number (a case labelled by this decision stores it)."""

    command: Command | None
    frame_seq: int | None = None
    sure: bool = True  # False: unsure (roverd.core.confidence); with asking on, the rover asks


@dataclass(frozen=True, slots=True)
class GoOn:
    """The person answered the rover's question with "go on" (drive your own command);
    `frame` is the newest camera frame the page showed (-1: none), so an approval is
    recorded only when the person saw the frame the question is about."""

    frame: int


@dataclass(frozen=True, slots=True)
class CasesChanged:
    """The training-case library changed; `ready` when every command has enough cases."""

    counts: tuple[int, int, int]
    ready: bool


@dataclass(frozen=True, slots=True)
class ControllerChanged:
    """Whether a controller is available for Autonomous."""

    available: bool


@dataclass(frozen=True, slots=True)
class FaultRaised:
    """A safety fault (`link`, `camera`, `watchdog`, ...) became active."""

    kind: str
    detail: str


@dataclass(frozen=True, slots=True)
class FaultCleared:
    """A safety fault is over."""

    kind: str


@dataclass(frozen=True, slots=True)
class SupervisionChanged:
    """A watching operator appeared (`watched`) or none is left; Autonomous needs one."""

    watched: bool
    reason: str


EditKind = Literal["undo", "exclude", "include", "clear_cases", "clear_road", "fresh_lineage"]
EDIT_KINDS: tuple[EditKind, ...] = ("undo", "exclude", "include", "clear_cases", "clear_road",
                                    "fresh_lineage")


@dataclass(frozen=True, slots=True)
class TeachingEdit:
    """A person's change to what the rover was taught: undo the cases and road samples of the
    last `seconds`, exclude or include the cases `serials`, clear the cases or the road
    library, or start a fresh lineage."""

    kind: EditKind
    seconds: float = 0.0
    serials: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in EDIT_KINDS:
            raise InputError(f"edit {self.kind!r}: use one of {', '.join(EDIT_KINDS)}")
        if self.kind == "undo" and not self.seconds > 0:
            raise InputError(f"undo: seconds {self.seconds:g} must be > 0 (how far back to undo)")
        if self.kind in ("exclude", "include") and not self.serials:
            raise InputError(f"{self.kind}: name the cases' serials")

    @property
    def request(self) -> str:
        """The request as a refusal or a log line names it ("undo 5 s", "exclude case 7")."""
        if self.kind == "undo":
            return f"undo {self.seconds:g} s"
        if self.kind in ("exclude", "include"):
            return f"{self.kind} case {', '.join(map(str, self.serials))}"
        return self.kind.replace("_", " ")


@dataclass(frozen=True, slots=True)
class EditRequested:
    """The operator asks for a change of the teaching data (roverd.core.modes decides when)."""

    edit: TeachingEdit


Event: TypeAlias = (
    DriveHeld
    | Released
    | StopPressed
    | ResetPressed
    | ModeRequested
    | Decided
    | CasesChanged
    | ControllerChanged
    | FaultRaised
    | FaultCleared
    | SupervisionChanged
    | EditRequested
    | GoOn
)


# --------------------------------------------------------------------------- effects


@dataclass(frozen=True, slots=True)
class Drive:
    """Drive the motors with `command` (wheel speeds come from the drive config)."""

    command: Command


@dataclass(frozen=True, slots=True)
class StopMotors:
    """Stop the motors."""

    reason: str


STEP_END = "step end"
"""The reason of the stop that ends every drive step (the one routine stop)."""


@dataclass(frozen=True, slots=True)
class EmergencyStop:
    """Stop the motors at once, out of band."""

    reason: str


@dataclass(frozen=True, slots=True)
class TakeRoadSample:
    """Add the bottom-centre patch of the newest frame to the road library."""


CaseKind = Literal["demonstration", "correction", "approval", "asked"]
"""`asked`: the person's press answered the rover's question, on the frame it asked about."""


@dataclass(frozen=True, slots=True)
class KeepFrame:
    """Keep the newest fresh frame under `tag`: a case recorded later refers to it (the frame
    of a step whose label waits for a person's reaction time)."""

    tag: int


@dataclass(frozen=True, slots=True)
class RecordCase:
    """Store (frame, `command`) as a training case of `kind`: the frame the label refers to is
    decision `frame_seq`'s, or the one kept as `frame_tag`, or else the newest fresh frame."""

    command: Command
    kind: CaseKind = "demonstration"
    frame_seq: int | None = None
    frame_tag: int | None = None


UntaughtReason = Literal["no step", "refused"]


@dataclass(frozen=True, slots=True)
class Untaught:
    """A press stored no case with its command, and why: it ended before a step of it began
    (`no step`: a tap shorter than the wait for the next step), or the daemon refused it
    (`refused`: a fault blocked driving while it was held)."""

    command: Command
    reason: UntaughtReason


@dataclass(frozen=True, slots=True)
class Intervened:
    """The operator overrode the controller in Autonomous with `command` (one press)."""

    command: Command


@dataclass(frozen=True, slots=True)
class Asked:
    """The rover is unsure of `command` on frame `frame_seq`: it stands and asks for help."""

    command: Command
    frame_seq: int | None


AnswerKind = Literal["press", "go on"]


@dataclass(frozen=True, slots=True)
class Answered:
    """The person answered the question: with a press, or "go on" (`seen`: the page had shown
    the frame asked about, so the rover's own command was stored as an approval)."""

    how: AnswerKind
    seen: bool = False


@dataclass(frozen=True, slots=True)
class RequestDecision:
    """Run the controller on the next fresh frame and answer with Decided."""


@dataclass(frozen=True, slots=True)
class StartEvolution:
    """Start (or keep) the evolution supervisor running on the current cases."""


@dataclass(frozen=True, slots=True)
class StopEvolution:
    """Cancel a running evolution."""

    reason: str


ModeCause = Literal["operator", "takeover", "unwatched", "stop", "reset"]
"""Why the mode changed: a person asked for it, a press took over from Autonomous (no
coaching), nobody watched Autonomous any more, a STOP latched, a Reset released it."""


@dataclass(frozen=True, slots=True)
class ModeChanged:
    """The mode changed; announce it. `reason` is the log's words; `cause` and `detail` (who
    pressed STOP or Reset, why nobody watches) are what a notice for a person is made of."""

    old: Mode
    new: Mode
    reason: str
    cause: ModeCause = "operator"
    detail: str = ""


@dataclass(frozen=True, slots=True)
class ApplyEdit:
    """Carry out a change of the teaching data (the mode allows it; anything recorded before
    the request is stored first)."""

    edit: TeachingEdit


@dataclass(frozen=True, slots=True)
class Rejected:
    """An operator request was refused; tell the operator why."""

    request: str
    reason: str


Effect: TypeAlias = (
    Drive
    | StopMotors
    | EmergencyStop
    | TakeRoadSample
    | KeepFrame
    | RecordCase
    | Untaught
    | Intervened
    | Asked
    | Answered
    | RequestDecision
    | StartEvolution
    | StopEvolution
    | ModeChanged
    | ApplyEdit
    | Rejected
)
