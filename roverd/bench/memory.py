"""Benchmark: resident memory of `roverd run` with full libraries while evolution runs."""

from __future__ import annotations

import asyncio
import json
import signal
import tempfile
from pathlib import Path
from typing import Any

from roverd.app.logs import parse_line
from roverd.bench.daemon_process import (
    children,
    rss_mb,
    socket_uri,
    start_daemon,
)
from roverd.bench.full_state import write_full_state
from roverd.bench.sim_world import less_the_world


def bench_memory(seconds: float = 6.0, sim: bool = True) -> dict[str, Any]:
    """Resident memory of `roverd run` with full libraries while evolution runs (MB).

    The state directory holds 30 road samples, the roverd profile's full case library (its
    demonstrations and coached cases), a controller and its history; a websocket client
    switches to Training so that evolution runs in its worker process while the daemon's
    RSS and its children's are sampled (the worker with every other process the daemon
    started: the spawn pool's resource tracker, 13 MB; each peak on its own, summed). With
    `sim` the daemon runs `--sim` (the simulated world is in memory too, its share stated
    apart: `less_the_world`); without, it reads a video file through the OpenCV camera
    adapter and drives a serial link that is absent (it keeps reconnecting): the memory of
    the product on the rover.
    """

    with tempfile.TemporaryDirectory(prefix="roverd-bench-") as tmp:
        state = Path(tmp)
        cases = write_full_state(state)
        case_bytes = cases.stored_bytes
        args = ["--sim"] if sim else ["--config", str(_bench_device_config(state))]
        process, url = start_daemon(state, *args)
        try:
            idle = rss_mb(process.pid)

            async def drive_training() -> tuple[float, float]:
                from websockets.asyncio.client import connect

                peak_main = peak_worker = 0.0
                uri = socket_uri(url)
                async with connect(uri) as ws:
                    await ws.send(json.dumps({"v": 1, "type": "claim"}))
                    await ws.send(json.dumps({"v": 1, "type": "mode", "mode": "training"}))
                    end = asyncio.get_running_loop().time() + seconds
                    while asyncio.get_running_loop().time() < end:
                        peak_main = max(peak_main, rss_mb(process.pid))
                        workers = children(process.pid)
                        # every process the daemon started: the worker and the pool's resource tracker
                        peak_worker = max(peak_worker, sum(rss_mb(p) for p in workers))
                        await asyncio.sleep(0.1)
                return peak_main, peak_worker

            peak_main, peak_worker = asyncio.run(drive_training())
            process.send_signal(signal.SIGTERM)
            out, _ = process.communicate(timeout=30)
            ended = [parse_line(x) for x in out.splitlines() if x.startswith("event=evolution_")]
            generations = max([int(e.get("generation", 0) or 0) for e in ended] + [0])
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()
    result = {
        "rss_idle_mb": idle,
        "rss_peak_mb": peak_main,
        "worker_rss_peak_mb": peak_worker,
        "rss_total_peak_mb": peak_main + peak_worker,
        "case_store_mb": case_bytes / 1e6,
        "cases": float(len(cases)),
        "exit_code": float(process.returncode),
        "evolution_generations": float(generations),
    }
    return less_the_world(result) if sim else result


def _bench_device_config(directory: Path) -> Path:
    """A config file for the real adapters: a video file as camera, an absent serial port."""
    import cv2
    import numpy as np

    video = directory / "bench.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, (640, 480))
    rng = np.random.default_rng(0)
    for _ in range(30):
        writer.write(rng.integers(0, 255, size=(480, 640, 3), dtype=np.uint8))
    writer.release()
    config = directory / "bench.toml"
    config.write_text(
        f'[camera]\nsource = "{video}"\n[link]\nkind = "serial"\nport = "{directory / "no-such-port"}"\n',
        encoding="utf-8",
    )
    return config
