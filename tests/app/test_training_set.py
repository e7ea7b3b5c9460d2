"""A short seeded `roverd sim` run completes, writes its report, and repeats its numbers."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from waiting import PATIENCE

from roverd.app.cli.command import main
from roverd.app.config import RoverConfig, parse_config, profile_defaults
from roverd.app.lab.agreement import demonstration
from roverd.app.lab.charts import FitnessChart
from roverd.app.lab.pictures import RegionPicture
from roverd.app.lab.story_console import SWAP_SUMMARY_S
from roverd.app.lab.training_set import TrainingSetResult, TrainingSetSpec, run_training_set
from roverd.errors import RoverError

# A small hexagonal loop (2.4 m x 1.8 m): test laps stay short.
LOOP = {
    "name": "hexloop",
    "width_m": 0.457,
    "closed": True,
    "points": [[0.0, 0.0], [1.2, -0.3], [2.4, 0.2], [2.6, 1.3], [1.4, 1.8], [0.2, 1.3]],
}

# a hang guard, stretched like every wait (tests/waiting.py): each test here is a whole training
# set, CPU-bound, and a loaded machine took the coaching one past 240 s
pytestmark = pytest.mark.timeout(150 * PATIENCE)


@pytest.fixture(scope="module")
def loop_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("tracks") / "hexloop.json"
    path.write_text(json.dumps(LOOP), encoding="utf-8")
    return path


def test_short_sim_run_writes_its_report_and_same_seed_gives_same_numbers(
    loop_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "report"
    argv = [
        "sim",
        "--track",
        str(loop_file),
        "--regions",
        "fixed3",
        "--generations",
        "4",
        "--seed",
        "8",
        "--profile",
        "thesis",
        "--out",
        str(out),
        "--json",
    ]
    assert main(argv) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert "evolution starts" in captured.err and "test cw" in captured.err
    # the console keeps the order of events: evolution starts before its first hot swap
    lines = captured.err.splitlines()
    starts = next(i for i, line in enumerate(lines) if "evolution starts" in line)
    swaps = [i for i, line in enumerate(lines) if "hot swap" in line]
    assert swaps and starts < swaps[0], lines
    assert captured.err.count("lower is better") == 1
    # hot swaps summed up: a line a simulated minute at most, and one before each other line
    assert len(swaps) <= summary["virtual_seconds"] / SWAP_SUMMARY_S + len(lines) - len(swaps)
    assert summary["corners_total"] == 12  # six corners, both ways
    # pinned (virtual time makes the story reproducible): 4 generations barely evolve a
    # controller, so 5 of 12 corners (seed 8: under the thesis profile's whole steps seed 7
    # passed none, too weak a pin); the count is the laps' own corners, the share of 12
    assert summary["corners_passed"] == 5
    assert sum(len(lap["passed"]) for lap in summary["laps"]) == 5
    assert summary["success"] == pytest.approx(5 / 12)
    # the daemon's schedule: a budget of 4 generations more for every new case, chunks landing
    # at the modeled rate while the person drives
    assert summary["regions"] == "fixed3" and summary["generations"] >= 4
    assert summary["chunks_sent"] >= summary["generations"] / 10
    assert 0 < summary["coverage"] <= 3 * 120 * 80 / (640 * 480)
    assert 0 <= summary["best_fitness"] <= 1
    assert summary["case_counts"] == [15, 15, 15] and summary["road_samples"] == 30
    assert summary["profile"] == "thesis" and summary["interventions"] == []
    assert summary["presses"] == summary["teacher_steps"]  # no coaching in the thesis
    assert 10 * 3 <= summary["evolution_started_at"] < 45 + summary["teacher_steps"]
    # The report: markdown, numbers, controller and three pictures.
    report = (out / "report.md").read_text(encoding="utf-8")
    assert f"{summary['corners_passed']} of 12 corners" in report
    for name in ("frame_regions.png", "fitness_curve.png", "track_map.png"):
        image = cv2.imread(str(out / name))
        assert image is not None and image.size > 0, name
        assert f"({name})" in report
    drawn = cv2.imread(str(out / "frame_regions.png"))
    # the frame on top, the legend of its three regions below
    assert drawn is not None and drawn.shape == (*RegionPicture(tuple(summary["boxes"])).size[::-1], 3)
    assert drawn.shape[0] > 480 and drawn.shape[1] == 640
    full = json.loads((out / "result.json").read_text(encoding="utf-8"))
    # the whole run's curve: every generation (no thinning in a short run)
    assert len(full["fitness_curve"]) == summary["generations"]
    assert full["fitness_generations"] == list(range(1, summary["generations"] + 1))
    assert set(full["paths"]) == {"cw", "ccw"}
    assert json.loads((out / "controller.json").read_text(encoding="utf-8"))["layout"] == "fixed3"

    # Same seed, same numbers: evolution inline this time (the command used a process pool).
    again = run_training_set(
        TrainingSetSpec(regions="fixed3", generations=4, seed=8, track=str(loop_file)),
        profile_defaults("thesis"),
    ).to_dict(full=True)
    for key in ("seconds", "learning_seconds", "floor_seconds"):  # wall time: a seed does not fix it
        again.pop(key)
        full.pop(key)
    assert again == full


def test_bad_track_file_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**LOOP, "width_m": -1}), encoding="utf-8")
    assert main(["sim", "--track", str(bad), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "width_m" in err
    assert not (tmp_path / "r").exists()


def test_controller_sees_what_evolution_saw() -> None:
    """The driving controller's outputs on the training frames give the fitness evolution reported."""
    from roverd.app.lab.rig import world_for
    from roverd.core.cases import TrainingCases
    from roverd.core.evolve import Evolution, fitness
    from roverd.core.regions import RegionLayout
    from roverd.sim.render import Renderer
    from roverd.sim.teacher import teach
    from roverd.sim.track import builtin_track

    config = RoverConfig()
    world = world_for(builtin_track("training"), config.sim)
    result = teach(world, config.sim, seed=3)
    frames, labels = [], []
    cases = TrainingCases(spec=result.library.spec)
    renderer = Renderer(world, config.sim)
    rng = np.random.default_rng(3)
    for i, s in enumerate(np.linspace(0.3, world.track.length - 0.5, 12)):
        frame = renderer.render_clean(world.track.point_at(float(s)))
        frames.append(frame)
        labels.append(i % 3)
        cases.add(frame, i % 3)
    for mirror in (False, True):
        table = cases.table(result.library, mirror=mirror)
        for name in ("static32", "fixed3", "variable2"):
            evolution = Evolution(
                RegionLayout.parse(name), config.evolution.ga_params(), table, rng
            )
            evolution.run(3)
            controller = evolution.controller(result.library)
            shown = frames + ([np.ascontiguousarray(f[:, ::-1]) for f in frames] if mirror else [])
            outputs = np.array([controller.outputs(frame) for frame in shown])
            assert fitness(outputs, table.labels) == pytest.approx(evolution.best[1], abs=1e-4)


