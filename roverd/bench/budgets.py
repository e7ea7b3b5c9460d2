"""The budgets `roverd bench` judges its figures by: each judged figure gets a field beside it
saying its budget and whether it is within, and a line in the text output, loud when over."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

MEMORY_MB = 250.0
"""Daemon and evolution worker together (every process the daemon starts), full libraries."""
DECIDE_MS = 1.0
"""A decision's cost per frame (Algorithm 1, roverd's method) with 10 regions."""
LOOP_STALL_MS = 20.0
"""The longest the event loop may stall."""
WRITES_MB_PER_HOUR = 100.0
"""Everything an hour of coaching writes to the SD card (the log and every state file)."""

WITHIN, OVER, UNPROVEN = "within", "OVER BUDGET", "UNPROVEN"


@dataclass(frozen=True)
class Budget:
    """A figure of a section's result (`figure`: its key, `row.key` in a row of rows) and its
    budget. `what` says what the figure is, with `{key}` taking other fields of the result.
    `proof`: a field that must be above 0 for the figure to prove anything (else UNPROVEN,
    `unproven` saying why)."""

    figure: str
    limit: float
    unit: str
    what: str
    proof: str = ""
    unproven: str = ""


_WORLD = ("daemon and worker together, less the simulated world ({rss_total_peak_mb:.0f} MB with it, of "
          "which the simulated world {sim_world_mb:.0f} MB)")
_SWAPLESS = ("0 hot swaps in the run: this figure says nothing of what saving swapped-in controllers "
             "and the lineage writes")

BUDGETS: dict[str, tuple[Budget, ...]] = {
    "vision": (
        Budget("fixed10.roverd_ms", DECIDE_MS, "ms", "deciding a frame, 10 fixed regions"),
        Budget("variable10.roverd_ms", DECIDE_MS, "ms", "deciding a frame, 10 variable regions"),
    ),
    "decide": (
        Budget("fixed10.outputs_ms", DECIDE_MS, "ms", "deciding a frame, fixed10, the outputs alone"),
        Budget("fixed10.decided_ms", DECIDE_MS, "ms", "a decision as the daemon makes it"),
        Budget("fixed10.margin_novelty_ms", DECIDE_MS, "ms", "the outputs with their margin and novelty"),
        Budget("fixed10.all_signals_ms", DECIDE_MS, "ms", "the same with the best few's vote too"),
    ),
    "loop_lag": (
        Budget("loop_lag_max_ms", LOOP_STALL_MS, "ms", "event loop stall while evolving (the worker's start "
                                                       "included)"),
    ),
    "loop_lag_sim": (
        Budget("evolving_max_ms", LOOP_STALL_MS, "ms", "roverd run --sim's loop stall while evolving"),
        Budget("flooded_max_ms", LOOP_STALL_MS, "ms", "the same under five clients at their rate limit"),
    ),
    "memory": (
        Budget("rss_total_peak_mb", MEMORY_MB, "MB", "daemon and worker together, real adapters"),
    ),
    "memory_sim": (Budget("rss_total_less_world_mb", MEMORY_MB, "MB", _WORLD),),
    "memory_training_hold": (Budget("rss_total_less_world_mb", MEMORY_MB, "MB", _WORLD),),
    "memory_coaching_hour": (
        Budget("rss_total_less_world_mb", MEMORY_MB, "MB", _WORLD),
        Budget("writes_mb_per_hour", WRITES_MB_PER_HOUR, "MB",
               "an hour of coaching writes, the log and every state file ({hot_swaps:.0f} hot swaps in "
               "the run, {swaps_per_hour:,.0f} an hour)", proof="hot_swaps", unproven=_SWAPLESS),
    ),
    "case_saves": (
        Budget("journal_mb_per_hour", WRITES_MB_PER_HOUR, "MB", "an hour of coaching's case saves alone"),
    ),
}


def machine_load() -> dict[str, float]:
    """The machine's load average over the last minute and its cores, as a section ends: a
    timing measured while other jobs held the cores is the machine's figure as much as ours."""
    return {"load_1min": round(os.getloadavg()[0], 2), "cores": float(os.cpu_count() or 1)}


def _loaded(load: dict[str, float] | None) -> str:
    """A note for a timing judged on a loaded machine ("" on a quiet one: load under its cores)."""
    if load is None or load["load_1min"] < load["cores"]:
        return ""
    return (f" (measured on a loaded machine: load average {load['load_1min']:.1f} on {load['cores']:.0f} "
            "cores; judge a quiet run)")


def _place(result: dict[str, Any], figure: str) -> tuple[dict[str, Any], str] | None:
    """The dict that holds `figure` (`row.key`: in the row), and its key there."""
    *rows, key = figure.split(".")
    holder: Any = result
    for row in rows:
        holder = holder.get(row) if isinstance(holder, dict) else None
    if not isinstance(holder, dict) or not isinstance(holder.get(key), int | float):
        return None
    return holder, key


def mark(section: str, result: dict[str, Any], load: dict[str, float] | None = None) -> list[str]:
    """Judge the section's figures against their budgets: beside each figure a field
    `<figure>_budget` (`budget`, `unit`, `within`: true, false, or null when unproven,
    `verdict`; for a timing, `machine_load` when given: `machine_load()` as it was measured),
    and the text lines that say so, OVER BUDGET or UNPROVEN in capitals, a timing measured
    on a loaded machine saying so."""
    lines = []
    for budget in BUDGETS.get(section, ()):
        found = _place(result, budget.figure)
        if found is None:
            continue
        holder, key = found
        value = float(holder[key])
        verdict = WITHIN if value <= budget.limit else OVER
        if budget.proof and not float(result.get(budget.proof, 0.0)) > 0:
            verdict = UNPROVEN
        holder[f"{key}_budget"] = {
            "budget": budget.limit, "unit": budget.unit, "verdict": verdict,
            "within": None if verdict == UNPROVEN else verdict == WITHIN,
            **({"machine_load": load} if load is not None and budget.unit == "ms" else {}),
        }
        try:
            what = budget.what.format(**result)
        except (KeyError, ValueError):
            what = budget.what.split(" (")[0]
        shown = f"{value:.2f}" if budget.unit == "ms" else f"{value:.0f}"
        line = f"  {verdict}: {what}: {shown} {budget.unit}, budget {budget.limit:g} {budget.unit}"
        line += f" ({budget.unproven})" if verdict == UNPROVEN else ""
        lines.append(line + (_loaded(load) if budget.unit == "ms" else ""))
    return lines
