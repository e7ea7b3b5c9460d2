"""The core's settings: vision, cases, evolution, learning and drive sections, and the one way
to build the core's parts from them.

Every model is frozen and rejects unknown keys; `roverd.app.config` loads them from the TOML
file, the simulator and the benchmarks build them directly. A lower layer never imports the
app: the adapters (`roverd.adapters.settings`) and the simulator (`roverd.sim.settings`) own
their sections the same way.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from roverd.core.commands import Command
from roverd.core.confidence import Signal
from roverd.core.vision import HistogramSpec

if TYPE_CHECKING:
    from roverd.core.cases import TrainingCases
    from roverd.core.confidence import Familiar, Judge, Voters
    from roverd.core.controller import Controller, Decider
    from roverd.core.mode_events import DriveTiming
    from roverd.core.modes import ModeMachine
    from roverd.core.vision import RoadLibrary


class Section(BaseModel):
    """Base of every config section: frozen, unknown keys rejected, no booleans as numbers."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_as_number(cls, value: Any, info: ValidationInfo) -> Any:
        # TOML has real booleans; `port = true` must not become port 1.
        if isinstance(value, bool) and info.field_name is not None:
            annotation = cls.model_fields[info.field_name].annotation
            if annotation is not bool:
                raise ValueError(f"expected a {_kind_of(annotation)}, got the boolean {str(value).lower()}")
        return value


def _kind_of(annotation: Any) -> str:
    return {int: "whole number", float: "number", str: "string"}.get(annotation, "value of another type")


class VisionConfig(Section):
    space: Literal["hsv", "bgr", "lab", "ycrcb", "hls", "rgb", "luv", "gray"] = "hsv"
    channels: tuple[int, ...] = (0, 1)
    bins: tuple[int, ...] = (30, 32)
    ranges: tuple[tuple[int, int], ...] = ((0, 180), (0, 256))
    capacity: int = Field(30, ge=1, le=1000)
    patch: int = Field(50, ge=4, le=480)

    @model_validator(mode="after")
    def _spec_valid(self) -> VisionConfig:
        self.spec()
        return self

    def spec(self) -> HistogramSpec:
        """The histogram spec these settings describe (InputError when inconsistent)."""
        return HistogramSpec(self.space, self.channels, self.bins, self.ranges)

    def library(self) -> RoadLibrary:
        """An empty road library of `capacity` samples under this spec."""
        from roverd.core.vision import RoadLibrary

        return RoadLibrary(self.spec(), self.capacity)


class CasesConfig(Section):
    # the roverd profile's; the thesis profile's 15 is set by it (docs/experiment.md)
    per_command: int = Field(25, ge=1, le=1000)
    min_per_command: int = Field(10, ge=1, le=1000)
    replacement: Literal["oldest", "spread", "first"] = "spread"
    coached_per_command: int = Field(40, ge=0, le=1000)

    @model_validator(mode="after")
    def _min_fits(self) -> CasesConfig:
        if self.min_per_command > self.per_command:
            raise ValueError(
                f"min_per_command ({self.min_per_command}) must be <= per_command "
                f"({self.per_command}): evolution could never start"
            )
        return self

    def store(self, spec: HistogramSpec) -> TrainingCases:
        """An empty case store with these bounds, binning frames under `spec`."""
        from roverd.core.cases import TrainingCases

        return TrainingCases(
            self.per_command, self.min_per_command, self.replacement, self.coached_per_command, spec
        )


class GAParams(Section):
    """The GA's settings; the defaults are the thesis's (Tables 4.1 and 4.3). The [evolution]
    section (`EvolutionConfig`) extends them with what the supervisor needs."""

    population: int = Field(75, ge=4, le=10000)
    tournament: int = Field(3, ge=2, le=100)
    mutation_rate: float = Field(0.2, ge=0.0, le=1.0)
    mutation_step: float = Field(0.1, gt=0.0, le=10.0)
    coordinate_step: int = Field(2, ge=1, le=31)
    elitism: int = Field(2, ge=0, le=100)
    weight_init: float = Field(1.0, gt=0.0, le=100.0)
    weights: Literal["evolve", "backprop"] = "evolve"
    backprop_iterations: int = Field(40, ge=1, le=10000)
    backprop_rate: float = Field(0.5, gt=0.0, le=100.0)
    optimiser: Literal["ga", "self_adaptive"] = "ga"

    @model_validator(mode="after")
    def _population_fits(self) -> GAParams:
        if self.population < max(self.tournament, self.elitism + 1):
            raise ValueError(
                f"population {self.population} too small for tournament {self.tournament} "
                f"and elitism {self.elitism}"
            )
        return self


