"""Benchmark: resident memory and writes of coaching in Autonomous from the state an hour of
coaching reaches, with the hot swaps coaching makes."""

from __future__ import annotations

import asyncio
import json
import tempfile
from pathlib import Path
from typing import Any

from roverd.app.logs import parse_line
from roverd.bench.daemon_process import (
    Sampler,
    drain_replies,
    sample_for,
    socket_uri,
    start_daemon,
    state_writes,
)
from roverd.bench.full_state import write_hour_state
from roverd.bench.sim_world import less_the_world

PING_S = 0.25
"""How often the bench's driver pings: as the phone page does (roverd/web/app.js, PING_MS).
Autonomous stops when no page was heard for `[remote] autonomy_timeout_s` (1 s); a ping a
second, as this bench sent before, let it fall to Idle within seconds, and what it measured
was mostly Idle: no approvals, no hot swaps."""


async def _ping(ws: Any) -> None:
    n = 0
    while True:
        n += 1
        await ws.send(json.dumps({"v": 1, "type": "ping", "id": n}))
        await asyncio.sleep(PING_S)


def hour_of_writes(during: list[str], after: list[str], seconds: float, base_bytes: int) -> dict[str, float]:
    """What an hour of coaching writes, from a daemon's log: the lines of `seconds` of coaching
    (`during`) scaled to an hour and those of the stop (`after`: its final saves) once, by
    file (`state_writes`), and `writes_mb_per_hour`, the log and the state files together.
    `cases.base` is rewritten by a compaction once the journal has grown by its bound
    (`JOURNAL_RATIO` times the base of `base_bytes`, at least `JOURNAL_MIN_BYTES`): a run
    that made one would count it once a run if scaled, so the hour's compactions are the
    journal's bytes an hour over that bound, each writing the base."""
    from roverd.app.state.case_journal import JOURNAL_MIN_BYTES, JOURNAL_RATIO
    from roverd.app.state.state_files import CASES_FILE, CASES_JOURNAL_FILE

    hour = state_writes(during, 3600.0 / seconds, "", "_per_hour")
    for key, value in state_writes(after, 1.0, "", "_per_hour").items():
        hour[key] = hour.get(key, 0.0) + value
    compactions = hour.get(f"state_bytes_per_hour_{CASES_JOURNAL_FILE}", 0.0) / max(
        JOURNAL_MIN_BYTES, JOURNAL_RATIO * base_bytes)
    base = f"state_bytes_per_hour_{CASES_FILE}", f"state_saves_per_hour_{CASES_FILE}"
    hour["state_bytes_per_hour"] += compactions * base_bytes - hour.get(base[0], 0.0)
    hour["state_saves_per_hour"] += compactions - hour.get(base[1], 0.0)
    hour[base[0]], hour[base[1]] = float(round(compactions * base_bytes)), round(compactions, 1)
    hour["writes_mb_per_hour"] = (hour["log_bytes_per_hour"] + hour["state_bytes_per_hour"]) / 1e6
    return hour


def bench_memory_coaching_hour(seconds: float = 90.0, press_every_s: float = 5.0) -> dict[str, Any]:
    """RSS of `roverd run --sim` (daemon and worker together, MB) coaching in Autonomous
    from the state an hour of coaching reaches: every state file at its bound
    (`write_hour_state`: full libraries, the journal of cases half way to its compaction
    bound, replayed at the start, the history at its limit). For `seconds` a watching
    driver pings as the page does (`PING_S`) and corrects every `press_every_s` (a press
    held 0.3 s): every decision it lets pass is an approval, each new case rescores the
    lineage and its next chunk is swapped in, so the library keeps replacing cases, evolution
    keeps running and controllers are hot-swapped several times a second. Memory after an
    hour is this: nothing in the daemon grows with the hour but the bounded stores (cases
    per command, history points, swaps).

    The writes of the same run an hour (`hour_of_writes`): the log and every state file by
    name, coaching scaled to an hour and the stop's final saves once, with the hot swaps
    counted (`hot_swaps`; 0 means the run proves nothing about what swaps write, and
    `autonomous_left` says why Autonomous ended early, if it did); `run_state_bytes_*` is
    what the run itself wrote."""
    from roverd.app.state.state_files import CASES_FILE, CASES_JOURNAL_FILE

    async def session(url: str, sampler: Sampler) -> int:
        from websockets.asyncio.client import connect

        async with connect(socket_uri(url), max_queue=None) as ws:
            drain = asyncio.create_task(drain_replies(ws))
            await ws.send(json.dumps({"v": 1, "type": "claim"}))
            await ws.send(json.dumps({"v": 1, "type": "mode", "mode": "autonomous"}))
            pinging = asyncio.create_task(_ping(ws))
            loop = asyncio.get_running_loop()
            sampling = asyncio.create_task(sample_for(sampler, seconds))
            end, n = loop.time() + seconds, 0
            while loop.time() + press_every_s <= end:
                await ws.send(json.dumps({"v": 1, "type": "drive", "command": "LR"[n % 2]}))
                await asyncio.sleep(0.3)
                await ws.send(json.dumps({"v": 1, "type": "release"}))
                await asyncio.sleep(press_every_s - 0.3)
                n += 1
            await sampling
            coached = len(sampler.lines)  # the driver leaves next: Autonomous stops
            pinging.cancel()
            drain.cancel()
            return coached

    with tempfile.TemporaryDirectory(prefix="roverd-bench-") as tmp:
        state = Path(tmp)
        cases = write_hour_state(state, journal_fill=0.5)  # between compactions: none in the run
        journal_mb = (state / CASES_JOURNAL_FILE).stat().st_size / 1e6
        base_bytes = (state / CASES_FILE).stat().st_size
        process, url = start_daemon(state, "--sim")
        sampler = Sampler(process)
        try:
            idle = sampler.sample()
            start = len(sampler.lines)
            until = asyncio.run(session(url, sampler))
        finally:
            code = sampler.stop()
    kinds = [e.get("kind", "") for e in sampler.events("case")]
    lines = list(sampler.lines)
    during, after = lines[start:until], lines[until:]  # coaching; the stop and its final saves
    swaps = sum(x.startswith("event=controller_swapped ") for x in during + after)
    left = [parse_line(x) for x in during if x.startswith("event=mode old=autonomous ")]
    run = state_writes(during + after, 1.0, "run_", "")
    return less_the_world({
        "seconds": seconds,
        "cases_at_start": float(len(cases)),
        "journal_at_start_mb": journal_mb,
        "rss_idle_total_mb": idle,
        "rss_peak_mb": sampler.main,
        "worker_rss_peak_mb": sampler.worker,
        "rss_total_peak_mb": sampler.total,
        "corrections_stored": float(kinds.count("correction")),
        "approvals_stored": float(kinds.count("approval")),
        "exit_code": float(code),
        "hot_swaps": float(swaps),
        "swaps_per_hour": round(swaps * 3600.0 / seconds, 1),
        # Autonomous left before the stop (its reason): the run then measured Idle, not coaching
        "autonomous_left": left[0].get("reason", "?") if left else "",
        **hour_of_writes(during, after, seconds, base_bytes),
        **{key: value for key, value in run.items() if key.startswith("run_state_bytes")},
    })