def test_roverd_profile_coaches_on_the_training_track_and_counts_the_presses(loop_file: Path) -> None:
    """Coaching passes follow the first controller: presses and steps are counted, coached
    cases reach evolution (which runs on through the passes, as in the daemon), and the test
    laps stay unaided."""
    # (the person watches every step: the rover does not ask; test_a_rover_that_asks... below)
    config = parse_config({"learning": {"coaching_laps": 2, "ask_for_help": False},
                           "evolution": {"population": 20},
                           "sim": {"evolution_generations_per_s": 10.0}}, profile="roverd")
    spec = TrainingSetSpec(regions="fixed3", generations=4, seed=7, track=str(loop_file))
    result = run_training_set(spec, config)
    assert result.profile == "roverd"
    assert len(result.interventions) == 2 and all(n > 0 for n in result.interventions)
    assert len(result.looks_off_rule) == 2 and len(result.coaching_placements) == 2
    looked = zip(result.looks_off_rule, result.coaching_looks, strict=True)
    assert all(0 <= off <= looks for off, looks in looked)
    # every press is sorted once; the floor was measured over as many passes
    assert [n + o + a for n, o, a in zip(result.coaching_needed, result.coaching_noise,
                                         result.coaching_agreeing, strict=True)] == list(result.interventions)
    assert len(result.coaching_floor) == 2 and all(f > 0 for f in result.coaching_floor)
    floors = zip(result.floor_needed, result.floor_noise, result.floor_agreeing, strict=True)
    assert [n + o + a for n, o, a in floors] == list(result.coaching_floor)
    passes = result.to_dict()["coaching_passes"]
    assert [p["presses"] for p in passes] == list(result.interventions)
    assert [p["floor"] for p in passes] == list(result.coaching_floor)
    assert [p["putbacks"] for p in passes] == list(result.coaching_placements)
    assert [len(p["needed_at_m"]) for p in passes] == list(result.coaching_needed)
    # pinned as the reduced set below is: the demonstration exactly, on every CPU (the person
    # before any learned controller drives), and the first pass, which follows the first
    # controller (12 presses on x86-64 and on aarch64); the second follows what evolution made
    # of the first pass's cases, which another CPU's float32 last bits make another run (9 on
    # x86-64, 13 on aarch64 under scripts/arm64-run): 9 +- 5
    assert demonstration(result.to_dict()) == {
        "road_samples": 30, "case_counts": [25, 25, 25], "teacher_steps": 397, "demonstration_presses": 120,
        "demonstration_taps": 67, "hands": "touch", "evolution_started_at": 47}
    assert result.interventions[0] == 12 and abs(result.interventions[1] - 9) <= 5, result.interventions
    assert result.coaching_steps > sum(result.interventions)  # most steps the rover drove itself
    assert 0 < result.corrections_kept <= result.coaching_steps
    assert result.mean_reaction_s > 0.3  # a person's reaction times were drawn
    # the teaching took 5.3 minutes of the story's 9.5 simulated ones (the rest: test laps;
    # 5.275 on x86-64): a pass lasts as long as its controller takes to drive it, so +- 0.5
    assert result.teaching_minutes == pytest.approx(5.275, abs=0.5)
    assert result.teaching_minutes * 60 < result.virtual_seconds
    again = run_training_set(spec, config)
    wall = {"seconds": 0, "learning_seconds": 0, "floor_seconds": 0}
    assert again.to_dict(full=True) | wall == result.to_dict(full=True) | wall


