"""One training set on the simulated rover, start to score: Train Vision, Training, evolution, test laps.

The story follows thesis 4.2-4.3 step by step:
1. Train Vision: the teacher drives the training track; each drive command samples the
   50 x 50 bottom-centre patch into the road library (30 samples).
2. Training: the teacher drives again; each drive command stores (frame, command) in the
   training cases (15 per command, 45 in all). Evolution starts as soon as every command
   has 10 cases and keeps going while the remaining cases arrive: before each new case is
   added, `generations_per_case` more generations run on the cases so far; then the table
   is updated (`Evolution.set_table`). The rest of the generations run on the full library.
3. Test: the best controller drives the testing track clockwise and counter-clockwise under
   the protocol of `roverd.sim.course`.

The schedule is counted in cases, never in wall time, so the same seed gives the same
numbers whether evolution runs inline or in a process pool (`PoolEvolution`).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
import numpy.typing as npt

from roverd.app.config import RoverConfig, SimConfig
from roverd.core.cases import CaseTable, TrainingCases
from roverd.core.controller import Controller
from roverd.core.evolve import Evolution, GAParams
from roverd.core.regions import RegionLayout, coverage, middle_third_share
from roverd.core.vision import RoadLibrary
from roverd.errors import InputError
from roverd.sim.course import Course, Driver, LapResult, run_lap
from roverd.sim.render import Renderer
from roverd.sim.rover import RoverParams, SimRover, rover_from_config
from roverd.sim.teacher import CoachingPass, Teacher, collect_road_samples
from roverd.sim.track import BUILTIN_TRACKS, Pose, Track, builtin_track, wrap_angle
from roverd.sim.world import World

ImageU8 = npt.NDArray[np.uint8]
Progress = Callable[[str], None]

# Road samples taken in Train Vision (thesis 4.2.1).
ROAD_SAMPLES = 30
# Generations run per training case that arrives after evolution has started. On the thesis
# robot evolution ran on the phone while the operator drove: the operator pressed a button
# about every second, and one generation (75 individuals x up to 45 cases, backprojection
# on a 2012 phone CPU) took longer than that. Half a generation per case keeps most of the
# evolution on the complete library, as there; docs/experiment.md discusses the choice.
GENERATIONS_PER_CASE = 0.5
# The decision cap of a lap: this many times the decisions a perfect driver needs
# (every forward step plus every turn step of the corners). Only runaways reach it.
DECISION_CAP_FACTOR = 4.0


@dataclass(frozen=True)
class TrainingSetSpec:
    """What to run: regions, generations, how weights are found, the seed and the test track."""

    regions: str = "fixed10"
    generations: int = 200
    weights: Literal["evolve", "backprop"] = "evolve"
    seed: int = 1
    track: str = "testing"  # a built-in name or a track file path
    generations_per_case: float = GENERATIONS_PER_CASE
    road_samples: int = ROAD_SAMPLES

    def __post_init__(self) -> None:
        RegionLayout.parse(self.regions)
        if self.generations < 1:
            raise InputError(f"generations {self.generations}: need at least 1")
        if self.generations_per_case < 0 or self.road_samples < 1:
            raise InputError("generations_per_case >= 0 and road_samples >= 1 required")
        if self.seed < 0:
            raise InputError(f"seed {self.seed}: must be >= 0")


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
    fitness_curve: tuple[float, ...]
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
    noise_presses: tuple[int, ...] = ()  # of those, the presses a perfect rover would get too
    corrections_kept: int = 0
    decision_interval_s: float = 0.5
    seconds: float = 0.0  # wall time: the one number a seed does not fix
    learning_seconds: float = 0.0  # wall time from the last case to the final controller

    @property
    def presses(self) -> int:
        """Operator presses: every demonstration step plus every coaching intervention."""
        return self.teacher_steps + sum(self.interventions)

    @property
    def teaching_minutes(self) -> float:
        """The operator's time in simulated minutes: demonstration plus coaching, step by step."""
        return (self.teacher_steps + self.coaching_steps) * self.decision_interval_s / 60.0

    @property
    def success(self) -> float:
        """Share of corners passed, 0..1."""
        return self.corners_passed / self.corners_total if self.corners_total else 0.0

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
            "noise_presses": list(self.noise_presses),
            "corrections_kept": self.corrections_kept,
            "teaching_minutes": round(self.teaching_minutes, 2),
            "learning_seconds": round(self.learning_seconds, 3),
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
            out["paths"] = {lap.direction: [list(map(list, s)) for s in lap.path] for lap in self.laps}
        return out


