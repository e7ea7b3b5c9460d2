"""`roverd bench`: the sections run and report figures (no timing is judged here)."""

from __future__ import annotations

import json
import re

import pytest

from roverd.app.cli.bench_cmd import sections
from roverd.app.cli.command import main


def test_bench_vision_reports_every_layout_as_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--only", "vision", "--json"]) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)  # stdout is the JSON alone; the progress is on stderr
    started, ended = captured.err.splitlines()
    assert started == "bench: vision (1 of 1) ..."
    done = re.fullmatch(r"bench: vision done in (\d+\.\d) s", ended)
    assert done is not None and float(done.group(1)) >= 0
    assert set(result["vision"]) == {"static32", "fixed10", "variable10"}
    for row in result["vision"].values():
        assert row["as_written_ms"] > 0 and row["roverd_ms"] > 0
        assert row["speedup"] == pytest.approx(row["as_written_ms"] / row["roverd_ms"])
        assert row["max_abs_diff"] < 1e-6  # the fast path is exact, on the bench's frames too


def test_every_budget_has_a_section_and_every_section_prints() -> None:
    from roverd.app.cli.bench_cmd import PRINTERS

    names = [name for name, _ in sections()]
    # the brief's budgets: memory (real adapters), deciding (vision), loop lag, learning time
    assert {"memory", "vision", "loop_lag", "loop_lag_sim", "learning"} <= set(names)
    assert len(names) == len(set(names))
    assert set(names) <= set(PRINTERS)


def test_bench_learning_times_the_roverd_profile_against_the_thesis(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["bench", "--only", "learning", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)["learning"]
    assert result["cases"] > result["thesis_cases"] == 45
    assert result["table_cases"] == 2 * result["cases"]  # mirrored
    assert result["learning_s"] > 0 and result["thesis_whole_evolution_s"] > 0
    assert result["ratio_to_thesis"] == pytest.approx(
        result["learning_s"] / result["thesis_whole_evolution_s"]
    )


def test_bench_history_compares_a_long_history_with_a_short_one_in_one_process(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["bench", "--only", "history"]) == 0
    assert "ratio" in capsys.readouterr().out
    from roverd.bench.evolution import bench_history

    result = bench_history(chunks=2, generation=50_000, population=20)
    assert result["generation"] == 50_000 and result["generations_timed"] == 20
    rates = result["long_generations_per_s"], result["short_generations_per_s"]
    assert result["ratio"] == pytest.approx(rates[0] / rates[1])


def test_bench_case_saves_counts_the_journal_against_the_whole_rewrite_in_one_run() -> None:
    from roverd.bench.saves import bench_case_saves, printable

    result = bench_case_saves(hours=0.05)
    assert result["cases_stored"] == 360
    assert result["whole_rewrite_saves"] == 180  # a save every save_delay_s (1 s), as before
    assert result["journal_saves"] == 18  # every case_save_interval_s (10 s)
    # the whole 7 MB store at every save, against what changed (a case of about 43 kB a save,
    # and the first save's compaction)
    assert result["whole_rewrite_mb_per_hour"] > 20 * result["journal_every_save_delay_mb_per_hour"]
    assert result["journal_mb_per_hour"] < result["journal_every_save_delay_mb_per_hour"]
    assert len(printable(result)) == 2


def test_bench_decide_times_the_confidence_beside_the_outputs(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--only", "decide", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)["decide"]
    for name in ("fixed10", "static32"):
        row = result[name]
        assert row["outputs_ms"] > 0 and row["margin_novelty_ms"] > 0 and row["all_signals_ms"] > 0
        assert row["decided_ms"] > 0
        assert 1 <= row["distinct_voter_boxes"] <= result["voters"] * (32 if name == "static32" else 10)
    assert main(["bench", "--only", "decide"]) == 0
    assert "distinct boxes" in capsys.readouterr().out


def test_bench_snapshot_deltas_sends_each_new_case_as_a_delta() -> None:
    from roverd.bench.saves import bench_snapshot_deltas

    result = bench_snapshot_deltas(new_cases=3)
    # the first job carries the whole snapshot, each new case's job a delta of about one case
    assert result["whole_snapshots_sent"] == 1 and result["deltas_sent"] == 3
    assert result["delta_kb_per_new_case"] < result["whole_snapshot_kb"] / 50
