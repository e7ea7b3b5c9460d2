#!/usr/bin/env python3
"""Why the sharp corners fail: one training set's test-lap decisions there, and the cases it had.

Runs one training set (the daemon's runtime under virtual time, the roverd profile unless
the settings file names another) and records, without changing anything the rover or the
person does:
- every decision of the test laps: the pose, the net's outputs, the argmax, the command the
  decider drove, the noise-free rule's command at that pose;
- every case stored while teaching: its kind, label, the rule's command at its frame's pose,
  and how far the pose was from the nearest corner of the training track.
Then it prints, for each corner failed in the runtime, the decisions of its section from
1.2 m before the vertex, and the labels of the turn cases by distance to a training corner.

    PYTHONPATH=. .venv/bin/python scripts/sharp_corners.py [SETTINGS.toml] [--config static32]
        [--seed 1] [--track validation]
"""

from __future__ import annotations

import argparse
import collections
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from roverd.app.config import load_config
from roverd.app.lab import training_set as ts
from roverd.app.lab.experiment import configuration
from roverd.app.lab.rig import load_track
from roverd.app.lab.story_console import StoryConsole
from roverd.app.lab.virtual_time import VirtualTimeLoop, run
from roverd.app.learning.evolution_worker import InlineExecutor
from roverd.core import controller as controller_module
from roverd.core.commands import Command
from roverd.sim import person as person_module
from roverd.sim.course import Course
from roverd.sim.teacher import Teacher
from roverd.sim.track import Pose, Track

LETTER = {Command.FORWARD: "F", Command.LEFT: "L", Command.RIGHT: "R"}


class Trace:
    """What the hooks saw: the last captured pose, the test decisions, the stored cases."""

    def __init__(self) -> None:
        self.pose: Pose | None = None
        self.seq_pose: dict[int, Pose] = {}
        self.testing: tuple[Track, int] | None = None
        self.teaching_track: Track | None = None
        self.decisions: list[dict[str, Any]] = []
        self.cases: list[dict[str, Any]] = []


TRACE = Trace()


def install_hooks(teacher: Teacher) -> None:
    """Wrap the decider and the person's test lap to record; the behaviour stays the same."""
    choose = controller_module.Decider.choose

    def traced_choose(self: controller_module.Decider, outputs: npt.ArrayLike,
                      road_ahead: float | None = None) -> Command:
        out = np.asarray(outputs, dtype=np.float64)
        command = choose(self, outputs, road_ahead)
        if TRACE.testing is not None and TRACE.pose is not None:
            track, direction = TRACE.testing
            pose = TRACE.pose
            TRACE.decisions.append({
                "pose": pose, "direction": direction, "out": out.round(3).tolist(),
                "argmax": Command(int(np.argmax(out))), "driven": command,
                "rule": teacher.intended(track, pose, direction),
                "s": track.progress(pose.x, pose.y, direction), "road": road_ahead,
            })
        return command

    controller_module.Decider.choose = traced_choose  # type: ignore[method-assign]
    test_lap = person_module.Person.test_lap

    async def traced_lap(self: person_module.Person, course: Course, direction: str,
                         max_decisions: int, decision_s: float) -> Any:
        track = course.track
        TRACE.testing = (track, track.direction_for(clockwise=direction == "cw"))
        TRACE.decisions.append({"lap": direction})
        try:
            return await test_lap(self, course, direction, max_decisions, decision_s)  # type: ignore[arg-type]
        finally:
            TRACE.testing = None

    person_module.Person.test_lap = traced_lap  # type: ignore[assignment,method-assign]


def corner_distance(track: Track, pose: Pose) -> float:
    return min(math.hypot(pose.x - c.x, pose.y - c.y) for c in track.corners)


def run_set(settings: str | None, config_name: str, seed: int, track: str) -> dict[str, Any]:
    config = load_config(settings, default_profile="roverd")
    row = configuration(config_name)
    spec = ts.TrainingSetSpec(regions=row.regions, generations=row.generations, weights=row.weights,
                              seed=seed, track=track)
    config = config.model_copy(update={
        "evolution": config.evolution.model_copy(update={
            "regions": spec.regions, "weights": spec.weights, "seed": spec.seed,
            "generations": spec.generations}),
        "runtime": config.runtime.model_copy(update={"save_delay_s": ts.STORY_SAVE_DELAY_S}),
    })
    teacher = Teacher(config.sim)
    install_hooks(teacher)
    console = StoryConsole(lambda _line: None)
    story = ts._Story(spec, config, InlineExecutor(), console, None)
    heard = story._heard

    def heard_too(event: str, fields: dict[str, object]) -> None:
        heard(event, fields)
        audit = story.person.audit if story.person is not None else None
        if event == "case" and audit is not None and audit.teaching is not None:
            frame = int(str(fields.get("frame")))
            pose = TRACE.seq_pose.get(frame)
            taught, direction = audit.teaching
            if pose is not None:
                TRACE.cases.append({
                    "kind": str(fields.get("kind")), "label": str(fields.get("command")),
                    "rule": LETTER[teacher.intended(taught, pose, direction)],
                    "corner_m": corner_distance(taught, pose),
                })

    story._heard = heard_too  # type: ignore[method-assign]
    story.log._on_event = heard_too
    real_run = story.run

    async def run_with_camera(state_dir: Path) -> Any:
        return await real_run(state_dir)

    # the camera exists once the rig is built: hook it from the person's first look
    original_rig = ts.Rig

    class HookedRig(original_rig):  # type: ignore[misc,valid-type]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)

            def framed(seq: int, pose: Pose) -> None:
                TRACE.pose = pose
                TRACE.seq_pose[seq] = pose
                if len(TRACE.seq_pose) > 512:
                    del TRACE.seq_pose[next(iter(TRACE.seq_pose))]

            self.camera.on_capture.append(framed)

    ts.Rig = HookedRig  # type: ignore[misc]
    with tempfile.TemporaryDirectory(prefix="roverd-sharp-") as state_dir:
        result = run(run_with_camera(Path(state_dir)), VirtualTimeLoop())
    console.flush()
    out = result.to_dict()
    out["controller_json"] = result.controller_json
    return out


