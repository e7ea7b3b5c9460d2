"""What one training set gave: its laps and numbers; `to_dict()` is the JSON of `roverd sim --json`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from roverd.sim.course import LapResult


@dataclass(frozen=True)
class LapRecord:
    """One test lap as the report needs it."""

    direction: str
    passed: tuple[int, ...]
    failed: tuple[tuple[int, str], ...]  # (corner, reason) in the order they failed
    failed_at: tuple[tuple[float, float], ...]
    decisions: int
    path: tuple[tuple[tuple[float, float], ...], ...] = field(repr=False)

    @classmethod
    def from_lap(cls, lap: LapResult) -> LapRecord:
        return cls(
            direction=lap.direction,
            passed=lap.passed,
            failed=tuple((f.corner, f.reason) for f in lap.failed),
            failed_at=tuple((round(f.at.x, 4), round(f.at.y, 4)) for f in lap.failed),
            decisions=lap.decisions,
            path=tuple(tuple((round(x, 4), round(y, 4)) for x, y in seg) for seg in lap.path),
        )


@dataclass(frozen=True)
class TrainingSetResult:
    """Everything one training set gave; `to_dict()` is the JSON of `roverd sim --json`."""

    track: str
    regions: str
    weights: str
    generations: int
    seed: int
    corners_passed: int
    corners_total: int
    coverage: float
    middle_third: float
    best_fitness: float
    boxes: tuple[tuple[int, int, int, int], ...]
    fitness_curve: tuple[float, ...]  # the best fitness of the drawn generations (the daemon's history)
    evolution_started_at: int
    generations_while_training: int
    road_samples: int
    case_counts: tuple[int, int, int]
    teacher_steps: int
    laps: tuple[LapRecord, ...]
    controller_json: str = field(repr=False)
    profile: str = "thesis"
    coaching_steps: int = 0  # steps the operator watched the rover drive the training track
    interventions: tuple[int, ...] = ()  # operator presses per coaching pass
    # The presses of each pass sorted against the noise-free rule (roverd.sim.noise): needed
    # (the rover's step was off the rule, the press on it), noise (the press off the rule),
    # agreeing (both on it); and the arc lengths (m, the track's own direction) of the needed.
    coaching_needed: tuple[int, ...] = ()
    coaching_noise: tuple[int, ...] = ()
    coaching_agreeing: tuple[int, ...] = ()
    # of the needed, those whose step was within the person's misjudgement of the rule
    # (roverd.sim.noise.NoiseTally.needed_close)
    coaching_needed_close: tuple[int, ...] = ()
    needed_at: tuple[tuple[float, ...], ...] = ()
    coaching_looks: tuple[int, ...] = ()  # judgements per pass (looks, not presses)
    looks_off_rule: tuple[int, ...] = ()  # of those, the ones that differed from the noise-free rule
    # The floor: presses per pass of the same person coaching a rover that drives the
    # noise-free rule (roverd.app.lab.training_set.coaching_floor); empty when not measured.
    coaching_floor: tuple[int, ...] = ()
    floor_needed: tuple[int, ...] = ()
    floor_noise: tuple[int, ...] = ()
    floor_agreeing: tuple[int, ...] = ()
    floor_placements: tuple[int, ...] = ()
    floor_seconds: float = 0.0  # wall time of the floor's passes
    corrections_kept: int = 0
    decision_interval_s: float = 0.5
    seconds: float = 0.0  # wall time: the one number a seed does not fix
    learning_seconds: float = 0.0  # wall time from the last case to the final controller
    # the person and the clock (roverd.sim.person, roverd.app.lab.virtual_time)
    demonstration_presses: int = 0  # buttons pressed demonstrating (a held button counts once)
    hands: str = ""  # the person's hands ([sim] person_hands)
    demonstration_taps: int = 0  # of the demonstration presses, taps
    coaching_taps: tuple[int, ...] = ()  # of the presses per coaching pass, taps
    coaching_placements: tuple[int, ...] = ()  # put-backs per coaching pass
    coaching_look_s: tuple[float, ...] = ()  # seconds the person looked at the rover, per pass
    coaching_s: tuple[float, ...] = ()  # how long each coaching pass took (simulated seconds)
    # the rover's questions while coached (roverd.sim.watching), per pass: asked, answered,
    # answered "go on", and needed (the rover's command differed from the noise-free rule)
    questions_asked: tuple[int, ...] = ()
    questions_answered: tuple[int, ...] = ()
    questions_go_on: tuple[int, ...] = ()
    questions_needed: tuple[int, ...] = ()
    reaction_s: float = 0.0  # the person's mean reaction time setting
    mean_reaction_s: float = 0.0  # the reaction times drawn, on average
    lookaways: int = 0  # times the person looked away
    evolution_generations_per_s: float = 0.0  # the modeled compute rate, generations over their seconds
    cost_model: str = ""  # the machine whose cost model timed the chunks ("" for a constant rate)
    chunks_sent: int = 0
    virtual_seconds: float = 0.0  # the story's length in simulated time
    frames_rendered: int = 0  # camera frames whose image was made (read by the daemon)
    # The label audit: per case kind, (labels the noise-free rule agrees with at the case's
    # frame, labels given); every case the daemon recorded, kept or not.
    label_agreement: dict[str, tuple[int, int]] = field(default_factory=dict)
    cases_refused: int = 0  # recorded cases the control loop refused (2 on their way already)
    fitness_generations: tuple[int, ...] = ()  # each fitness_curve point's generation (empty: 1, 2, ...)
    case_changes: tuple[int, ...] = ()  # the first generations evolved on changed cases

    @property
    def presses(self) -> int:
        """Operator presses: every demonstration step plus every coaching intervention."""
        return self.teacher_steps + sum(self.interventions)

    @property
    def teaching_minutes(self) -> float:
        """The operator's time in simulated minutes: demonstration plus coaching, step by step."""
        return (self.teacher_steps + self.coaching_steps) * self.decision_interval_s / 60.0

    @property
    def help_requests(self) -> dict[str, int]:
        """The rover's questions over the coaching passes: asked, answered (of which "go on"),
        and needed (its command differed from the noise-free rule where it asked)."""
        return {"asked": sum(self.questions_asked), "answered": sum(self.questions_answered),
                "go_on": sum(self.questions_go_on), "needed": sum(self.questions_needed)}

    @property
    def success(self) -> float:
        """Share of corners passed, 0..1."""
        return self.corners_passed / self.corners_total if self.corners_total else 0.0

    def coaching_passes(self) -> list[dict[str, Any]]:
        """Per coaching pass: presses, needed, noise, agreeing, the floor (None when not
        measured), put-backs, looks and looks off the rule; `roverd sim --json`'s."""
        def at(values: tuple[int, ...], i: int) -> int | None:
            return values[i] if i < len(values) else None

        return [{
            "presses": presses,
            "needed": at(self.coaching_needed, i),
            "needed_close": at(self.coaching_needed_close, i),
            "noise": at(self.coaching_noise, i),
            "agreeing": at(self.coaching_agreeing, i),
            "floor": at(self.coaching_floor, i),
            "floor_needed": at(self.floor_needed, i),
            "floor_noise": at(self.floor_noise, i),
            "floor_agreeing": at(self.floor_agreeing, i),
            "putbacks": at(self.coaching_placements, i),
            "asked": at(self.questions_asked, i),
            "look_s": round(self.coaching_look_s[i], 2) if i < len(self.coaching_look_s) else None,
            "seconds": round(self.coaching_s[i], 2) if i < len(self.coaching_s) else None,
            "floor_putbacks": at(self.floor_placements, i),
            "looks": at(self.coaching_looks, i),
            "looks_off_rule": at(self.looks_off_rule, i),
            "needed_at_m": list(self.needed_at[i]) if i < len(self.needed_at) else [],
        } for i, presses in enumerate(self.interventions)]

    def to_dict(self, full: bool = False) -> dict[str, Any]:
        """The summary as plain JSON types; `full` adds the fitness curve and driven paths."""
        out: dict[str, Any] = {
            "track": self.track,
            "regions": self.regions,
            "weights": self.weights,
            "generations": self.generations,
            "seed": self.seed,
            "corners_passed": self.corners_passed,
            "corners_total": self.corners_total,
            "success": self.success,
            "coverage": self.coverage,
            "middle_third": self.middle_third,
            "best_fitness": self.best_fitness,
            "boxes": [list(b) for b in self.boxes],
            "evolution_started_at": self.evolution_started_at,
            "generations_while_training": self.generations_while_training,
            "road_samples": self.road_samples,
            "case_counts": list(self.case_counts),
            "teacher_steps": self.teacher_steps,
            "profile": self.profile,
            "presses": self.presses,
            "coaching_steps": self.coaching_steps,
            "interventions": list(self.interventions),
            "coaching_passes": self.coaching_passes(),
            "help_requests": self.help_requests,
            "person_look_s": round(sum(self.coaching_look_s), 2),
            "looks_off_rule": list(self.looks_off_rule),
            "floor_seconds": round(self.floor_seconds, 3),
            "corrections_kept": self.corrections_kept,
            "teaching_minutes": round(self.teaching_minutes, 2),
            "learning_seconds": round(self.learning_seconds, 3),
            "demonstration_presses": self.demonstration_presses,
            "hands": self.hands,
            "demonstration_taps": self.demonstration_taps,
            "coaching_taps": list(self.coaching_taps),
            "coaching_placements": list(self.coaching_placements),
            "reaction_s": self.reaction_s,
            "mean_reaction_s": round(self.mean_reaction_s, 4),
            "lookaways": self.lookaways,
            "evolution_generations_per_s": round(self.evolution_generations_per_s, 3),
            "cost_model": self.cost_model,
            "chunks_sent": self.chunks_sent,
            "virtual_seconds": round(self.virtual_seconds, 3),
            "frames_rendered": self.frames_rendered,
            "label_agreement": {kind: list(pair) for kind, pair in self.label_agreement.items()},
            "cases_refused": self.cases_refused,
            "laps": [
                {
                    "direction": lap.direction,
                    "passed": list(lap.passed),
                    "failed": [{"corner": c, "reason": why} for c, why in lap.failed],
                    "decisions": lap.decisions,
                }
                for lap in self.laps
            ],
            "seconds": round(self.seconds, 3),
        }
        if full:
            out["fitness_curve"] = list(self.fitness_curve)
            out["fitness_generations"] = list(self.fitness_generations)
            out["case_changes"] = list(self.case_changes)
            out["paths"] = {lap.direction: [list(map(list, s)) for s in lap.path] for lap in self.laps}
        return out
