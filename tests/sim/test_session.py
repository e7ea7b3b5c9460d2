"""A short seeded `roverd sim` run completes, writes its report, and repeats its numbers."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from roverd.app.cli import main
from roverd.app.config import RoverConfig
from roverd.sim.session import SessionSpec, run_session

# A small hexagonal loop (2.4 m x 1.8 m): test laps stay short.
LOOP = {
    "name": "hexloop",
    "width_m": 0.457,
    "closed": True,
    "points": [[0.0, 0.0], [1.2, -0.3], [2.4, 0.2], [2.6, 1.3], [1.4, 1.8], [0.2, 1.3]],
}

pytestmark = pytest.mark.timeout(240)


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
        "7",
        "--out",
        str(out),
        "--json",
    ]
    assert main(argv) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert "evolution starts" in captured.err and "test cw" in captured.err
    assert summary["corners_total"] == 12  # six corners, both ways
    assert 0 <= summary["corners_passed"] <= 12
    assert summary["success"] == pytest.approx(summary["corners_passed"] / 12)
    assert summary["regions"] == "fixed3" and summary["generations"] == 4
    assert 0 < summary["coverage"] <= 3 * 120 * 80 / (640 * 480)
    assert 0 <= summary["best_fitness"] <= 1
    assert summary["case_counts"] == [15, 15, 15] and summary["road_samples"] == 30
    assert 10 * 3 <= summary["evolution_started_at"] < 45 + summary["teacher_steps"]
    # The report: markdown, numbers, controller and three pictures.
    report = (out / "report.md").read_text(encoding="utf-8")
    assert f"{summary['corners_passed']} of 12 corners" in report
    for name in ("frame_regions.png", "fitness_curve.png", "track_map.png"):
        image = cv2.imread(str(out / name))
        assert image is not None and image.size > 0, name
        assert f"({name})" in report
    assert cv2.imread(str(out / "frame_regions.png")).shape == (480, 640, 3)
    full = json.loads((out / "result.json").read_text(encoding="utf-8"))
    assert len(full["fitness_curve"]) == 4
    assert set(full["paths"]) == {"cw", "ccw"}
    assert json.loads((out / "controller.json").read_text(encoding="utf-8"))["layout"] == "fixed3"

    # Same seed, same numbers: evolution inline this time (the command used a process pool).
    again = run_session(SessionSpec(regions="fixed3", generations=4, seed=7, track=str(loop_file))).to_dict(
        full=True
    )
    for key in ("seconds",):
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
    from roverd.core.evolve import Evolution, GAParams, fitness
    from roverd.core.regions import RegionLayout
    from roverd.sim.session import world_for
    from roverd.sim.teacher import teach
    from roverd.sim.track import builtin_track

    config = RoverConfig()
    result = teach(world_for(builtin_track("training"), config.sim), config.sim, seed=3)
    table = result.cases.table(result.library)
    for name in ("static32", "fixed3", "variable2"):
        evolution = Evolution(
            RegionLayout.parse(name), GAParams.from_config(config.evolution), table,
            np.random.default_rng(0),
        )
        evolution.run(3)
        controller = evolution.controller(result.library)
        outputs = np.array([controller.outputs(frame) for frame in result.cases.frames()])
        assert fitness(outputs, result.cases.labels) == pytest.approx(evolution.best[1], abs=1e-4)