class EvolutionRunner(Protocol):
    """Runs chunks of generations: `start` a chunk, then `collect` the evolved Evolution."""

    def start(self, evolution: Evolution, generations: int) -> None: ...

    def collect(self) -> Evolution: ...


def _run_chunk(evolution: Evolution, generations: int) -> Evolution:
    """Worker side of PoolEvolution: evolve and send the whole Evolution back."""
    evolution.run(generations)
    return evolution


class InlineEvolution:
    """Runs each chunk in this process when it is collected."""

    def __init__(self) -> None:
        self._pending: tuple[Evolution, int] | None = None

    def start(self, evolution: Evolution, generations: int) -> None:
        self._pending = (evolution, generations)

    def collect(self) -> Evolution:
        if self._pending is None:
            raise InputError("collect() without start()")
        evolution, generations = self._pending
        self._pending = None
        return _run_chunk(evolution, generations)


class PoolEvolution:
    """Runs each chunk in an executor (a process pool) while this process keeps driving."""

    def __init__(self, executor: Executor) -> None:
        self.executor = executor
        self._future: Future[Evolution] | None = None

    def start(self, evolution: Evolution, generations: int) -> None:
        self._future = self.executor.submit(_run_chunk, evolution, generations)

    def collect(self) -> Evolution:
        if self._future is None:
            raise InputError("collect() without start()")
        future, self._future = self._future, None
        return future.result()


def load_track(name_or_path: str) -> Track:
    """A built-in track by name, else a track file."""
    if name_or_path in BUILTIN_TRACKS:
        return builtin_track(name_or_path)
    return Track.load(Path(name_or_path))


@functools.lru_cache(maxsize=4)
def _world(track_json: str, sim_json: str) -> World:
    """The room is the same for every training set: build each world once per process."""
    track = Track.model_validate_json(track_json)
    sim = SimConfig.model_validate_json(sim_json)
    return World(track, sim, seed=sim.seed)


def world_for(track: Track, sim: SimConfig) -> World:
    """The (cached) world of a track under a simulator configuration."""
    return _world(track.model_dump_json(), sim.model_dump_json())


class ControllerDriver:
    """The rover in Autonomous mode: render the camera, let the controller decide, do the step."""

    def __init__(
        self, renderer: Renderer, rover: SimRover, controller: Controller, sim: SimConfig,
        rng: np.random.Generator, hysteresis: float = 0.0, reversal_forward: bool = False,
    ) -> None:
        self.renderer = renderer
        self.rover = rover
        self.controller = controller
        self.decider = controller.decider(hysteresis, reversal_forward)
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
        self.decider.reset()
        return placed

    def step(self) -> Pose:
        frame = self.renderer.render(self.rover.pose, self.rng, self.rover.yaw_rate)
        command = self.decider.decide(frame)
        self.commands[int(command)] += 1
        self.rover.step(command)
        return self.rover.pose


def decision_cap(course: Course, params: RoverParams) -> int:
    """Decisions allowed per lap: DECISION_CAP_FACTOR x the ideal forward and turn steps."""
    turning = sum(abs(c.turn_deg) for c in course.corners)
    ideal = course.track.length / params.forward_step_m + math.radians(turning) / params.turn_step
    return math.ceil(DECISION_CAP_FACTOR * ideal)


def _layout_and_params(spec: TrainingSetSpec, config: RoverConfig) -> tuple[RegionLayout, GAParams]:
    layout = RegionLayout.parse(spec.regions)
    params = replace(config.evolution.ga_params(), weights=spec.weights)
    return layout, params


