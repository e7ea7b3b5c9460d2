"""A scripted operator: drives the rover along the centreline from its true pose, as a person would."""

from __future__ import annotations

import math
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass

import numpy as np

from roverd.core.cases import TrainingCases
from roverd.core.commands import COMMANDS, Command
from roverd.core.vision import HistogramSpec, RoadLibrary
from roverd.errors import InputError
from roverd.sim.render import ImageU8, Renderer
from roverd.sim.rover import SimRover, rover_from_config
from roverd.sim.settings import SimConfig
from roverd.sim.track import Pose, Track, wrap_angle
from roverd.sim.world import World

# Where the operator puts the rover down on an open track: this far past its first point.
START_IN_M = 0.15
# A pass over an open track ends when the centre is this close to its last point.
END_MARGIN_M = 0.15


@dataclass(frozen=True, slots=True)
class TeacherParams:
    """How the operator steers: look-ahead, dead band, perception noise, mistakes, placement."""

    lookahead_m: float = 0.45
    tolerance: float = math.radians(10.0)
    noise: float = math.radians(4.0)
    noise_corr: float = 0.9
    wrong_rate: float = 0.03
    placement_noise_m: float = 0.02
    placement_noise: float = math.radians(4.0)

    @classmethod
    def from_config(cls, config: SimConfig) -> TeacherParams:
        return cls(
            lookahead_m=config.teacher_lookahead_m,
            tolerance=math.radians(config.teacher_tolerance_deg),
            noise=math.radians(config.teacher_noise_deg),
            noise_corr=config.teacher_noise_corr,
            wrong_rate=config.teacher_wrong_rate,
            placement_noise_m=config.placement_noise_m,
            placement_noise=math.radians(config.placement_noise_deg),
        )


@dataclass(frozen=True, slots=True)
class TeachingResult:
    """What a demonstration produced and how many drive commands it took."""

    library: RoadLibrary
    cases: TrainingCases
    vision_steps: int
    training_steps: int
    placements: int


class Teacher:
    """The operator with the remote: looks where the road goes and presses F, L or R.

    It steers at the centreline point `lookahead_m` ahead of the rover: when the direction
    to it differs from the heading by more than the dead band it turns, otherwise it goes
    forward. It misjudges the angle by a Gaussian error that persists from one command to
    the next (a person's misreading of a scene changes slowly, it is not drawn afresh for
    every button press) and presses a wrong button now and then. When the rover leaves the
    felt it picks it up and puts it back on the centreline; at the end of an open track it
    turns it round for another pass.
    """

    def __init__(self, config: SimConfig | TeacherParams | None = None) -> None:
        if isinstance(config, TeacherParams):
            self.params = config
        else:
            self.params = TeacherParams.from_config(config if config is not None else SimConfig())
        self.placements = 0
        self._misjudgement = 0.0

    def intended(self, track: Track, pose: Pose, direction: int) -> Command:
        """The command a perfect operator would give (no noise, no mistakes)."""
        return self._choose(self._angle_to_target(track, pose, direction))

    def decide(self, track: Track, pose: Pose, direction: int, rng: np.random.Generator) -> Command:
        """The command the operator gives, with perception noise and occasional mistakes."""
        return self.judge(track, pose, direction, rng)[0]

    def judge(
        self, track: Track, pose: Pose, direction: int, rng: np.random.Generator
    ) -> tuple[Command, float]:
        """`decide`'s command and the angle the operator believes the road is off the heading
        (radians, left positive; with its misjudgement): how big a correction it thinks it is."""
        p = self.params
        fresh = math.sqrt(1.0 - p.noise_corr**2) * p.noise * float(rng.standard_normal())
        self._misjudgement = p.noise_corr * self._misjudgement + fresh
        error = self._angle_to_target(track, pose, direction) + self._misjudgement
        command = self._choose(error)
        if rng.random() < p.wrong_rate:
            others = [c for c in COMMANDS if c != command]
            command = others[int(rng.integers(0, len(others)))]
        return command, error

    def margin_deg(self, track: Track, pose: Pose, direction: int, command: Command) -> float:
        """How many degrees the noise-free rule's angle at `pose` is from the angles where the
        rule says `command` (0 where it does): the misjudgement a person would need to press it."""
        return self._margin_deg(self._angle_to_target(track, pose, direction), command)

    def step_judged(
        self, track: Track, began: Pose | None, direction: int, step: Command | None
    ) -> tuple[Command | None, bool]:
        """The rule's command where a step began (None: no step seen), and whether the step
        is within the person's misjudgement of it there (`margin_deg` up to `params.noise`)."""
        if began is None:
            return None, False
        angle = self._angle_to_target(track, began, direction)
        close = step is not None and self._margin_deg(angle, step) <= math.degrees(self.params.noise)
        return self._choose(angle), close

    def _margin_deg(self, angle: float, command: Command) -> float:
        band = self.params.tolerance
        if command == Command.LEFT:
            off = band - angle
        elif command == Command.RIGHT:
            off = angle + band
        else:
            off = abs(angle) - band
        return math.degrees(max(0.0, off))

    def _choose(self, error: float) -> Command:
        if error > self.params.tolerance:
            return Command.LEFT
        if error < -self.params.tolerance:
            return Command.RIGHT
        return Command.FORWARD

    def _angle_to_target(self, track: Track, pose: Pose, direction: int) -> float:
        s = track.progress(pose.x, pose.y, direction)
        target = track.point_at(s + self.params.lookahead_m, direction)
        dx, dy = target.x - pose.x, target.y - pose.y
        if math.hypot(dx, dy) < 1e-6:
            return wrap_angle(target.heading - pose.heading)
        return wrap_angle(math.atan2(dy, dx) - pose.heading)

    def place(
        self, track: Track, rover: SimRover, s: float, direction: int, rng: np.random.Generator
    ) -> None:
        """Put the rover down on the centreline at arc length `s`, roughly aligned."""
        rover.place(self.placement(track, s, direction, rng))

    def placement(self, track: Track, s: float, direction: int, rng: np.random.Generator) -> Pose:
        """Where the operator puts the rover down at arc length `s` of the centreline, roughly
        aligned; it looks at the scene afresh (a new misjudgement)."""
        p = self.params
        base = track.point_at(s, direction)
        offset = p.placement_noise_m * rng.standard_normal(2)
        heading = base.heading + p.placement_noise * rng.standard_normal()
        self.placements += 1
        self._misjudgement = p.noise * float(rng.standard_normal())
        return Pose(base.x + offset[0], base.y + offset[1], wrap_angle(heading))

    def demonstrate(
        self,
        world: World,
        rover: SimRover,
        renderer: Renderer,
        rng: np.random.Generator,
        max_steps: int | None = None,
        direction: int = 1,
        step: Callable[[Command], None] | None = None,
    ) -> Generator[tuple[ImageU8, Command], None, None]:
        """Drive passes over the track; yield (frame seen, command given) for every command.

        The frame is what the camera saw when the command was given; the rover executes the
        command (one step) when the consumer asks for the next item; with `step` the consumer
        has done so through `step` (the daemon's drive effect). Passes alternate
        direction; the rover is put down at the start of each pass.
        """
        track = world.track
        start = start_of(track)
        self.place(track, rover, start, direction, rng)
        renderer.reset()
        pass_start = rover.odometer
        steps = 0
        while max_steps is None or steps < max_steps:
            pose = rover.pose
            frame = renderer.render(pose, rng, yaw_rate=rover.yaw_rate)
            command = self.decide(track, pose, direction, rng)
            yield frame, command
            (rover.step if step is None else step)(command)
            steps += 1
            pose = rover.pose
            if not track.on_track(pose.x, pose.y):
                s = track.progress(pose.x, pose.y, direction)
                self.place(track, rover, s, direction, rng)
                continue
            s = track.progress(pose.x, pose.y, direction)
            if track.closed:
                done = rover.odometer - pass_start >= track.length
            else:
                done = s >= track.length - END_MARGIN_M
            if done:
                direction = -direction
                self.place(track, rover, start, direction, rng)
                pass_start = rover.odometer


