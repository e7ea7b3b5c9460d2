"""The experiment runner: configurations, the table, and the Dask path on a LocalCluster."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from roverd.app.cli.command import main
from roverd.app.config import SimConfig, profile_defaults
from roverd.app.lab.experiment import (
    THESIS,
    ConfigurationResult,
    RunTask,
    SetResult,
    configuration,
    format_table,
    run_set,
)
from roverd.errors import InputError

LOOP = {
    "name": "diamond",
    "width_m": 0.457,
    "closed": True,
    "points": [[0.0, 0.0], [1.5, -0.4], [2.2, 0.9], [0.9, 1.6]],
}
# The Dask test is about the executor path, not the camera: a clean camera renders faster.
QUICK = profile_defaults("thesis").model_copy(
    update={
        "sim": SimConfig(
            auto_exposure=False, white_balance_drift=False, motion_blur=False, sensor_noise=False
        )
    }
)

pytestmark = pytest.mark.timeout(240)


def test_the_eight_thesis_configurations() -> None:
    assert [c.name for c in THESIS] == [
        "static32",
        "fixed2",
        "fixed3",
        "fixed5",
        "fixed10",
        "fixed10@300",
        "variable10@300",
        "backprop10",
    ]
    assert [c.generations for c in THESIS] == [200, 200, 200, 200, 200, 300, 300, 75]
    assert configuration("backprop10").weights == "backprop"
    assert configuration("fixed10@200") is configuration("fixed10")
    assert configuration("fixed10@300").thesis_success == pytest.approx(0.8167)
    custom = configuration("variable4@30")
    assert (custom.regions, custom.generations, custom.thesis_success) == ("variable4", 30, None)
    with pytest.raises(InputError, match="unknown configuration 'fixd10'"):
        configuration("fixd10")


def _set(k: int, passed: int, coverage: float) -> SetResult:
    return SetResult("fixed3", k, k, passed, 24, coverage, 0.5, 0.3, {"cw": [], "ccw": []}, 1.0)


def test_rows_sum_corners_and_take_coverage_from_the_best_set() -> None:
    row = ConfigurationResult(
        configuration("fixed3"), (_set(1, 19, 0.1), _set(2, 20, 0.08), _set(3, 20, 0.3))
    )
    assert row.corners_passed == 59 and row.corners_total == 72
    assert row.success == pytest.approx(59 / 72)
    data = row.to_dict()
    assert data["best_set"] == pytest.approx(20 / 24) and data["best_set_number"] == 2
    assert data["coverage"] == 0.08 and data["thesis_success"] == pytest.approx(0.7833)
    table = format_table([row])
    assert "| 3 fixed regions (`fixed3`) | thesis | 200 | 81.94 % (59/72) | 76.0-87.9 % | 78.33 % |" in table
    low, high = row.interval  # 95 % of the mean of 19/24, 20/24, 20/24 (t with 2 degrees of freedom)
    assert low == pytest.approx(0.8194 - 4.303 * 0.02406 / 3**0.5, abs=1e-3) and high > row.success


def test_rows_sum_the_coaching_figures_per_pass() -> None:
    """Per pass, summed over the sets; a figure some set did not measure (no floor) is left out."""
    first = replace(_set(1, 24, 0.1), interventions=(12, 10, 15), coaching_needed=(11, 7, 8),
                    coaching_noise=(1, 3, 7), coaching_floor=(20, 16, 12), floor_needed=(6, 3, 6),
                    floor_noise=(14, 13, 6), coaching_agreeing=(0, 0, 0), floor_agreeing=(0, 0, 0),
                    coaching_placements=(0, 1, 0), coaching_needed_close=(5, 2, 4))
    second = replace(first, set_number=2, interventions=(14, 10, 14), coaching_needed=(9, 6, 5),
                     coaching_noise=(5, 4, 9), coaching_placements=(2, 0, 0), coaching_needed_close=(4, 4, 1))
    row = ConfigurationResult(configuration("fixed3"), (first, second))
    passes = row.to_dict()["coaching_passes"]
    assert passes[0] == {"presses": 26, "needed": 20, "noise": 6, "agreeing": 0, "floor": 40,
                         "floor_needed": 12, "floor_noise": 28, "floor_agreeing": 0, "putbacks": 2,
                         "needed_close": 9}
    assert [p["needed"] for p in passes] == [20, 13, 13] and [p["putbacks"] for p in passes] == [2, 1, 0]
    assert "| `fixed3` | 2 | 3 | 29 | 13 | 16 | 0 | 24 | 12 | 12 | 0 | 0 | 5 |" in format_table([row])
    unmeasured = ConfigurationResult(configuration("fixed3"), (first, replace(second, coaching_floor=())))
    assert "floor" not in unmeasured.coaching_passes()[0]
    assert unmeasured.coaching_passes()[0]["needed"] == 20


def test_dask_local_cluster_runs_the_experiment_command(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    distributed = pytest.importorskip("distributed")
    track = tmp_path / "diamond.json"
    track.write_text(json.dumps(LOOP), encoding="utf-8")
    settings = tmp_path / "quick.toml"
    settings.write_text(
        "[sim]\nauto_exposure = false\nwhite_balance_drift = false\nmotion_blur = false\n"
        "sensor_noise = false\n",
        encoding="utf-8",
    )
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        code = main(
            [
                "experiment",
                "--config",
                "fixed2@2",
                "--sets",
                "2",
                "--json",
                "--track",
                str(track),
                "--settings",
                str(settings),
                "--scheduler",
                cluster.scheduler_address,
            ]
        )
        # the two runs were tasks of this cluster's scheduler, not of a local pool
        ran = {
            str(t[0])
            for t in cluster.scheduler.transition_log
            if str(t[0]).startswith("run_set-") and t[2] == "memory"
        }
        assert len(ran) == 2
    assert code == 0
    captured = capsys.readouterr()
    (obj,) = json.loads(captured.out)
    assert obj["config"] == "fixed2@2" and obj["generations"] == 2 and obj["sets"] == 2
    for key in ("success", "best_set", "coverage", "middle_third"):
        assert 0.0 <= obj[key] <= 1.0
    assert obj["thesis_success"] is None
    assert obj["corners_total"] == 16  # four corners, both ways, two sets
    assert "[1/2] fixed2@2 set" in captured.err and "[2/2] fixed2@2 set" in captured.err
    one, two = obj["per_set"]
    assert (one["set_number"], one["seed"], two["seed"]) == (1, 1, 2)
    assert one["best_fitness"] != two["best_fitness"]  # different teacher drives
    # Set 1 on the cluster equals set 1 run here: a run is a pure function of its task.
    here = run_set(RunTask(configuration("fixed2@2"), 1, 1, str(track), QUICK))
    assert (here.corners_passed, here.best_fitness, here.coverage, here.failed) == (
        one["corners_passed"],
        one["best_fitness"],
        one["coverage"],
        one["failed"],
    )
