"""Skid-steer kinematics: exact without slip, dt-independent spread with slip, thesis-style steps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roverd.app.config import SimConfig, parse_config
from roverd.core.commands import Command
from roverd.errors import ConfigError, InputError
from roverd.sim.rover import RoverParams, SimRover, rover_from_config
from roverd.sim.track import Pose

EXACT = RoverParams(slip_distance=0.0, slip_heading=0.0, slip_turn=0.0)


def exact_rover(heading: float = 0.3) -> SimRover:
    return SimRover(Pose(1.0, 2.0, heading), EXACT, np.random.default_rng(0))


def test_straight_line_without_slip() -> None:
    rover = exact_rover()
    for _ in range(100):
        rover.apply(255, 255, 0.01)
    assert rover.speed == pytest.approx(0.25)
    assert rover.yaw_rate == 0.0
    assert rover.pose.x == pytest.approx(1.0 + 0.25 * math.cos(0.3))
    assert rover.pose.y == pytest.approx(2.0 + 0.25 * math.sin(0.3))
    assert rover.pose.heading == pytest.approx(0.3)
    assert rover.odometer == pytest.approx(0.25)


def test_spin_on_the_spot_without_slip() -> None:
    rover = exact_rover()
    rover.apply(-127.5, 127.5, 0.5)
    expected_rate = 2 * 0.125 / (0.19 * 1.5)
    assert rover.yaw_rate == pytest.approx(expected_rate)
    assert rover.pose.heading == pytest.approx(0.3 + 0.5 * expected_rate)
    assert (rover.pose.x, rover.pose.y) == pytest.approx((1.0, 2.0))


def test_arc_radius_of_one_track_stopped() -> None:
    rover = exact_rover(heading=0.0)
    for _ in range(1000):
        rover.apply(0, 200, 0.001)
    # pivoting about the stopped track: centre moves on a circle of radius gauge_eff / 2
    radius = EXACT.effective_gauge / 2
    dtheta = rover.pose.heading
    assert rover.pose.x - 1.0 == pytest.approx(radius * math.sin(dtheta), rel=1e-4)
    assert rover.pose.y - 2.0 == pytest.approx(radius * (1 - math.cos(dtheta)), rel=1e-3)


@pytest.mark.parametrize(
    ("command", "turn", "moves", "seconds"),
    [(Command.FORWARD, 0.0, 0.05, 0.3), (Command.LEFT, 7.5, 0.0, 0.15), (Command.RIGHT, -7.5, 0.0, 0.15)],
)
def test_one_step_per_command(command: Command, turn: float, moves: float, seconds: float) -> None:
    rover = exact_rover()
    rover.step(command)
    assert rover.steps == 1
    assert math.degrees(rover.pose.heading - 0.3) == pytest.approx(turn)
    assert math.hypot(rover.pose.x - 1.0, rover.pose.y - 2.0) == pytest.approx(moves)
    # the step's rate is kept for the frame grabbed as it ends (motion blur)
    assert rover.yaw_rate == pytest.approx(math.radians(turn) / seconds)


def test_step_wheels_within_range() -> None:
    for command in Command:
        left, right = EXACT.wheels_for(command)
        assert -255 <= left <= 255 and -255 <= right <= 255


def test_slip_spread_does_not_depend_on_dt() -> None:
    params = RoverParams()

    def spread(dt: float) -> tuple[float, float]:
        rng = np.random.default_rng(42)
        xs, hs = [], []
        for _ in range(300):
            rover = SimRover(Pose(0.0, 0.0, 0.0), params, rng)
            for _ in range(round(2.0 / dt)):
                rover.apply(255, 255, dt)
            xs.append(rover.pose.x)
            hs.append(rover.pose.heading)
        return float(np.std(xs)), float(np.std(hs))

    fine, coarse = spread(0.01), spread(0.25)
    # 0.5 m driven: sigma = 0.02 * sqrt(0.5) m and 2 deg * sqrt(0.5) of heading
    assert fine[0] == pytest.approx(0.02 * math.sqrt(0.5), rel=0.15)
    assert fine[1] == pytest.approx(math.radians(2.0) * math.sqrt(0.5), rel=0.15)
    assert coarse[0] == pytest.approx(fine[0], rel=0.2)
    assert coarse[1] == pytest.approx(fine[1], rel=0.2)


def test_seeded_and_placed() -> None:
    config = SimConfig()
    a = rover_from_config(Pose(0, 0, 0), config, np.random.default_rng(3))
    b = rover_from_config(Pose(0, 0, 0), config, np.random.default_rng(3))
    for command in (Command.FORWARD, Command.LEFT, Command.FORWARD, Command.RIGHT):
        a.step(command)
        b.step(command)
    assert a.pose == b.pose
    a.place(Pose(5.0, 5.0, 1.0))
    assert a.pose == Pose(5.0, 5.0, 1.0) and a.speed == 0.0 and a.yaw_rate == 0.0


def test_bad_wheel_commands() -> None:
    rover = exact_rover()
    with pytest.raises(InputError, match=r"-255\.\.255"):
        rover.apply(256, 0, 0.1)
    with pytest.raises(InputError, match="dt"):
        rover.apply(0, 0, -1.0)


def test_config_rejects_steps_faster_than_the_motors() -> None:
    with pytest.raises(ConfigError, match=r"sim.*forward_step_m needs a track speed"):
        parse_config({"sim": {"forward_step_m": 0.5, "step_s": 0.3}})
    with pytest.raises(ConfigError, match="turn_step_deg"):
        parse_config({"sim": {"turn_step_deg": 170.0}})
