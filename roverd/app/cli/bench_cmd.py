"""`roverd bench [--json]`: print the performance figures the budgets are judged by."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

from roverd.bench.budgets import machine_load, mark
from roverd.bench.coaching_hour import bench_memory_coaching_hour
from roverd.bench.core import bench_generation, bench_learning, bench_vision
from roverd.bench.decide import bench_decide, print_decide
from roverd.bench.driving_writes import bench_driving_writes
from roverd.bench.evolution import bench_cost_model, bench_history, bench_loop_lag
from roverd.bench.loop_lag_sim import bench_loop_lag_sim
from roverd.bench.memory import bench_memory
from roverd.bench.render import bench_render
from roverd.bench.saves import bench_case_saves, bench_snapshot_deltas, printable
from roverd.bench.stop_flood import bench_stop_flood
from roverd.bench.training_hold import bench_memory_training_hold

Section = tuple[str, Callable[[], dict[str, Any]]]


def sections() -> list[Section]:
    """Every benchmark section, in print order."""
    return [
        ("vision", bench_vision),
        ("decide", bench_decide),
        ("generation", bench_generation),
        ("learning", bench_learning),
        ("render", bench_render),
        ("loop_lag", bench_loop_lag),
        ("history", bench_history),
        ("cost_model", bench_cost_model),
        ("loop_lag_sim", bench_loop_lag_sim),
        ("stop_flood", bench_stop_flood),
        ("memory", partial(bench_memory, sim=False)),
        ("memory_sim", bench_memory),
        ("memory_training_hold", bench_memory_training_hold),
        ("memory_coaching_hour", bench_memory_coaching_hour),
        ("case_saves", bench_case_saves),
        ("driving_writes", bench_driving_writes),
        ("snapshot_deltas", bench_snapshot_deltas),
    ]


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `bench`."""
    parser = sub.add_parser("bench", help="measure per-frame, evolution and runtime costs")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--only", action="append", default=None, help="run only this section")
    parser.add_argument(
        "--state-dir",
        default=None,
        metavar="DIR",
        help="where the cost_model section writes this machine's cost_model.json for `roverd sim "
        "--cost-model` (default: [state] dir of --config, else $STATE_DIRECTORY or ~/.local/state/roverd)",
    )
    parser.add_argument("--config", default=None, help="configuration file (for [state] dir)")
    parser.set_defaults(func=run)


def _print_vision(result: dict[str, Any]) -> None:
    print("Algorithm 1 per frame (30 road histograms), one core:")
    print(f"  {'regions':<12}{'as written':>12}{'roverd':>10}{'speedup':>10}{'max diff':>10}")
    for name, row in result.items():
        print(
            f"  {name:<12}{row['as_written_ms']:>10.2f}ms{row['roverd_ms']:>8.3f}ms"
            f"{row['speedup']:>9.0f}x{row['max_abs_diff']:>10.1e}"
        )


def _print_generation(r: dict[str, Any]) -> None:
    print(f"GA generation, population {r['population']}, {r['cases']} cases, 10 fixed regions:")
    print(
        f"  naive (Algorithm 1 per individual per case): {r['naive_generation_s']:.1f} s a generation "
        f"(timed {r['naive_timed_individuals']} individuals, extrapolated to {r['population']})"
    )
    print(
        f"  roverd: {r['roverd_generation_ms']:.3f} ms a generation ({r['generation_speedup']:,.0f}x faster)"
    )
    print(
        f"  whole {r['generations']}-generation run: {r['whole_run_s']:.2f} s "
        f"(precompute {r['precompute_s']:.2f} s + evolution {r['run_s']:.2f} s) vs "
        f"{r['whole_run_naive_s'] / 3600:.1f} h naive: {r['whole_run_speedup']:,.0f}x"
    )
    print(
        f"  (unpacking the 45 stored cases' cell histograms, {r['stored_case_kb']:.0f} kB a case: "
        f"{r['unpack_stored_cases_s']:.2f} s)"
    )