def test_one_roverd_training_set_with_the_person_passes_its_pinned_corners(loop_file: Path) -> None:
    """A learning result, pinned: the roverd profile, seed 1, the person model (reaction times
    of 0.55 s on average), fixed10 with a first budget of 300 and 10 generations per case
    (the per-case schedule), on the daemon's Runtime. Reduced so it runs in well under a
    minute: one coaching pass, the hexagonal loop as the test track, and a constant modeled
    evolution rate of 10 generations a second (1/14 of the 142 a second the shipped Pi 4 cost
    model gives fixed10 on a full library, 1/33 of its 333 on a first one of 30 cases), too
    slow to keep up with a case a step, so the owed generations reach their cap of 300 and
    the oldest are dropped. With the person's default hands (one thumb, taps) and the rule
    that a press keeps its command it passes 12 of 12 corners (with the hands alone, before
    that rule and schedule, 11 of 12). The full sets, `roverd sim` seeds 1-3, are in
    docs/simulator.md.

    On one machine the story is bit-reproducible (virtual time). scripts/arm64-run runs this
    test on aarch64 (Debian 12's CPython 3.11, cortex-a72, the rover's wheels), where the
    floor raster, OpenCV's HSV on saturation ties and the evolution's float32 last bits round
    differently (roverd.app.lab.agreement) and the genetic algorithm turns that into another
    run of the same story. So the pin is in two parts:

    - exact, on every CPU: the demonstration (`agreement.DEMONSTRATION`: road samples, cases
      per command, the person's steps, presses and taps, when evolution started), one
      coaching pass, and the outcome, 12 of 12 corners: measured the same on x86-64 and on
      aarch64;
    - within a stated tolerance, what the evolution's own run decides: the presses of the
      coaching pass 15 +- 3, the best fitness 0.40 +- 0.05 (Algorithm 2, lower is better; a
      first generation scores about 0.9) and the teaching time 3.5 +- 0.1 simulated minutes
      (the coaching pass lasts as long as the controller takes to drive it). Measured on
      x86-64: 15, 0.396 and 3.43; on aarch64 inside all three (scripts/arm64-run); with a
      floor raster made the same on both CPUs (tried, not kept) the two gave 16 and 16,
      0.381 and 0.417, 3.47 and 3.52: the spread the tolerances allow for."""
    config = parse_config({"learning": {"coaching_laps": 1, "ask_for_help": False},
                           "sim": {"evolution_generations_per_s": 10.0}}, profile="roverd")
    spec = TrainingSetSpec(regions="fixed10", generations=300, seed=1, track=str(loop_file))
    result = run_training_set(spec, config)
    record = result.to_dict()
    assert result.profile == "roverd" and result.reaction_s == pytest.approx(0.55)
    assert demonstration(record) == {
        "road_samples": 30, "case_counts": [25, 25, 25], "teacher_steps": 296, "demonstration_presses": 111,
        "demonstration_taps": 64, "hands": "touch", "evolution_started_at": 45}
    assert len(result.interventions) == 1
    assert result.corners_passed == 12, [lap.failed for lap in result.laps]
    learned = {key: record[key] for key in ("interventions", "best_fitness", "teaching_minutes")}
    assert abs(learned["interventions"][0] - 15) <= 3, learned
    assert learned["best_fitness"] == pytest.approx(0.40, abs=0.05), learned
    assert learned["teaching_minutes"] == pytest.approx(3.5, abs=0.1), learned
    # the report's curve is the whole run (the daemon's history, thinned), where the
    # evolution state keeps only its last 1,000 generations
    chart = FitnessChart.of(result)
    assert result.generations > 1000 and chart.whole and chart.x_range[0] == 1
    assert len(result.fitness_curve) == len(result.fitness_generations) >= 1000
    assert result.case_changes and all(1 < g <= result.generations for g in result.case_changes)


