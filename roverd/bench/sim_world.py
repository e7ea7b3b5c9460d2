"""Benchmark: the simulated world's share of `roverd run --sim`'s memory (its floor raster,
wall panorama and renderer, and the frames it renders), which the rover does not have."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from typing import Any


def _status_mb(field: str) -> float:
    with open("/proc/self/status", encoding="ascii") as handle:
        for line in handle:
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024.0
    return 0.0


def measure_here(frames: int = 30) -> dict[str, float]:
    """In this process, which must be a fresh one: import what `roverd run` imports, tune malloc
    as it does, then build the simulated devices exactly as `roverd run --sim` does and render
    `frames` frames in a thread as its camera does. What resident memory grew by is the
    world's share (`sim_world_mb`); `sim_world_build_peak_mb` is the most it took while
    building (the floor's float temporaries: briefly, at the daemon's start)."""
    import argparse

    import numpy as np

    from roverd.app.cli import run_cmd
    from roverd.app.cli.command import build_parser
    from roverd.app.logs import EventLog
    from roverd.sim.devices import SimCamera
    from roverd.workers import tune_malloc

    build_parser()  # every module the daemon has loaded when it builds its devices
    tune_malloc()
    with open("/proc/self/clear_refs", "w", encoding="ascii") as handle:
        handle.write("5")  # the peak (VmHWM) starts again from here
    before = _status_mb("VmRSS")
    args = argparse.Namespace(config=None, sim=True, port=0, track=None)
    config = run_cmd.effective_config(args)
    devices, body = run_cmd.build_devices(config, EventLog(echo=False), run_cmd.sim_track(args, config))
    camera = devices.camera
    assert body is not None and isinstance(camera, SimCamera)
    renderer, rng = camera.renderer, np.random.default_rng(0)

    def render() -> None:
        for _ in range(frames):
            renderer.render(body.rover.pose, rng, yaw_rate=0.0)

    with ThreadPoolExecutor(1) as thread:  # the daemon's camera renders off the loop
        thread.submit(render).result()
    return {
        "sim_world_mb": _status_mb("VmRSS") - before,
        "sim_world_build_peak_mb": _status_mb("VmHWM") - before,
    }


@functools.cache
def sim_world() -> dict[str, float]:
    """`measure_here` in a fresh interpreter (`python -m roverd.bench.sim_world`), once per
    process: the share the `--sim` memory figures state apart."""
    env = dict(os.environ)
    env.pop("NOTIFY_SOCKET", None)
    done = subprocess.run([sys.executable, "-m", "roverd.bench.sim_world"], capture_output=True, text=True,
                          timeout=300, check=True, env=env)
    result: dict[str, float] = json.loads(done.stdout)
    return result


if __name__ == "__main__":
    print(json.dumps(measure_here()))


def less_the_world(result: dict[str, Any]) -> dict[str, Any]:
    """A `--sim` memory figure with the simulated world's share stated apart (`sim_world`):
    `sim_world_mb`, and `rss_total_less_world_mb`, the daemon and worker's peak without it
    (what the same run would take on the rover)."""
    world = sim_world()
    return {**result, **world, "rss_total_less_world_mb": result["rss_total_peak_mb"] - world["sim_world_mb"]}