class EvolutionConfig(GAParams):
    """The [evolution] section: the GA's settings plus layout, budget, chunking and seed."""

    regions: str = "fixed10"
    generations: int = Field(300, ge=1, le=100000)
    # The roverd profile's steps, chosen by measurement (docs/experiment.md); GAParams keeps
    # the thesis's, which the thesis profile sets here.
    mutation_step: float = Field(0.5, gt=0.0, le=10.0)
    coordinate_step: int = Field(1, ge=1, le=31)
    chunk_generations: int = Field(10, ge=1, le=100000)
    # The schedule (docs/core.md, "The schedule"): 0, a new budget of `generations` after each
    # change of the cases, run as fast as the CPU goes (the thesis profile's); N > 0, each
    # change adds N generations, and evolution idles once they are spent, so the same
    # generations run on the same cases on any CPU that keeps up (the roverd profile's).
    generations_per_case: int = Field(10, ge=0, le=100000)
    seed: int = Field(1, ge=0)

    @field_validator("regions")
    @classmethod
    def _regions_known(cls, value: str) -> str:
        from roverd.core.regions import RegionLayout

        RegionLayout.parse(value)
        return value

    def ga_params(self) -> GAParams:
        """The GA's settings of this section alone (what a worker is sent)."""
        return GAParams.model_validate(self.model_dump(include=set(GAParams.model_fields)))


class LearningConfig(Section):
    """Which learning profile fills the keys a file leaves out, and the roverd profile's levers."""

    profile: Literal["thesis", "roverd"] = "roverd"
    mirror: bool = True
    coaching: bool = True
    approval_window_s: float = Field(30.0, ge=0.0, le=3600.0)
    approval_margin_s: float = Field(0.7, ge=0.0, le=10.0)
    # A press reacts to what the person saw this long before it: the cases of the steps begun
    # since take the press's command, and a release drops them (docs/experiment.md).
    press_lag_s: float = Field(0.6, ge=0.0, le=5.0)
    coaching_laps: int = Field(3, ge=0, le=1000)
    hysteresis: float = Field(0.0, ge=0.0, le=1.0)
    reversal_forward: bool = True
    # At most one forced forward step in this many decisions (1: no bound); docs/experiment.md.
    reversal_forward_every: int = Field(4, ge=1, le=1000)
    # A forward step straight after a turn, with the road ahead (the floor straight ahead's road
    # probability) below this, continues the turn, at most turn_until_road_steps in a row;
    # 0: off (roverd.core.controller.Decider; docs/experiment.md, "Sharp corners").
    turn_until_road: float = Field(0.3, ge=0.0, le=1.0)
    turn_until_road_steps: int = Field(12, ge=1, le=1000)
    # The rule may also start a turn: a forward step with the road ahead below turn_until_road
    # and no turn before it turns the way of the net's larger turn output (docs/experiment.md).
    turn_until_road_starts: bool = True
    # In coached Autonomous a decision less sure than `ask_threshold` by `ask_signal` stops the
    # rover and asks the person (roverd.core.confidence; docs/experiment.md, "Asking for help").
    # Off for now: with answers held, ask_quiet_steps = 4 and ask_forward = false it keeps the
    # 97 % on the testing loop with under half the looking, and fixed10@300 with 48 % of the
    # presses, but static32 needs 54 %; and every other roverd-profile figure was measured with
    # the person who watches every step (docs/experiment.md, "Asking about turns only").
    ask_for_help: bool = False
    ask_signal: Signal = "novelty"
    ask_threshold: float = Field(0.5, ge=0.0, le=1.0)
    # After a "go on" (ask_quiet_after "go on") or any answer ("answer": a press too) the next
    # this many decisions are driven without asking (a press still takes any over; an unsure
    # one is no approval); 0: ask at every unsure decision.
    ask_quiet_steps: int = Field(0, ge=0, le=1000)
    ask_quiet_after: Literal["go on", "answer"] = "go on"
    # Whether a rover that asks takes a step nobody objected to for an approval, as one that
    # does not ask does (false: only "go on" approves; the person no longer watches every step).
    ask_silent_approvals: bool = True
    # Whether an unsure forward step is asked about too (false: only a turn is; an unsure
    # forward step is driven as a sure one). docs/experiment.md, "Asking about turns only".
    ask_forward: bool = True
    ask_voters: int = Field(5, ge=1, le=100)  # the lineage's best few who vote (agreement)

    def decider(self, controller: Controller) -> Decider:
        """The controller's decision rule under these settings."""
        return controller.decider(self.hysteresis, self.reversal_forward, self.reversal_forward_every,
                                  self.turn_until_road, self.turn_until_road_steps,
                                  self.turn_until_road_starts)

    def judge(self, controller: Controller, voters: Voters | None = None,
              familiar: Familiar | None = None) -> Judge:
        """What a decision with `controller` is judged with under these settings: the lineage's
        best few only when `ask_signal` reads their vote (it costs a product per voter and their
        boxes), the cases' values, and the road ahead when the decider reads it."""
        from roverd.core.confidence import VOTING_SIGNALS, Judge

        return Judge(controller, voters if self.ask_signal in VOTING_SIGNALS else None, familiar,
                     road=self.turn_until_road > 0)