def test_a_rover_that_asks_is_coached_by_a_person_who_looks_when_asked(loop_file: Path) -> None:
    """The same reduced coaching with `[learning] ask_for_help` on and against it off: the rover
    asks, every question is answered (a press stores an `asked` case on the frame asked
    about, "go on" an approval), the needed ones are counted, and the person, who glances
    only every `[sim] person_watch_every_s` and when asked, looks at the rover for part of each
    pass, where the one who watches every step looks all of it. (Whether the asking person
    looks for less time in all depends on how often the rover asks and how long it then
    stands: docs/experiment.md, "Asking for help".)"""
    def coached(ask: bool) -> TrainingSetResult:
        config = parse_config({"learning": {"coaching_laps": 2, "ask_for_help": ask,
                                            "ask_signal": "margin", "ask_threshold": 0.3},
                               "evolution": {"population": 20},
                               "sim": {"evolution_generations_per_s": 10.0}}, profile="roverd")
        spec = TrainingSetSpec(regions="fixed3", generations=4, seed=7, track=str(loop_file))
        return run_training_set(spec, config, floor=False)

    asked, watched = coached(True), coached(False)
    questions = asked.help_requests
    assert questions["asked"] > 0 and questions["answered"] == questions["asked"]
    assert 0 <= questions["needed"] <= questions["asked"] and questions["go_on"] <= questions["answered"]
    assert watched.help_requests == {"asked": 0, "answered": 0, "go_on": 0, "needed": 0}
    pressed = questions["answered"] - questions["go_on"]
    stored = asked.label_agreement.get("asked", (0, 0))[1]
    assert 0 < stored <= pressed if pressed else stored == 0  # a press answer stores an asked case
    summary = asked.to_dict()
    assert summary["help_requests"] == questions
    assert [p["asked"] for p in summary["coaching_passes"]] == list(asked.questions_asked)
    assert summary["person_look_s"] == pytest.approx(sum(asked.coaching_look_s), abs=0.01)
    passes = zip(asked.coaching_look_s, asked.coaching_s, strict=True)
    assert all(0 < look < length for look, length in passes)
    assert watched.coaching_look_s == watched.coaching_s and all(s > 0 for s in watched.coaching_s)
    assert asked.corners_total == watched.corners_total  # the test laps are driven (unaided)