def run_training_set(
    spec: TrainingSetSpec,
    config: RoverConfig | None = None,
    *,
    runner: EvolutionRunner | None = None,
    progress: Progress | None = None,
    on_controller: Callable[[Controller], None] | None = None,
) -> TrainingSetResult:
    """Run one training set end to end; same spec and config, same numbers.

    With `config` None the built-in defaults of the `roverd` profile apply.
    """
    config = config if config is not None else RoverConfig()
    say = progress if progress is not None else (lambda _line: None)
    runner = runner if runner is not None else InlineEvolution()
    learning = config.learning
    t0 = time.perf_counter()
    sim = config.sim
    seeds = np.random.SeedSequence([spec.seed, 0x0A0E]).spawn(4)
    evolution_rng, test_rng, place_rng, coach_rng = (np.random.default_rng(s) for s in seeds)
    layout, params = _layout_and_params(spec, config)

    training = world_for(builtin_track("training"), sim)
    rover_rng, drive_rng = np.random.default_rng(spec.seed).spawn(2)  # as teacher.teach does
    teacher = Teacher(sim)
    rover = rover_from_config(training.track.point_at(0.0), sim, rover_rng)
    training_renderer = Renderer(training, sim)
    drive = teacher.drive_session(training, rover, training_renderer, drive_rng)

    # 1. Train Vision
    library = config.vision.library()
    vision_steps = collect_road_samples(library, drive, spec.road_samples, config.vision.patch)
    say(f"train vision: {len(library)} road samples in {vision_steps} drive commands")

    # 2. Training, with evolution from the moment every command has 10 cases
    per_command = config.cases.per_command
    cases = config.cases.store(library.spec)

    def table() -> CaseTable:
        return cases.table(library, mirror=learning.mirror)

    evolution: Evolution | None = None
    started_at = 0
    running = False
    owed = 0.0  # generations earned by arriving cases, not yet run
    training_steps = 0
    for frame, command in drive:
        if running and evolution is not None:
            evolution = runner.collect()  # the chunk ran while this frame was being driven
            running = False
            _announce(evolution, library, say, on_controller, f"cases {_counts(cases)}")
        cases.add(frame, command)
        training_steps += 1
        if evolution is None and cases.ready:
            evolution = Evolution(layout, params, table(), evolution_rng)
            started_at = len(cases)
            say(f"training: every command has {config.cases.min_per_command} cases "
                f"({_counts(cases)}): evolution starts")
        elif evolution is not None:
            owed += spec.generations_per_case
        if min(cases.counts) >= per_command:
            break
        if training_steps >= sim.teacher_max_steps:
            raise InputError(
                f"after {training_steps} drive commands the cases are {_counts(cases)}, not "
                f"{per_command} of each; raise sim.teacher_max_steps"
            )
        if evolution is not None and owed >= 1 and evolution.generation < spec.generations:
            chunk = min(int(owed), spec.generations - evolution.generation)
            owed -= chunk
            evolution.set_table(table())
            runner.start(evolution, chunk)
            running = True
    drive.close()
    if running and evolution is not None:
        evolution = runner.collect()
    if evolution is None:
        raise InputError(
            f"the teacher gave cases {_counts(cases)}: fewer than "
            f"{config.cases.min_per_command} of some command, so evolution never started"
        )
    learning_started = time.perf_counter()
    evolution.set_table(table())
    while_training = evolution.generation
    say(f"training: library complete ({_counts(cases)}) after {training_steps} drive commands; "
        f"{while_training} generations ran while cases arrived")
    chunk_size = max(1, config.evolution.chunk_generations)

    def evolve_until(target: int, note: str) -> Evolution:
        assert evolution is not None
        current = evolution
        while current.generation < target:
            runner.start(current, min(chunk_size, target - current.generation))
            current = runner.collect()
            _announce(current, library, say, on_controller, note)
        return current

    evolution = evolve_until(spec.generations, f"of {spec.generations}")

    # 3. Coaching: the operator follows the rover on the training track and corrects it
    interventions: list[int] = []
    noise_presses: list[int] = []
    coaching_steps = 0
    laps = learning.coaching_laps if learning.coaching else 0
    coach_rover = rover_from_config(training.track.point_at(0.0), sim, coach_rng)
    cap = _coaching_cap(training.track, RoverParams.from_config(sim))
    for lap_number in range(laps):
        decider = evolution.controller(library).decider(learning.hysteresis, learning.reversal_forward)
        coached = teacher.coach_pass(
            training, coach_rover, training_renderer, coach_rng, decider.decide,
            direction=1 if lap_number % 2 == 0 else -1, max_steps=cap, on_reset=decider.reset,
        )
        _store_coached(cases, coached, learning.approval_window_s, config.drive.decision_interval_s)
        interventions.append(coached.interventions)
        noise_presses.append(coached.noise_presses)
        coaching_steps += coached.steps
        learning_started = time.perf_counter()
        evolution.set_table(table())
        target = evolution.generation + learning.coaching_generations
        evolution = evolve_until(target, f"coaching pass {lap_number + 1}")
        say(f"coaching pass {lap_number + 1} of {laps}: {coached.interventions} interventions in "
            f"{coached.steps} steps (a perfect rover would get {coached.noise_presses}), "
            f"{coached.placements} put back; corrections kept {cases.corrections}")
    learning_seconds = time.perf_counter() - learning_started

    _genome, best_fitness = evolution.best
    controller = evolution.controller(
        library, {"seed": spec.seed, "source": "roverd sim", "weights": spec.weights}
    )
    boxes = controller.boxes

    # 4. Test laps, unaided
    test_track = load_track(spec.track)
    course = Course(test_track)
    world = world_for(test_track, sim)
    renderer = Renderer(world, sim)
    rover_params = RoverParams.from_config(sim)
    rover = SimRover(Pose(0.0, 0.0, 0.0), rover_params, test_rng)
    cap = decision_cap(course, rover_params)
    laps_driven = []
    for direction in course.directions:
        driver = ControllerDriver(
            renderer, rover, controller, sim, place_rng, learning.hysteresis, learning.reversal_forward
        )
        lap = run_lap(course, direction, driver, max_decisions=cap)
        say(f"test {direction}: passed {len(lap.passed)} of {len(course.corners)} corners; "
            f"failed {', '.join(f'{f.corner} ({f.reason})' for f in lap.failed) or 'none'}; "
            f"{lap.decisions} decisions")
        laps_driven.append(LapRecord.from_lap(lap))
    passed = sum(len(lap.passed) for lap in laps_driven)
    return TrainingSetResult(
        track=test_track.name,
        regions=layout.name,
        weights=spec.weights,
        generations=evolution.generation,
        seed=spec.seed,
        corners_passed=passed,
        corners_total=course.corners_total,
        coverage=float(coverage(boxes)),
        middle_third=float(middle_third_share(boxes)),
        best_fitness=float(best_fitness),
        boxes=tuple((int(b[0]), int(b[1]), int(b[2]), int(b[3])) for b in boxes),
        fitness_curve=tuple(float(f) for f in evolution.history),
        evolution_started_at=started_at,
        generations_while_training=while_training,
        road_samples=len(library),
        case_counts=cases.counts,
        teacher_steps=vision_steps + training_steps,
        laps=tuple(laps_driven),
        controller_json=controller.to_json(),
        profile=learning.profile,
        coaching_steps=coaching_steps,
        interventions=tuple(interventions),
        noise_presses=tuple(noise_presses),
        corrections_kept=cases.corrections,
        decision_interval_s=config.drive.decision_interval_s,
        seconds=time.perf_counter() - t0,
        learning_seconds=learning_seconds,
    )


