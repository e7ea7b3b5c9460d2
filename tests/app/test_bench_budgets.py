"""`roverd bench` marks every figure against its budget (a field beside it in --json, a line in
the text, OVER BUDGET when over), and the coaching hour's writes are scaled to an hour as
an hour would write them, and say so loudly when the run made no hot swaps."""

from __future__ import annotations

import json
from typing import Any

import pytest

from roverd.app.cli.bench_cmd import PRINTERS
from roverd.app.cli.command import main
from roverd.app.logs import format_event
from roverd.app.state.case_journal import JOURNAL_MIN_BYTES, JOURNAL_RATIO
from roverd.bench.budgets import BUDGETS, MEMORY_MB, WRITES_MB_PER_HOUR, mark
from roverd.bench.coaching_hour import hour_of_writes


def hour_result(total: float, world: float, writes: float, swaps: float) -> dict[str, Any]:
    return {"rss_total_peak_mb": total, "sim_world_mb": world, "rss_total_less_world_mb": total - world,
            "writes_mb_per_hour": writes, "hot_swaps": swaps, "swaps_per_hour": swaps * 40}


def test_a_figure_over_its_budget_is_marked_over_and_one_within_within() -> None:
    over = hour_result(MEMORY_MB + 40, 20, WRITES_MB_PER_HOUR + 1, 12)
    lines = mark("memory_coaching_hour", over)
    assert over["rss_total_less_world_mb_budget"] == {"budget": MEMORY_MB, "unit": "MB",
                                                      "verdict": "OVER BUDGET", "within": False}
    assert over["writes_mb_per_hour_budget"]["within"] is False
    assert len(lines) == 2 and all(line.startswith("  OVER BUDGET: ") for line in lines)
    assert "270 MB, budget 250 MB" in lines[0] and "290 MB with it" in lines[0]
    assert "of which the simulated world 20 MB" in lines[0] and "12 hot swaps" in lines[1]

    within = hour_result(MEMORY_MB + 10, 20, WRITES_MB_PER_HOUR - 1, 12)  # over only with the world
    lines = mark("memory_coaching_hour", within)
    assert within["rss_total_less_world_mb_budget"]["within"] is True
    assert within["writes_mb_per_hour_budget"]["verdict"] == "within"
    assert all(line.startswith("  within: ") for line in lines)


def test_writes_of_a_run_without_hot_swaps_are_unproven_not_within() -> None:
    result = hour_result(200, 20, 10, 0)
    lines = mark("memory_coaching_hour", result)
    assert result["writes_mb_per_hour_budget"]["within"] is None
    assert result["writes_mb_per_hour_budget"]["verdict"] == "UNPROVEN"
    assert lines[1].startswith("  UNPROVEN: ") and "0 hot swaps in the run" in lines[1]


def test_every_budget_names_a_figure_its_section_reports() -> None:
    from roverd.app.cli.bench_cmd import sections

    names = {name for name, _ in sections()}
    assert set(BUDGETS) <= names
    assert {"memory", "memory_training_hold", "memory_coaching_hour", "vision", "loop_lag"} <= set(BUDGETS)
    assert not mark("render", {"sim_render_ms": 3.0})  # a section without a budget gets no mark