def _world(r: dict[str, Any], build: bool = False) -> str:
    """What a `--sim` figure says of the simulated world's share (nothing for the others)."""
    if "sim_world_mb" not in r:
        return ""
    built = (f" (building it took {r['sim_world_build_peak_mb']:.0f} MB more for a moment at the "
             "start)") if build else ""
    return (f", of which the simulated world {r['sim_world_mb']:.0f} MB: "
            f"{r['rss_total_less_world_mb']:.0f} MB without it{built}")


def _print_memory(r: dict[str, Any], title: str) -> None:
    print(f"{title} (30 road samples, {r['cases']:.0f} cases, controller history, evolving):")
    print(
        f"  daemon idle {r['rss_idle_mb']:.0f} MB, peak {r['rss_peak_mb']:.0f} MB; evolution worker "
        f"{r['worker_rss_peak_mb']:.0f} MB; together {r['rss_total_peak_mb']:.0f} MB{_world(r, True)} "
        f"(the cases take {r['case_store_mb']:.1f} MB as packed cell histograms)"
    )


def _print_loop_lag(r: dict[str, Any]) -> None:
    print(f"Event loop while evolving in the process pool ({r['seconds']:.0f} s, population 75, fixed10):")
    print(
        f"  {r['generations']:.0f} generations in {r['chunks']:.0f} chunks, {r['hot_swaps']:.0f} hot swaps; "
        f"loop lag max {r['loop_lag_max_ms']:.1f} ms (worker start included), "
        f"max once evolving {r['loop_lag_max_evolving_ms']:.1f} ms, p99 {r['loop_lag_p99_ms']:.1f} ms"
    )


def _print_history(r: dict[str, Any]) -> None:
    print(f"GA with a long history (generation {r['generation']:,.0f}) against a short one (generation 10), "
          "population 75, fixed10, chunks pickled as the pool ships them, alternating:")
    print(f"  {r['long_generations_per_s']:.0f} against {r['short_generations_per_s']:.0f} generations/s "
          f"over {r['generations_timed']:.0f} each: ratio {r['ratio']:.2f} (1.0: the history costs nothing)")


def _print_learning(r: dict[str, Any]) -> None:
    print(
        f"roverd profile, from the last case to the final controller ({r['cases']} cases, "
        f"{r['table_cases']} with mirrors, {r['generations']} generations), one core:"
    )
    print(
        f"  {r['learning_s']:.2f} s (table {r['table_s']:.2f} s); the thesis profile's whole "
        f"evolution (300 generations, {r['thesis_cases']} cases) {r['thesis_whole_evolution_s']:.2f} s "
        f"in the same run: {r['ratio_to_thesis']:.1f}x"
    )


def _print_loop_lag_sim(r: dict[str, Any]) -> None:
    print("roverd run --sim, full libraries, the daemon's own loop lag (p99 / max over 5 s):")
    print(
        f"  evolving: {r['evolving_p99_ms']:.1f} / {r['evolving_max_ms']:.1f} ms; evolving while 5 paired "
        f"clients send at their rate limit: {r['flooded_p99_ms']:.1f} / {r['flooded_max_ms']:.1f} ms "
        f"({r['generations_while_flooded']:.0f} generations meanwhile); watchdog misses "
        f"{r['watchdog_misses']:.0f}"
    )


def _print_stop_flood(r: dict[str, Any]) -> None:
    print("roverd run --sim, another client's worst ping before and under a STOP flood:")
    print(
        f"  {r['baseline_ping_ms']:.1f} ms before, {r['flood_ping_ms']:.1f} ms under "
        f"{r['stops_per_s']:.0f} STOPs a second ({r['flood_over_baseline']:.1f}x); "
        f"{r['stops_coalesced']:.0f} coalesced; watchdog misses {r['watchdog_misses']:.0f}"
    )