def print_failures(result: dict[str, Any], track_name: str) -> None:
    track = load_track(track_name)
    course = Course(track)
    lap = None
    per_lap: dict[str, list[dict[str, Any]]] = collections.defaultdict(list)
    for d in TRACE.decisions:
        if "lap" in d:
            lap = d["lap"]
        elif lap is not None:
            per_lap[lap].append(d)
    for record in result["laps"]:
        direction = record["direction"]
        steps = per_lap[direction]
        agree = sum(d["driven"] == d["rule"] for d in steps)
        print(f"test {direction}: passed {len(record['passed'])}, failed "
              f"{[(f['corner'], f['reason']) for f in record['failed']]}; {len(steps)} decisions, "
              f"{agree} as the rule")
        for failed in record["failed"]:
            corner = course.corner(failed["corner"])
            near = [d for d in steps if math.hypot(d["pose"].x - corner.x, d["pose"].y - corner.y) < 1.2]
            print(f"  corner {corner.number} ({corner.turn_deg:.0f} deg), {failed['reason']}: "
                  f"{len(near)} decisions within 1.2 m of the vertex")
            turns = [d for d in near if d["rule"] != Command.FORWARD]
            net_f = sum(d["argmax"] == Command.FORWARD for d in turns)
            forced = sum(d["argmax"] != Command.FORWARD and d["driven"] == Command.FORWARD for d in turns)
            print(f"    where the rule turns ({len(turns)}): driven as the rule "
                  f"{sum(d['driven'] == d['rule'] for d in turns)}, the net's own forward {net_f}, "
                  f"a reversal's forced forward {forced}, the other turn "
                  f"{sum(d['driven'] not in (d['rule'], Command.FORWARD) for d in turns)}")
            for d in near[-40:]:
                pose = d["pose"]
                dist = math.hypot(pose.x - corner.x, pose.y - corner.y)
                off = course.distance_to_centreline(pose.x, pose.y)
                road = "-" if d["road"] is None else f"{d['road']:.2f}"
                print(f"    {dist:4.2f} m from vertex, off centre {off:4.2f} m, heading "
                      f"{math.degrees(pose.heading):6.1f}, road ahead {road}: rule "
                      f"{LETTER[d['rule']]} argmax {LETTER[d['argmax']]} driven "
                      f"{LETTER[d['driven']]} out F/L/R {d['out']}")


def print_cases() -> None:
    bins = [(0.0, 0.3), (0.3, 0.6), (0.6, 1.0), (1.0, 9.0)]
    print("cases stored while teaching (all, including those replaced later):")
    for kind in sorted({c["kind"] for c in TRACE.cases}):
        for lo, hi in bins:
            chosen = [c for c in TRACE.cases if c["kind"] == kind and lo <= c["corner_m"] < hi]
            labels = collections.Counter(c["label"] for c in chosen)
            agree = collections.Counter(c["label"] for c in chosen if c["label"] == c["rule"])
            rules = collections.Counter(c["rule"] for c in chosen)
            print(f"  {kind:13s} {lo:.1f}-{hi:.1f} m from a corner: {len(chosen)} cases, labels "
                  f"{dict(sorted(labels.items()))}, the rule says {dict(sorted(rules.items()))}, "
                  f"agreeing {dict(sorted(agree.items()))}")


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("settings", nargs="?", default=None)
    parser.add_argument("--config", default="static32")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--track", default="validation")
    parser.add_argument("--save", help="write the test laps' controller (JSON) to this file")
    args = parser.parse_args()
    result = run_set(args.settings, args.config, args.seed, args.track)
    if args.save:
        Path(args.save).write_text(result["controller_json"], encoding="utf-8")
    print(f"{args.config} seed {args.seed} on {args.track}: {result['corners_passed']} of "
          f"{result['corners_total']} corners; {result['presses']} presses; generations "
          f"{result['generations']}; cases {result['case_counts']}; fitness "
          f"{result['best_fitness']:.3f}; labels agreeing {result['label_agreement']}")
    print_failures(result, args.track)
    print_cases()


if __name__ == "__main__":
    main()
