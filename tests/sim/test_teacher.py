"""The scripted operator: sensible commands, 30 road samples and 15/15/15 cases in bounded steps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roverd.app.config import SimConfig
from roverd.core.cases import TrainingCases
from roverd.core.commands import Command
from roverd.errors import InputError
from roverd.sim.render import Renderer
from roverd.sim.rover import rover_from_config
from roverd.sim.teacher import Teacher, TeacherParams, collect_training_cases, teach
from roverd.sim.track import Pose, builtin_track
from roverd.sim.world import World


@pytest.fixture(scope="module")
def training_world() -> World:
    return World(builtin_track("training"), SimConfig(), seed=2)


def test_intended_command_follows_the_road() -> None:
    track = builtin_track("training")
    teacher = Teacher()
    pose = track.pose_on_stretch(1, fraction=0.3)
    assert teacher.intended(track, pose, 1) == Command.FORWARD
    pointing_left = Pose(pose.x, pose.y, pose.heading + math.radians(30))
    assert teacher.intended(track, pointing_left, 1) == Command.RIGHT
    pointing_right = Pose(pose.x, pose.y, pose.heading - math.radians(30))
    assert teacher.intended(track, pointing_right, 1) == Command.LEFT
    # drifted to the left of the centreline: steer back right
    drifted = Pose(pose.x, pose.y + 0.15, pose.heading)
    assert teacher.intended(track, drifted, 1) == Command.RIGHT
    # before the left corner of stretch 1 into 2 the road ahead bends left
    before_corner = track.point_at(track.stretch(1).length - 0.05)
    assert teacher.intended(track, before_corner, 1) == Command.LEFT
    # driven the other way, the same corner is a right turn
    assert teacher.intended(track, track.point_at(track.length - 1.55, -1), -1) == Command.RIGHT


def test_a_steps_margin_is_the_misjudgement_that_would_have_pressed_it() -> None:
    track = builtin_track("training")
    teacher = Teacher()  # dead band 10 degrees, misjudgement 4
    pose = track.pose_on_stretch(1, fraction=0.3)
    assert teacher.margin_deg(track, pose, 1, Command.FORWARD) == 0.0  # the rule says it
    assert teacher.margin_deg(track, pose, 1, Command.LEFT) == pytest.approx(10.0, abs=0.5)
    turned = Pose(pose.x, pose.y, pose.heading + math.radians(12))  # road 12 degrees right
    assert teacher.intended(track, turned, 1) == Command.RIGHT
    assert teacher.margin_deg(track, turned, 1, Command.FORWARD) == pytest.approx(2.0, abs=0.5)
    assert teacher.margin_deg(track, turned, 1, Command.LEFT) == pytest.approx(22.0, abs=0.5)
    assert teacher.step_judged(track, turned, 1, Command.FORWARD) == (Command.RIGHT, True)
    assert teacher.step_judged(track, turned, 1, Command.LEFT) == (Command.RIGHT, False)
    assert teacher.step_judged(track, None, 1, Command.LEFT) == (None, False)  # no step seen
    assert teacher.step_judged(track, turned, 1, None) == (Command.RIGHT, False)


def test_wrong_commands_at_the_configured_rate() -> None:
    track = builtin_track("training")
    pose = track.pose_on_stretch(1, fraction=0.3)
    rng = np.random.default_rng(0)
    always_wrong = Teacher(TeacherParams(noise=0.0, wrong_rate=1.0))
    assert all(always_wrong.decide(track, pose, 1, rng) != Command.FORWARD for _ in range(50))
    sometimes = Teacher(TeacherParams(noise=0.0, wrong_rate=0.1))
    wrong = sum(sometimes.decide(track, pose, 1, rng) != Command.FORWARD for _ in range(2000))
    assert 140 <= wrong <= 260


def test_teach_fills_library_and_cases_in_bounded_steps(training_world: World) -> None:
    config = SimConfig()
    result = teach(training_world, config, seed=5)
    assert result.vision_steps == 30
    assert len(result.library) == 30
    assert result.cases.counts == (15, 15, 15)
    assert len(result.cases) == 45
    assert result.cases.ready
    assert 45 <= result.training_steps <= config.teacher_max_steps
    cells = next(iter(result.cases.cells()))
    assert cells.shape == (24, 32, 960) and int(cells.sum()) <= 640 * 480


def test_teach_is_seeded(training_world: World) -> None:
    config = SimConfig(sensor_noise=False)
    a = teach(training_world, config, seed=9, samples=3, per_command=3, min_per_command=3)
    b = teach(training_world, config, seed=9, samples=3, per_command=3, min_per_command=3)
    c = teach(training_world, config, seed=10, samples=3, per_command=3, min_per_command=3)
    assert a.training_steps == b.training_steps
    assert np.array_equal(a.cases.labels, b.cases.labels)
    assert np.array_equal(a.library.histograms, b.library.histograms)
    assert [cells for cells, _ in a.cases.encoded()] == [cells for cells, _ in b.cases.encoded()]
    assert [cells for cells, _ in a.cases.encoded()] != [cells for cells, _ in c.cases.encoded()]


def _demonstration(
    world: World, params: TeacherParams | None = None, steps: int = 400
) -> tuple[Teacher, list[Command], list[float]]:
    """`steps` commands of a demonstration, with the rover's distance from the centreline after
    each step, measured before the operator could put an off-track rover back."""
    config = SimConfig()
    rover = rover_from_config(Pose(0, 0, 0), config, np.random.default_rng(1))
    teacher = Teacher(params if params is not None else config)
    track = world.track
    off_centre: list[float] = []

    def step(command: Command) -> None:
        rover.step(command)
        off_centre.append(track.nearest(rover.pose.x, rover.pose.y).distance)

    session = teacher.demonstrate(world, rover, Renderer(world, config), np.random.default_rng(2), steps,
                                  step=step)
    commands = [command for _frame, command in session]
    return teacher, commands, off_centre


def test_session_keeps_the_rover_on_the_felt(training_world: World) -> None:
    teacher, commands, off_centre = _demonstration(training_world)
    assert len(commands) == len(off_centre) == 400
    assert max(off_centre) <= training_world.track.half_width  # never off the felt, so never put back
    assert np.mean(off_centre) < 0.06
    # passes over a 5 m track at 5 cm a step: the rover was turned round at each end
    assert teacher.placements >= 3
    counts = [commands.count(c) for c in Command]
    assert counts[0] > counts[1] > 0 and counts[2] > 0


def test_the_on_felt_measure_sees_an_operator_who_drives_off(training_world: World) -> None:
    """The check above can fail: an operator who presses at random leaves the felt."""
    careless = TeacherParams(noise=0.0, wrong_rate=0.9)
    _teacher, _commands, off_centre = _demonstration(training_world, careless, steps=80)
    assert max(off_centre) > training_world.track.half_width


def test_too_few_steps_is_an_error(training_world: World) -> None:
    config = SimConfig()
    rover = rover_from_config(Pose(0, 0, 0), config, np.random.default_rng(1))
    session = Teacher(config).demonstrate(
        training_world, rover, Renderer(training_world, config), np.random.default_rng(2)
    )
    with pytest.raises(InputError, match=r"after 20 drive commands .* raise sim.teacher_max_steps"):
        collect_training_cases(TrainingCases(), session, max_steps=20)


def test_session_on_a_loop_starts_mid_stretch_and_follows_it() -> None:
    config = SimConfig(raster_m_per_px=0.01, floor_margin_m=1.0)
    world = World(builtin_track("testing"), config, seed=1)
    track = world.track
    rover = rover_from_config(Pose(0, 0, 0), config, np.random.default_rng(1))
    teacher = Teacher(config)
    session = teacher.demonstrate(
        world, rover, Renderer(world, config), np.random.default_rng(2), max_steps=150
    )
    next(session)
    start = track.pose_on_stretch(1)
    assert math.hypot(rover.pose.x - start.x, rover.pose.y - start.y) < 0.1
    for _ in session:
        assert track.on_track(rover.pose.x, rover.pose.y)
    assert teacher.placements == 1  # never picked up: it stayed on the felt round the corners
    assert track.progress(rover.pose.x, rover.pose.y) > track.stretch(2).s1


def test_operator_steers_by_road_the_camera_can_see() -> None:
    """The operator's target point lies inside the camera frame (the labels are learnable from it)."""
    from roverd.sim.render import CameraModel

    config = SimConfig()
    camera = CameraModel.from_config(config)
    track = builtin_track("training")
    rng = np.random.default_rng(3)
    teacher = Teacher(config)
    rover = rover_from_config(track.point_at(0.0), config, rng)
    teacher.place(track, rover, 0.15, 1, rng)
    seen = []
    for _ in range(400):
        pose = rover.pose
        command = teacher.decide(track, pose, 1, rng)
        target = track.point_at(track.progress(pose.x, pose.y, 1) + teacher.params.lookahead_m, 1)
        uv = camera.project(pose, target.x, target.y)
        seen.append(uv is not None and 0 <= uv[0] < camera.width and 0 <= uv[1] < camera.height)
        rover.step(command)
        pose = rover.pose
        if track.progress(pose.x, pose.y, 1) >= track.length - 0.5 or not track.on_track(pose.x, pose.y):
            teacher.place(track, rover, 0.15, 1, rng)
    assert np.mean(seen) > 0.85
    # a point 0.3 m ahead of the centre would be below the frame's bottom row
    assert camera.ground_distance(camera.height - 0.5) + config.camera_forward_m > 0.3  # type: ignore[operator]


def test_noise_free_operator_passes_every_corner_of_the_testing_loop() -> None:
    """The protocol and the step sizes let a driver that knows the pose pass all 24 corners."""
    import asyncio

    from roverd.sim.course import Course, drive_lap

    config = SimConfig()
    track = builtin_track("testing")
    course = Course(track)
    teacher = Teacher(config)
    rover = rover_from_config(track.point_at(0.0), config, np.random.default_rng(4))

    class PoseDriver:
        def __init__(self, direction: int) -> None:
            self.direction = direction

        def place(self, pose: Pose) -> Pose:
            rover.place(pose)
            return pose

        async def step(self) -> Pose:
            rover.step(teacher.intended(track, rover.pose, self.direction))
            return rover.pose

    passed = 0
    for lap in course.directions:
        driver = PoseDriver(track.direction_for(clockwise=lap == "cw"))
        passed += len(asyncio.run(drive_lap(course, lap, driver, max_decisions=3000)).passed)
    assert passed == course.corners_total