def start_of(track: Track) -> float:
    """Where a pass starts: the middle of the first stretch of a loop, just in on an open track."""
    if track.closed:
        first = track.stretches[0]
        return ((first.s0 + first.s1) / 2.0) % track.length
    return START_IN_M


def collect_road_samples(
    library: RoadLibrary,
    drive: Iterator[tuple[ImageU8, Command]],
    samples: int = 30,
    patch: int = 50,
) -> int:
    """Train Vision: every drive command samples the bottom-centre patch; returns commands used."""
    steps = 0
    for frame, _command in drive:
        library.add_sample(frame, patch)
        steps += 1
        if steps >= samples:
            return steps
    raise InputError(
        f"the demonstration ended after {steps} commands, before {samples} road samples; "
        "raise sim.teacher_max_steps"
    )


def collect_training_cases(
    cases: TrainingCases, drive: Iterator[tuple[ImageU8, Command]], max_steps: int
) -> int:
    """Training: store (frame, command) until every command has `per_command` cases.

    Returns the commands used; InputError when `max_steps` commands were not enough.
    """
    steps = 0
    for frame, command in drive:
        cases.add(frame, command)
        steps += 1
        if min(cases.counts) >= cases.per_command:
            return steps
        if steps >= max_steps:
            break
    f, left, right = cases.counts
    raise InputError(
        f"after {steps} drive commands the cases are F{f}/L{left}/R{right}, not "
        f"{cases.per_command} of each; raise sim.teacher_max_steps or use a track with more turns"
    )


def teach(
    world: World,
    config: SimConfig | None = None,
    seed: int | None = None,
    spec: HistogramSpec | None = None,
    samples: int = 30,
    per_command: int = 15,
    min_per_command: int = 10,
    capacity: int = 30,
) -> TeachingResult:
    """One operator demonstration on `world`: Train Vision (`samples` commands), then Training.

    The same rover drives on from where Train Vision left it, as on the robot. Same seed,
    same library and cases.
    """
    cfg = config if config is not None else world.config
    seed = cfg.seed if seed is None else seed
    rover_rng, drive_rng = np.random.default_rng(seed).spawn(2)
    renderer = Renderer(world, cfg)
    teacher = Teacher(cfg)
    start = world.track.point_at(0.0)
    rover = rover_from_config(start, cfg, rover_rng)
    drive = teacher.demonstrate(world, rover, renderer, drive_rng)
    library = RoadLibrary(spec if spec is not None else HistogramSpec(), capacity)
    vision_steps = collect_road_samples(library, drive, samples)
    cases = TrainingCases(per_command, min_per_command, spec=library.spec)
    training_steps = collect_training_cases(cases, drive, cfg.teacher_max_steps)
    drive.close()
    return TeachingResult(library, cases, vision_steps, training_steps, teacher.placements)