WheelSpeeds = tuple[Annotated[int, Field(ge=-255, le=255)], Annotated[int, Field(ge=-255, le=255)]]


class DriveConfig(Section):
    """Step-wise driving: wheel speeds (left, right) per command, step length and rate."""

    forward: WheelSpeeds = (160, 160)
    left: WheelSpeeds = (-140, 140)
    right: WheelSpeeds = (140, -140)
    step_s: float = Field(0.3, gt=0.0, le=10.0)
    turn_step_s: float = Field(0.15, gt=0.0, le=10.0)
    decision_interval_s: float = Field(0.5, gt=0.0, le=10.0)
    # In a manual mode a press drives at least its one whole step: let go of sooner, the step
    # runs to its end (the thesis's commands, a step each); after the first step a release
    # stops at once, and a stop, a fault, the dead-man or a mode change always do (modes.py).
    # The roverd profile's: off; the thesis profile's: on.
    whole_step_per_press: bool = False

    @model_validator(mode="after")
    def _step_fits(self) -> DriveConfig:
        for name, value in (("step_s", self.step_s), ("turn_step_s", self.turn_step_s)):
            if value > self.decision_interval_s:
                raise ValueError(
                    f"{name} ({value}) must be <= decision_interval_s ({self.decision_interval_s})"
                )
        return self

    def timing(self) -> DriveTiming:
        """The mode machine's step timing."""
        from roverd.core.mode_events import DriveTiming

        return DriveTiming(self.step_s, self.decision_interval_s, self.turn_step_s)

    def wheels(self, command: Command) -> tuple[int, int]:
        """The (left, right) wheel speeds of a drive command."""
        left, right = getattr(self, command.name.lower())
        return int(left), int(right)


def mode_machine(drive: DriveConfig, learning: LearningConfig, *, needs_watcher: bool = False) -> ModeMachine:
    """The mode machine under the drive and learning settings (the daemon and the simulator);
    `needs_watcher`: Autonomous needs a person watching (the daemon's supervised autonomy)."""
    from roverd.core.modes import ModeMachine

    return ModeMachine(
        drive.timing(), coaching=learning.coaching, approval_window_s=learning.approval_window_s,
        needs_watcher=needs_watcher, approval_margin_s=learning.approval_margin_s,
        press_lag_s=learning.press_lag_s, ask_for_help=learning.ask_for_help and learning.coaching,
        whole_step=drive.whole_step_per_press,
        ask_quiet_steps=learning.ask_quiet_steps, ask_quiet_after=learning.ask_quiet_after,
        ask_silent_approvals=learning.ask_silent_approvals, ask_forward=learning.ask_forward,
    )


