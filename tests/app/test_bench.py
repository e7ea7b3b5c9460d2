"""`roverd bench`: the sections run and report figures (no timing is judged here)."""

from __future__ import annotations

import json

import pytest

from roverd.app.cli import main
from roverd.app.commands.bench_cmd import sections


def test_bench_vision_reports_every_layout_as_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--only", "vision", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["vision"]) == {"static32", "fixed10", "variable10"}
    for row in result["vision"].values():
        assert row["as_written_ms"] > 0 and row["roverd_ms"] > 0
        assert row["speedup"] == pytest.approx(row["as_written_ms"] / row["roverd_ms"])
        assert row["max_abs_diff"] < 2e-3  # the fast path is exact, on the bench's frames too


def test_bench_lists_the_budget_sections() -> None:
    names = [name for name, _ in sections()]
    assert names == ["vision", "generation", "render", "loop_lag", "memory", "memory_sim"]