def _print_render(r: dict[str, Any]) -> None:
    print("Simulator camera, 640x480 (testing track, half the frames turning):")
    print(
        f"  clean {r['sim_render_clean_ms']:.2f} ms a frame; every nuisance on {r['sim_render_ms']:.2f} ms "
        f"(p95 {r['sim_render_p95_ms']:.2f} ms); building the world {r['sim_world_build_s']:.2f} s"
    )


def _print_training_hold(r: dict[str, Any]) -> None:
    print(f"roverd run --sim, a {r['seconds']:.0f} s hold in Training at {r['messages_per_s']:.0f} "
          "messages/s (the command changing with each), full libraries, evolving:")
    print(f"  daemon and worker together: idle {r['rss_idle_total_mb']:.0f} MB, "
          f"peak {r['rss_total_peak_mb']:.0f} MB (daemon {r['rss_peak_mb']:.0f}, worker "
          f"{r['worker_rss_peak_mb']:.0f}){_world(r)}; after the release {r['rss_total_after_mb']:.0f} MB; "
          f"{r['cases_stored']:.0f} cases stored")


def _print_coaching_hour(r: dict[str, Any]) -> None:
    print(f"roverd run --sim, coaching in Autonomous from the state an hour leaves (every file at its "
          f"bound, the case journal half way to its compaction, {r['journal_at_start_mb']:.1f} MB "
          f"replayed), {r['seconds']:.0f} s:")
    print(f"  daemon and worker together: idle {r['rss_idle_total_mb']:.0f} MB, "
          f"peak {r['rss_total_peak_mb']:.0f} MB (daemon {r['rss_peak_mb']:.0f}, worker "
          f"{r['worker_rss_peak_mb']:.0f}){_world(r)}; {r['corrections_stored']:.0f} corrections and "
          f"{r['approvals_stored']:.0f} approvals stored")
    if r.get("autonomous_left"):
        print(f"  AUTONOMOUS ENDED EARLY ({r['autonomous_left']}): the rest of the run was not coaching")
    if not r.get("hot_swaps"):
        print("  NO HOT SWAPS in this run: its writes say nothing of what swapped-in controllers write")
    per = "state_bytes_per_hour_"
    names = [key.removeprefix(per) for key in r if key.startswith(per)]
    files = ", ".join(f"{name} {r['state_bytes_per_hour_' + name] / 1e6:,.1f} MB "
                      f"({r['state_saves_per_hour_' + name]:.0f})" for name in names)
    print(f"  writes an hour: {r['writes_mb_per_hour']:.1f} MB: log {r['log_bytes_per_hour'] / 1e6:.1f} MB, "
          f"state files {r['state_bytes_per_hour'] / 1e6:,.1f} MB (saves: {files}); "
          f"{r['hot_swaps']:.0f} hot swaps in the run, {r['swaps_per_hour']:,.0f} an hour")


def _print_snapshot_deltas(r: dict[str, Any]) -> None:
    print(f"Cases to the evolution worker per new case ({r['cases']:.0f} cases, mirrored, pickled):")
    print(f"  delta {r['delta_kb_per_new_case']:.1f} kB against the whole snapshot "
          f"{r['whole_snapshot_kb']:,.0f} kB "
          f"({r['ratio']:.4f}x; {r['deltas_sent']:.0f} deltas, {r['whole_snapshots_sent']:.0f} whole)")