def _store_coached(
    cases: TrainingCases, coached: CoachingPass, window_s: float, interval_s: float
) -> None:
    """Store a pass's presses as corrections and, as the daemon does, the steps the rover
    drove within `window_s` of the last press as approvals."""
    last_press: int | None = None
    for step, (frame, command, pressed) in enumerate(coached.watched):
        if pressed:
            last_press = step
            cases.add(frame, command, source="correction")
        elif last_press is not None and (step - last_press) * interval_s <= window_s:
            cases.add(frame, command, source="approval")


def _coaching_cap(track: Track, params: RoverParams) -> int:
    """Steps a coaching pass may take: DECISION_CAP_FACTOR x a perfect driver's steps."""
    turning = sum(abs(c.turn_deg) for c in track.corners)
    ideal = track.length / params.forward_step_m + math.radians(turning) / params.turn_step
    return math.ceil(DECISION_CAP_FACTOR * ideal)


def _counts(cases: TrainingCases) -> str:
    f, left, right = cases.counts
    return f"F{f}/L{left}/R{right}"


def _announce(
    evolution: Evolution, library: RoadLibrary, say: Progress,
    on_controller: Callable[[Controller], None] | None, note: str,
) -> None:
    _, fitness = evolution.best
    say(f"evolution: generation {evolution.generation} {note}: best fitness {fitness:.4f}")
    if on_controller is not None:
        on_controller(evolution.controller(library, {"generation": evolution.generation}))


def first_frame(spec: TrainingSetSpec, config: RoverConfig | None = None) -> tuple[ImageU8, Pose]:
    """A clean camera frame from the test start pose (clockwise lap), for the report."""
    config = config if config is not None else RoverConfig()
    track = load_track(spec.track)
    course = Course(track)
    pose = course.route(course.directions[0]).start_pose
    renderer = Renderer(world_for(track, config.sim), config.sim)
    return renderer.render_clean(pose), pose


__all__ = [
    "ControllerDriver",
    "Driver",
    "InlineEvolution",
    "PoolEvolution",
    "TrainingSetResult",
    "TrainingSetSpec",
    "run_training_set",
]
