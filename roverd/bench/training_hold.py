"""Benchmark: resident memory through a hold in Training at the remote's rate limit."""

from __future__ import annotations

import asyncio
import json
import tempfile
from pathlib import Path
from typing import Any

from roverd.bench.daemon_process import (
    Sampler,
    drain_replies,
    sample_for,
    socket_uri,
    start_daemon,
)
from roverd.bench.full_state import write_full_state
from roverd.bench.sim_world import less_the_world


def bench_memory_training_hold(seconds: float = 30.0, after_s: float = 10.0) -> dict[str, Any]:
    """RSS of `roverd run --sim` (daemon and worker together, MB) through a `seconds` hold
    in Training at the remote's rate limit: a driver holding the drive button and changing
    command with every message, 40 messages a second, evolving on full libraries; then
    `after_s` after the release, while what was taken is stored. The simulated world's share
    is stated apart (`less_the_world`)."""
    from roverd.adapters.settings import RemoteConfig

    rate = RemoteConfig().max_messages_per_s

    async def session(url: str, sampler: Sampler) -> None:
        from websockets.asyncio.client import connect

        async with connect(socket_uri(url), max_queue=None) as ws:
            drain = asyncio.create_task(drain_replies(ws))
            await ws.send(json.dumps({"v": 1, "type": "claim"}))
            await ws.send(json.dumps({"v": 1, "type": "mode", "mode": "training"}))
            await sample_for(sampler, 2.0)
            loop = asyncio.get_running_loop()
            end, n = loop.time() + seconds, 0
            sampling = asyncio.create_task(sample_for(sampler, seconds + after_s))
            while loop.time() < end:
                command = "FLR"[n % 3]
                await ws.send(json.dumps({"v": 1, "type": "drive", "command": command}))
                n += 1
                await asyncio.sleep(1.0 / rate)
            await ws.send(json.dumps({"v": 1, "type": "release"}))
            await sampling
            drain.cancel()

    with tempfile.TemporaryDirectory(prefix="roverd-bench-") as tmp:
        state = Path(tmp)
        cases = write_full_state(state)
        process, url = start_daemon(state, "--sim")
        sampler = Sampler(process)
        try:
            idle = sampler.sample()
            asyncio.run(session(url, sampler))
            end = sampler.last_total
        finally:
            code = sampler.stop()
    return less_the_world({
        "seconds": seconds,
        "messages_per_s": rate,
        "cases_at_start": float(len(cases)),
        "rss_idle_total_mb": idle,
        "rss_peak_mb": sampler.main,
        "worker_rss_peak_mb": sampler.worker,
        "rss_total_peak_mb": sampler.total,
        "rss_total_after_mb": end,
        "cases_stored": float(len(sampler.events("case"))),
        "exit_code": float(code),
    })