def test_bench_vision_marks_each_ten_region_row_in_json_and_text(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--only", "vision", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["vision"]
    for name in ("fixed10", "variable10"):
        budget = rows[name]["roverd_ms_budget"]
        assert budget["budget"] == 1.0 and budget["unit"] == "ms"
        assert budget["within"] is (rows[name]["roverd_ms"] <= 1.0)
    assert "roverd_ms_budget" not in rows["static32"]  # 32 regions: no budget
    assert main(["bench", "--only", "vision"]) == 0
    text = capsys.readouterr().out
    assert text.count("deciding a frame, 10 ") == 2
    assert all(line.startswith(("  within: ", "  OVER BUDGET: ")) for line in text.splitlines()
               if "deciding a frame" in line)


def saved(file: str, size: int, appended: bool = False) -> str:
    fields: dict[str, object] = {"file": file, "bytes": size}
    return format_event("state_saved", {**fields, "appended": True} if appended else fields)


def test_an_hour_of_writes_scales_the_coaching_counts_the_stop_once_and_compacts_at_its_rate() -> None:
    base = 10_000_000
    during = [saved("cases.journal", 500_000, True), saved("controller.json", 3_000),
              saved("cases.journal", 500_000, True), saved("lineage.npz", 40_000),
              saved("cases.base", base), format_event("controller_swapped", {"generation": 10})]
    after = [saved("cases.journal", 100_000, True), saved("controller.json", 3_000)]
    hour = hour_of_writes(during, after, 60.0, base)
    assert hour["state_bytes_per_hour_cases.journal"] == 60 * 1_000_000 + 100_000
    assert hour["state_saves_per_hour_controller.json"] == 61  # 60 an hour, the stop's once
    assert hour["state_bytes_per_hour_lineage.npz"] == 60 * 40_000
    # the run's compaction is not scaled: the hour compacts once per bound of journal grown
    bound = max(JOURNAL_MIN_BYTES, JOURNAL_RATIO * base)
    compactions = hour["state_bytes_per_hour_cases.journal"] / bound
    assert hour["state_saves_per_hour_cases.base"] == round(compactions, 1)
    assert hour["state_bytes_per_hour_cases.base"] == round(compactions * base)
    files = sum(value for key, value in hour.items() if key.startswith("state_bytes_per_hour_"))
    assert hour["state_bytes_per_hour"] == pytest.approx(files)
    logged = sum(len(line) for line in during) * 60 + sum(len(line) for line in after)
    assert hour["log_bytes_per_hour"] == logged
    assert hour["writes_mb_per_hour"] == pytest.approx((logged + files) / 1e6)


def test_the_coaching_hour_says_loudly_when_it_made_no_hot_swaps_or_left_autonomous(
    capsys: pytest.CaptureFixture[str],
) -> None:
    hour = hour_of_writes([saved("cases.journal", 1000, True)], [], 60.0, 5_000_000)
    result = {"seconds": 60.0, "journal_at_start_mb": 10.0, "rss_idle_total_mb": 120.0, "rss_peak_mb": 140.0,
              "worker_rss_peak_mb": 90.0, "rss_total_peak_mb": 230.0, "sim_world_mb": 28.0,
              "sim_world_build_peak_mb": 300.0, "rss_total_less_world_mb": 202.0, "corrections_stored": 0.0,
              "approvals_stored": 0.0, "hot_swaps": 0.0, "swaps_per_hour": 0.0,
              "autonomous_left": "autonomy stopped, nobody watching", **hour}
    PRINTERS["memory_coaching_hour"](result)
    out = capsys.readouterr().out
    assert "NO HOT SWAPS in this run" in out and "AUTONOMOUS ENDED EARLY" in out
    assert "of which the simulated world 28 MB: 202 MB without it" in out
    PRINTERS["memory_coaching_hour"]({**result, "hot_swaps": 3.0, "autonomous_left": ""})
    out = capsys.readouterr().out
    assert "NO HOT SWAPS" not in out and "EARLY" not in out and "3 hot swaps in the run" in out


def test_deciding_with_its_confidence_is_judged_by_the_decision_budget() -> None:
    row = {"outputs_ms": 0.7, "decided_ms": 0.8, "margin_novelty_ms": 0.75, "all_signals_ms": 6.2}
    result: dict[str, Any] = {"fixed10": row}
    lines = mark("decide", result)
    verdicts = [result["fixed10"][f"{key}_budget"]["verdict"]
                for key in ("outputs_ms", "decided_ms", "margin_novelty_ms", "all_signals_ms")]
    assert verdicts == ["within", "within", "within", "OVER BUDGET"] and len(lines) == 4
    assert lines[3].startswith("  OVER BUDGET: ") and "6.20 ms, budget 1 ms" in lines[3]


def test_a_timing_judged_on_a_loaded_machine_says_so_and_a_quiet_one_does_not() -> None:
    def judged(load: float) -> tuple[str, dict[str, Any]]:
        result: dict[str, Any] = {"loop_lag_max_ms": 25.0}
        (line,) = mark("loop_lag", result, load={"load_1min": load, "cores": 2.0})
        return line, result["loop_lag_max_ms_budget"]

    line, field = judged(6.9)
    assert line.endswith("(measured on a loaded machine: load average 6.9 on 2 cores; judge a quiet run)")
    assert field["machine_load"] == {"load_1min": 6.9, "cores": 2.0} and field["within"] is False
    line, _ = judged(0.5)
    assert "loaded" not in line and line.startswith("  OVER BUDGET: ")
    memory: dict[str, Any] = {"rss_total_peak_mb": 200.0}
    (line,) = mark("memory", memory, load={"load_1min": 9.0, "cores": 2.0})
    assert "loaded" not in line and "machine_load" not in memory["rss_total_peak_mb_budget"]  # not a timing
