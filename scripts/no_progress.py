#!/usr/bin/env python3
"""Why test-lap corners fail for "no progress": one training set's controller, its decisions.

Runs one training set (the daemon's runtime under virtual time, `--settings FILE` under the
thesis profile unless the file names another), prints its test laps' failures, then replays
its final controller on the testing loop offline (the same renderer and rover, the protocol's
judge) with every decision logged: commands against the noise-free rule's, left-right
reversals, decisions and metres per put-down. Last, the noise-free rule drives the training
track and the testing loop while the controller decides on every frame: how often it agrees,
per command of the rule (docs/experiment.md, "A person who taps a step at a time").

    .venv/bin/python scripts/no_progress.py SETTINGS.toml [--config static32] [--seed 1]
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import itertools
from typing import Any

import numpy as np

from roverd.app.config import load_config
from roverd.app.lab.experiment import configuration
from roverd.app.lab.rig import load_track, step_cap, world_for
from roverd.app.lab.training_set import TrainingSetSpec, run_training_set
from roverd.core.commands import Command
from roverd.core.controller import Controller
from roverd.sim.course import Course, drive_lap
from roverd.sim.render import Renderer
from roverd.sim.rover import rover_from_config
from roverd.sim.settings import SimConfig
from roverd.sim.teacher import Teacher
from roverd.sim.track import Pose


def replay(controller: Controller, sim: SimConfig) -> None:
    """The controller drives the testing loop's two laps offline; what it decided, and where."""
    track = load_track("testing")
    course = Course(track)
    teacher = Teacher(sim)
    renderer = Renderer(world_for(track, sim), sim)
    rng = np.random.default_rng(11)
    rover = rover_from_config(track.point_at(0.0), sim, np.random.default_rng(12))
    log: list[tuple[str, Any, Any, Pose]] = []  # ("place", None, None, pose) or ("step", decided, rule, pose)

    class Driver:
        def __init__(self, direction: int) -> None:
            self.direction = direction

        def place(self, pose: Pose) -> Pose:
            rover.place(pose)
            renderer.reset()
            log.append(("place", None, None, pose))
            return pose

        async def step(self) -> Pose:
            pose = rover.pose
            command = controller.decide(renderer.render(pose, rng))
            log.append(("step", command, teacher.intended(track, pose, self.direction), pose))
            rover.step(command)
            return rover.pose

    cap = step_cap(track.length, (c.turn_deg for c in course.corners), rover.params)
    for lap_direction in course.directions:
        log.clear()
        driver = Driver(track.direction_for(clockwise=lap_direction == "cw"))
        lap = asyncio.run(drive_lap(course, lap_direction, driver, max_decisions=cap))
        steps = [e for e in log if e[0] == "step"]
        agree = sum(e[1] == e[2] for e in steps)
        turns = {Command.LEFT, Command.RIGHT}
        reversals = sum(1 for a, b in itertools.pairwise(steps) if {a[1], b[1]} == turns)
        segments: list[list[Any]] = []
        for e in log:
            if e[0] == "place":
                segments.append([])
            elif segments:
                segments[-1].append(e)
        moved = [round(float(np.hypot(s[-1][3].x - s[0][3].x, s[-1][3].y - s[0][3].y)), 2)
                 for s in segments if s]
        firsts = collections.Counter(f"{s[0][1].name}/{s[0][2].name}" for s in segments if s)
        confusion = collections.Counter(f"{e[2].name[0]}->{e[1].name[0]}" for e in steps)
        print(f"offline {lap_direction}: passed {len(lap.passed)}; failed "
              f"{dict(collections.Counter(f.reason for f in lap.failed))}; {len(steps)} decisions, "
              f"{agree} as the rule; left-right reversals {reversals}; first decision after a "
              f"put-down (controller/rule) {dict(firsts)}")
        print(f"  per put-down: decisions {[len(s) for s in segments if s]}, metres {moved}")
        print(f"  rule->controller {dict(sorted(confusion.items()))}")


def rule_drives(controller: Controller, sim: SimConfig, name: str) -> None:
    """The noise-free rule drives `name` both ways; the controller's decision on each frame."""
    track = load_track(name)
    teacher = Teacher(sim)
    renderer = Renderer(world_for(track, sim), sim)
    rng = np.random.default_rng(11)
    rover = rover_from_config(track.point_at(0.0), sim, np.random.default_rng(13))
    counts: collections.Counter[tuple[str, str]] = collections.Counter()
    for direction in (1, -1):
        s0 = 0.0 if track.closed else 0.05 * track.length
        start_s = s0 if direction == 1 else track.length - s0
        rover.place(teacher.placement(track, start_s, direction, np.random.default_rng(14)))
        renderer.reset()
        start = rover.odometer
        for _ in range(2000):
            pose = rover.pose
            s = track.progress(pose.x, pose.y, direction)
            if (rover.odometer - start >= track.length) if track.closed else s >= track.length - 0.3:
                break
            rule = teacher.intended(track, pose, direction)
            counts[rule.name[0], controller.decide(renderer.render(pose, rng)).name[0]] += 1
            rover.step(rule)
    total = sum(counts.values())
    right = sum(n for (a, b), n in counts.items() if a == b)
    per = {r: (counts[r, r], sum(n for (a, _b), n in counts.items() if a == r)) for r in "FLR"}
    print(f"the rule drives {name}: the controller agrees on {right} of {total} frames "
          f"({100 * right / max(total, 1):.0f} %); (agreeing, frames) per rule command {per}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("settings")
    parser.add_argument("--config", default="static32")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    config = load_config(args.settings, default_profile="thesis")
    row = configuration(args.config)
    controllers: list[Controller] = []
    spec = TrainingSetSpec(regions=row.regions, generations=row.generations, weights=row.weights,
                           seed=args.seed)
    result = run_training_set(spec, config,
                              on_controller=controllers.append, floor=False).to_dict()
    print(f"in the runtime: {result['corners_passed']} of {result['corners_total']} corners; "
          f"{result['presses']} presses; labels agreeing {result['label_agreement']}")
    for lap in result["laps"]:
        reasons = dict(collections.Counter(f["reason"] for f in lap["failed"]))
        print(f"  {lap['direction']}: passed {lap['passed']}; {reasons}; {lap['decisions']} decisions")
    replay(controllers[-1], config.sim)
    for name in ("training", "testing"):
        rule_drives(controllers[-1], config.sim, name)


if __name__ == "__main__":
    main()
