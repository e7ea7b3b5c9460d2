"""Skid-steer kinematics of a Rover 5 with slip noise: continuous wheel commands and thesis-style steps."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from roverd.core.commands import Command
from roverd.errors import InputError
from roverd.sim.settings import SimConfig
from roverd.sim.track import Pose, wrap_angle

# Integration step of `step()`: short enough that a turn step's arc is smooth (8 sub-steps).
SUBSTEP_S = 0.02


@dataclass(frozen=True, slots=True)
class RoverParams:
    """Physical constants of the chassis and of its step-wise drive commands."""

    max_speed_mps: float = 0.25
    track_gauge_m: float = 0.19
    skid_factor: float = 1.5
    slip_distance: float = 0.02
    slip_heading: float = math.radians(2.0)
    slip_turn: float = 0.05
    forward_step_m: float = 0.05
    turn_step: float = math.radians(7.5)
    step_s: float = 0.3
    turn_step_s: float = 0.15

    @classmethod
    def from_config(cls, config: SimConfig) -> RoverParams:
        return cls(
            max_speed_mps=config.max_speed_mps,
            track_gauge_m=config.track_gauge_m,
            skid_factor=config.skid_factor,
            slip_distance=config.slip_distance,
            slip_heading=math.radians(config.slip_heading_deg),
            slip_turn=config.slip_turn,
            forward_step_m=config.forward_step_m,
            turn_step=math.radians(config.turn_step_deg),
            step_s=config.step_s,
            turn_step_s=config.turn_step_s,
        )

    @property
    def effective_gauge(self) -> float:
        """Track separation seen by the yaw rate: skid-steer tracks turn less than they roll."""
        return self.track_gauge_m * self.skid_factor

    def duration(self, command: Command) -> float:
        """How long the motors run for one step of `command`: step_s forward, turn_step_s turning."""
        return self.step_s if command == Command.FORWARD else self.turn_step_s

    def wheels_for(self, command: Command) -> tuple[float, float]:
        """Wheel commands (left, right) in -255..255 that make one step of `command` in its duration."""
        scale = 255.0 / self.max_speed_mps
        if command == Command.FORWARD:
            v = self.forward_step_m / self.step_s * scale
            return (v, v)
        track = self.turn_step / self.turn_step_s * self.effective_gauge / 2.0 * scale
        return (-track, track) if command == Command.LEFT else (track, -track)


class SimRover:
    """The simulated chassis: a pose moved by wheel commands, with seeded slip noise.

    Slip is a random walk whose variance grows with the distance driven and the angle
    turned, so the same manoeuvre has the same spread whatever `dt` it is integrated with.
    """

    def __init__(self, pose: Pose, params: RoverParams, rng: np.random.Generator) -> None:
        self.params = params
        self.rng = rng
        self._pose = pose
        self.speed = 0.0
        self.yaw_rate = 0.0
        self.odometer = 0.0
        self.steps = 0

    @property
    def pose(self) -> Pose:
        return self._pose

    def place(self, pose: Pose) -> None:
        """Pick the rover up and put it down at `pose`, standing still."""
        self._pose = pose
        self.speed = 0.0
        self.yaw_rate = 0.0

    def apply(self, left: float, right: float, dt: float) -> None:
        """Drive the tracks at `left`, `right` (-255..255, full speed at 255) for `dt` seconds."""
        if not (-255.0 <= left <= 255.0 and -255.0 <= right <= 255.0):
            raise InputError(f"wheel commands must be in -255..255 (got left={left}, right={right})")
        if dt < 0 or not math.isfinite(dt):
            raise InputError(f"dt must be a finite time >= 0 s (got {dt})")
        p = self.params
        v_left = left / 255.0 * p.max_speed_mps
        v_right = right / 255.0 * p.max_speed_mps
        self.speed = (v_left + v_right) / 2.0
        self.yaw_rate = (v_right - v_left) / p.effective_gauge
        if dt == 0:
            return
        ds = self.speed * dt
        dtheta = self.yaw_rate * dt
        noise = self.rng.standard_normal(3)
        ds_true = ds + p.slip_distance * math.sqrt(abs(ds)) * noise[0]
        dtheta_true = (
            dtheta
            + p.slip_heading * math.sqrt(abs(ds)) * noise[1]
            + p.slip_turn * math.sqrt(abs(dtheta)) * noise[2]
        )
        mid = self._pose.heading + dtheta_true / 2.0
        self._pose = Pose(
            self._pose.x + ds_true * math.cos(mid),
            self._pose.y + ds_true * math.sin(mid),
            wrap_angle(self._pose.heading + dtheta_true),
        )
        self.odometer += abs(ds_true)

    def step(self, command: Command) -> None:
        """Execute one drive command as the thesis robot did: a burst of the motors, then stop.

        `speed` and `yaw_rate` keep the step's rates: the next frame is grabbed as the
        chassis comes to rest, which is what blurs it.
        """
        left, right = self.params.wheels_for(Command(command))
        remaining = self.params.duration(Command(command))
        while remaining > 1e-12:
            dt = min(SUBSTEP_S, remaining)
            self.apply(left, right, dt)
            remaining -= dt
        self.steps += 1


def rover_from_config(pose: Pose, config: SimConfig, rng: np.random.Generator) -> SimRover:
    """A SimRover with the chassis constants of `config`."""
    return SimRover(pose, RoverParams.from_config(config), rng)