def test_a_person_who_answers_with_a_hold_holds_its_judgement_until_it_differs(loop_file: Path) -> None:
    """`[sim] person_answer = "hold"` against "tap", the same reduced coaching of a rover that
    asks: the tapping person's coaching presses are all taps; the holding one holds some of
    its answers (a short turn is still tapped), each held step a correction case of the
    command held, and it looks at the rover while it holds."""
    def coached(answer: str) -> TrainingSetResult:
        config = parse_config({"learning": {"coaching_laps": 2, "ask_for_help": True,
                                            "ask_signal": "margin", "ask_threshold": 0.3},
                               "evolution": {"population": 20},
                               "sim": {"evolution_generations_per_s": 10.0, "person_answer": answer}},
                              profile="roverd")
        spec = TrainingSetSpec(regions="fixed3", generations=4, seed=7, track=str(loop_file))
        return run_training_set(spec, config, floor=False)

    tapped, held = coached("tap"), coached("hold")
    assert sum(tapped.coaching_taps) == sum(tapped.interventions) > 0
    assert sum(held.coaching_taps) < sum(held.interventions)
    corrections = held.label_agreement.get("correction", (0, 0))[1]
    assert corrections > tapped.label_agreement.get("correction", (0, 0))[1]
    assert held.help_requests["answered"] == held.help_requests["asked"] > 0
    assert all(0 < look < length for look, length in zip(held.coaching_look_s, held.coaching_s, strict=True))
    with pytest.raises(RoverError):
        parse_config({"sim": {"person_answer": "nod"}})


def test_a_step_by_step_person_taps_every_step_and_labels_the_scene_it_judged(loop_file: Path) -> None:
    """The thesis profile taught by a person who waits for the rover to stand, looks and taps
    one step (`[sim] person_pace = "step_by_step"`), against the default person, same seed:
    every demonstration press is a tap, and the labels agree with the noise-free rule at
    their frame more often (the frame stored is the standing scene the person judged, not
    one its reaction time has moved past)."""
    def demonstrated(pace: str) -> tuple[int, int, float]:
        config = parse_config({"sim": {"person_pace": pace, "evolution_generations_per_s": 10.0},
                               "cases": {"per_command": 6, "min_per_command": 6}}, profile="thesis")
        spec = TrainingSetSpec(regions="fixed3", generations=4, seed=3, track=str(loop_file))
        result = run_training_set(spec, config)
        agreeing, labels = result.label_agreement["demonstration"]
        return result.demonstration_presses, result.demonstration_taps, agreeing / labels

    presses, taps, agreement = demonstrated("step_by_step")
    _, default_taps, default_agreement = demonstrated("taps_and_holds")
    assert presses == taps > default_taps
    assert agreement > default_agreement + 0.05, (agreement, default_agreement)
