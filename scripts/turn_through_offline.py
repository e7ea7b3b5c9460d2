#!/usr/bin/env python3
"""Saved controllers driven offline round a loop with the decider's rules switched: corners per rule.

Each controller (a JSON file `scripts/sharp_corners.py --save` wrote) drives both directions of
the track under the test protocol (the same renderer, rover and judge as the runtime, offline,
seeded) once per decider variant; prints the corners passed and failed per variant, and the
road ahead (the bottom-centre patch's road probability) at the net's forward decisions
straight after a turn, where the rule says turn and where it says forward too.

    PYTHONPATH=. .venv/bin/python scripts/turn_through_offline.py C1.json [C2.json ...]
        [--track validation] [--threshold 0.1 0.2]
"""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

import numpy as np

from roverd.app.config import load_config
from roverd.app.lab.rig import load_track, step_cap, world_for
from roverd.core.commands import Command
from roverd.core.controller import Controller
from roverd.sim.course import Course, drive_lap
from roverd.sim.render import Renderer
from roverd.sim.rover import rover_from_config
from roverd.sim.teacher import Teacher
from roverd.sim.track import Pose


def drive(controller: Controller, track_name: str, threshold: float, steps: int,
          seed: int, stats: dict[str, list[float]] | None = None) -> list[str]:
    """Both laps; returns the failures as "corner direction reason"."""
    sim = load_config(None, default_profile="roverd").sim
    track = load_track(track_name)
    course = Course(track)
    teacher = Teacher(sim)
    renderer = Renderer(world_for(track, sim), sim)
    rng = np.random.default_rng(seed)
    rover = rover_from_config(track.point_at(0.0), sim, np.random.default_rng(seed + 1))
    decider = controller.decider(0.0, True, 4, threshold, steps)
    failures: list[str] = []

    class Driver:
        def __init__(self, direction: int) -> None:
            self.direction = direction

        def place(self, pose: Pose) -> Pose:
            rover.place(pose)
            renderer.reset()
            decider.reset()
            return pose

        async def step(self) -> Pose:
            pose = rover.pose
            frame = renderer.render(pose, rng, yaw_rate=rover.yaw_rate)
            outputs = controller.outputs(frame)
            ahead = controller.road_ahead(frame)
            previous = decider.previous
            command = decider.choose(outputs, ahead)
            if stats is not None and previous is not None and previous != Command.FORWARD:
                rule = teacher.intended(track, pose, self.direction)
                if Command(int(np.argmax(outputs))) == Command.FORWARD:
                    key = "rule F" if rule == Command.FORWARD else "rule turns"
                    stats.setdefault(key, []).append(ahead)
            rover.step(command)
            return rover.pose

    cap = step_cap(track.length, (c.turn_deg for c in course.corners), rover.params)
    for lap_direction in course.directions:
        driver = Driver(track.direction_for(clockwise=lap_direction == "cw"))
        decider.reset()
        lap = asyncio.run(drive_lap(course, lap_direction, driver, max_decisions=cap))
        failures += [f"{f.corner}{lap_direction} {f.reason}" for f in lap.failed]
    return failures


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("controllers", nargs="+")
    parser.add_argument("--track", default="validation")
    parser.add_argument("--threshold", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3])
    parser.add_argument("--steps", type=int, default=12)
    parser.add_argument("--seed", type=int, default=11)
    args = parser.parse_args()
    for path in args.controllers:
        controller = Controller.from_json(Path(path).read_text(encoding="utf-8"), path)
        for threshold in args.threshold:
            stats: dict[str, list[float]] = {}
            failures = drive(controller, args.track, threshold, args.steps, args.seed, stats)
            where = {k: np.percentile(v, [10, 50, 90]).round(3).tolist() for k, v in stats.items()}
            print(f"{Path(path).stem} threshold {threshold}: {len(failures)} failed {failures}; "
                  f"road ahead at the net's forward after a turn (10/50/90 %): {where}", flush=True)


if __name__ == "__main__":
    main()