def _print_driving_writes(r: dict[str, Any]) -> None:
    print(f"roverd run --sim, {r['seconds']:.0f} s of driving (forward 2 s, a turn 0.5 s), "
          "what a minute writes to the SD card:")
    for mode in ("idle", "training"):
        if f"{mode}_log_bytes_per_min" not in r:
            continue
        prefix = f"{mode}_state_bytes_per_min_"
        files = ", ".join(f"{key[len(prefix):]} {value / 1e3:,.0f} kB"
                          for key, value in r.items() if key.startswith(prefix))
        print(f"  {mode}: log {r[f'{mode}_log_bytes_per_min'] / 1e3:.1f} kB "
              f"({r[f'{mode}_log_lines_per_min']:.0f} lines, {r[f'{mode}_motor_lines_per_min']:.0f} motor); "
              f"state saves {r[f'{mode}_state_bytes_per_min'] / 1e3:,.0f} kB "
              f"({r[f'{mode}_state_saves_per_min']:.0f} saves{': ' + files if files else ''})")


def _print_cost_model(r: dict[str, Any]) -> None:
    model = r["model"]
    print(f"A generation's cost on this machine ({model['machine']}), one core, mirrored cases "
          f"(fit's worst error {100 * r['fit_worst_error']:.0f} %), written to {r.get('written', '-')}:")
    for name, cost in model["layouts"].items():
        print(f"  {name}: {1e3 * cost['per_generation_s']:.3f} ms + population x "
              f"({1e6 * cost['per_individual_s']:.2f} us + rows x "
              f"{1e9 * cost['per_individual_row_s']:.1f} ns)")


PRINTERS: dict[str, Callable[[dict[str, Any]], None]] = {
    "driving_writes": _print_driving_writes,
    "memory_training_hold": _print_training_hold,
    "memory_coaching_hour": _print_coaching_hour,
    "case_saves": lambda r: print("\n".join(printable(r))),
    "snapshot_deltas": _print_snapshot_deltas,
    "render": _print_render,
    "loop_lag": _print_loop_lag,
    "history": _print_history,
    "loop_lag_sim": _print_loop_lag_sim,
    "stop_flood": _print_stop_flood,
    "memory": lambda r: _print_memory(r, "roverd run, real adapters (video file camera, serial link)"),
    "memory_sim": lambda r: _print_memory(r, "roverd run --sim (the simulated world in memory too)"),
    "vision": _print_vision,
    "generation": _print_generation,
    "learning": _print_learning,
    "cost_model": _print_cost_model,
    "decide": print_decide,
}


def _print_generic(name: str, result: dict[str, Any]) -> None:
    print(f"{name}:")
    for key, value in result.items():
        shown = f"{value:.3f}" if isinstance(value, float) else str(value)
        print(f"  {key}: {shown}")


def save_cost_model(result: dict[str, Any], args: argparse.Namespace) -> Path:
    """Write the measured cost model where `roverd sim --cost-model` finds it."""
    from roverd.app.cli.run_cmd import state_dir_of
    from roverd.app.config import load_config
    from roverd.app.learning.cost_model import COST_MODEL_FILE, CostModel

    path = state_dir_of(args.state_dir, load_config(args.config)) / COST_MODEL_FILE
    CostModel.model_validate(result["model"]).save(path)
    return path


def run(args: argparse.Namespace) -> int:
    """Run the sections and print them (or one JSON object); the cost model is saved."""
    chosen = [s for s in sections() if not args.only or s[0] in args.only]
    results: dict[str, Any] = {}
    for number, (name, measure) in enumerate(chosen, 1):  # progress on stderr, --json or not
        print(f"bench: {name} ({number} of {len(chosen)}) ...", file=sys.stderr, flush=True)
        started = time.perf_counter()
        results[name] = measure()
        if name == "cost_model":
            results[name]["written"] = str(save_cost_model(results[name], args))
        print(f"bench: {name} done in {time.perf_counter() - started:.1f} s", file=sys.stderr, flush=True)
        # `<figure>_budget` fields, and their lines; a timing says what it shared the cores with
        marks = mark(name, results[name], load=machine_load())
        if not args.json:
            PRINTERS.get(name, lambda r, n=name: _print_generic(n, r))(results[name])
            for line in marks:
                print(line)
    if args.json:
        print(json.dumps(results, indent=2))
    return 0
