"""The simulator's renderer benchmark: milliseconds per camera frame."""

from __future__ import annotations

import time

import numpy as np

from roverd.sim.render import Renderer
from roverd.sim.settings import SimConfig
from roverd.sim.world import World


def bench_render(frames: int = 200, seed: int = 1) -> dict[str, float]:
    """Time the renderer on the testing track: ms per frame, clean and with every nuisance."""
    from roverd.sim.track import builtin_track

    t0 = time.perf_counter()
    world = World(builtin_track("testing"), SimConfig(), seed=seed)
    world_s = time.perf_counter() - t0
    renderer = Renderer(world)
    rng = np.random.default_rng(seed)
    track = world.track
    poses = [track.point_at(track.length * i / frames) for i in range(frames)]
    renderer.render(poses[0], rng)  # warm caches and OpenCV's first-call setup
    t0 = time.perf_counter()
    for pose in poses:
        renderer.render_clean(pose)
    clean = time.perf_counter() - t0
    times = []
    for i, pose in enumerate(poses):
        t = time.perf_counter()
        renderer.render(pose, rng, yaw_rate=0.87 if i % 2 else 0.0)
        times.append(time.perf_counter() - t)
    ms = np.array(times) * 1e3
    return {
        "sim_world_build_s": world_s,
        "sim_render_clean_ms": clean / frames * 1e3,
        "sim_render_ms": float(ms.mean()),
        "sim_render_p95_ms": float(np.percentile(ms, 95)),
    }
