"""The coaching floor: the same person coaching a rover that drives the noise-free rule."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from roverd.app.config import RoverConfig, parse_config
from roverd.app.lab.coaching_floor import PoseTaggingRenderer, RuleController
from roverd.app.lab.rig import step_cap, world_for
from roverd.app.lab.training_set import TrainingSetSpec, coaching_floor
from roverd.app.lab.virtual_time import VirtualTimeLoop, run
from roverd.core.commands import COMMANDS
from roverd.core.controller import Controller
from roverd.core.net import n_weights
from roverd.core.regions import RegionLayout
from roverd.core.vision import RoadLibrary
from roverd.errors import InputError
from roverd.sim.person import CoachedPass
from roverd.sim.render import Renderer
from roverd.sim.rover import RoverParams
from roverd.sim.teacher import Teacher
from roverd.sim.track import Pose, builtin_track

# the person who watches every step (the rover does not ask for help): the floor these pin
WATCHING: dict[str, dict[str, object]] = {"learning": {"ask_for_help": False}}


def base_controller() -> Controller:
    library = RoadLibrary()
    library.add_patch(np.full((50, 50, 3), (200, 150, 70), np.uint8))
    return Controller(RegionLayout.parse("fixed1"), np.array([0, 0]), np.zeros(n_weights(1)), library, 0.5)


def floor_passes(config: RoverConfig, tmp_path: Path, laps: int = 1) -> tuple[CoachedPass, ...]:
    track = builtin_track("training")
    cap = step_cap(track.length, [c.turn_deg for c in track.corners], RoverParams.from_config(config.sim))
    spec = TrainingSetSpec(seed=4)
    return run(coaching_floor(spec, config, base_controller(), laps, cap, tmp_path), VirtualTimeLoop())


def test_a_person_without_noise_presses_a_rover_driving_the_rule_only_for_its_lag(tmp_path: Path) -> None:
    """With the misjudgement and the wrong buttons off, the person's judgement is the rule: a
    rover that steps the rule (decided at its frames' poses, through the daemon's parts) gets
    no noise press and no needed one. It is still pressed now and then, where the person
    looks after a step began and before the next decision (the rule there differs from the
    right step it saw begin): those presses agree with the rule, and so did the step."""
    quiet = parse_config({"sim": {"teacher_noise_deg": 0.0, "teacher_wrong_rate": 0.0}, **WATCHING},
                         profile="roverd")
    (coached,) = floor_passes(quiet, tmp_path)
    assert coached.finished and coached.steps > 50 and coached.placements == 0
    assert coached.rule.differed == 0 and coached.rule.noise == 0
    assert coached.rule.needed == 0, coached.rule
    assert coached.rule.agreeing == coached.presses > 0


def test_the_floor_of_the_person_is_its_own_noise(tmp_path: Path) -> None:
    """The default person, same seed, same passes: it presses the rule-driving rover, mostly
    off the rule (noise) or for its lag (agreeing); needed only where its own off-rule press
    drove the rover off the rule first; repeatable."""
    config = parse_config(WATCHING, profile="roverd")
    first = floor_passes(config, tmp_path / "a", laps=2)
    again = floor_passes(config, tmp_path / "b", laps=2)
    assert [p.presses for p in first] == [p.presses for p in again]
    assert all(p.finished for p in first)
    presses = sum(p.presses for p in first)
    assert presses > 0
    noise, needed = sum(p.rule.noise for p in first), sum(p.rule.needed for p in first)
    agreeing = sum(p.rule.agreeing for p in first)
    assert noise + needed + agreeing == presses
    assert noise > needed and agreeing > needed
    assert needed <= sum(p.rule.noise for p in first)  # each follows a noise press of its own


def test_the_tagging_renderer_knows_the_pose_of_each_image_it_rendered() -> None:
    world = world_for(builtin_track("training"), RoverConfig().sim)
    tagger = PoseTaggingRenderer(Renderer(world))
    rng = np.random.default_rng(1)
    poses = [world.track.point_at(s) for s in (0.2, 0.6, 1.0)]
    images = [tagger.render(pose, rng) for pose in poses]
    assert [tagger.pose_of(image) for image in images] == poses
    with pytest.raises(InputError, match="did not render"):
        tagger.pose_of(images[0].copy())


def test_the_rule_controller_decides_what_the_rule_says_at_the_frame_s_pose() -> None:
    """Turned off the heading to either side, the rule says turn back; the controller's
    decision (argmax of its outputs, as the daemon's decider reads them) is the rule's."""
    world = world_for(builtin_track("training"), RoverConfig().sim)
    tagger = PoseTaggingRenderer(Renderer(world))
    teacher = Teacher()
    track = world.track
    controller = RuleController(
        base_controller(), lambda image: teacher.intended(track, tagger.pose_of(image), 1))
    rng = np.random.default_rng(2)
    seen = set()
    for s in np.linspace(0.2, track.length - 0.5, 9):
        on = track.point_at(float(s))
        for turn in (-0.5, 0.0, 0.5):
            pose = Pose(on.x, on.y, on.heading + turn)
            image = tagger.render(pose, rng)
            assert controller.decide(image) == teacher.intended(track, pose, 1)
            seen.add(teacher.intended(track, pose, 1))
    assert seen == set(COMMANDS)
