"""Evolution benchmarks: synthetic training data, and the event loop's lag while evolving."""

from __future__ import annotations

import asyncio
import contextlib
from typing import TYPE_CHECKING

import numpy as np

from roverd.app.evolution_supervisor import EvolutionSupervisor
from roverd.app.evolution_worker import CaseSnapshot, snapshot_of
from roverd.app.logs import EventLog

if TYPE_CHECKING:
    from roverd.core.cases import TrainingCases
    from roverd.core.vision import RoadLibrary


def synthetic_training(
    seed: int = 7, n_cases: int = 45, n_samples: int = 30, coached: int = 0
) -> tuple[TrainingCases, RoadLibrary]:
    """Cases and a road library from synthetic road images (a blue band on a grey floor).

    `n_cases` demonstrations, then `coached` approvals (as coaching in Autonomous stores).
    The floor is per-pixel noise: the worst case for the compressed case store.
    """
    from roverd.core.cases import TrainingCases
    from roverd.core.commands import Command
    from roverd.core.vision import RoadLibrary

    rng = np.random.default_rng(seed)
    library = RoadLibrary(capacity=n_samples)
    cases = TrainingCases(
        per_command=max(1, n_cases // 3), min_per_command=1, coached_per_command=-(-coached // 3)
    )
    total = n_cases + coached
    for i in range(max(total, n_samples)):
        command = Command(i % 3)
        image = rng.integers(90, 140, size=(480, 640, 3), dtype=np.uint8)
        centre = 320 + {Command.FORWARD: 0, Command.LEFT: -150, Command.RIGHT: 150}[command]
        centre += int(rng.integers(-30, 31))
        x0, x1 = max(0, centre - 120), min(640, centre + 120)
        noise = rng.integers(-15, 16, size=(280, x1 - x0, 3))
        image[200:, x0:x1] = np.array([200, 150, 60]) + noise
        image[420:, 270:370] = (200, 150, 60)
        if i < n_samples:
            library.add_sample(image)
        if i < total:
            cases.add(image, command, source="demonstration" if i < n_cases else "approval")
    return cases, library


def bench_loop_lag(seconds: float = 4.0, population: int = 75, regions: str = "fixed10") -> dict[str, float]:
    """Run evolution for `seconds` and measure the event loop's lag meanwhile (milliseconds).

    A 5 ms ticker measures how late the loop wakes; `loop_lag_max_ms` covers the whole run
    (worker start included), `loop_lag_max_evolving_ms` only the time after the first chunk.
    On a busy machine both include the OS scheduling the loop's thread late.
    """
    from roverd.core.settings import EvolutionConfig

    cases, library = synthetic_training()
    config = EvolutionConfig(
        regions=regions, population=population, generations=100_000, chunk_generations=10
    )
    lags: list[float] = []
    running: list[float] = []  # after the first chunk: the worker is up, evolution runs
    swaps: list[float] = []

    async def main() -> dict[str, float]:
        def snapshot(version: int) -> CaseSnapshot:
            return snapshot_of(version, cases, library)  # an instant: nothing is computed

        supervisor = EvolutionSupervisor(
            config, snapshot, lambda c, r: swaps.append(r.best_fitness), log=EventLog(echo=False)
        )
        task = asyncio.create_task(supervisor.run())
        loop = asyncio.get_running_loop()
        supervisor.start()
        end = loop.time() + seconds
        period = 0.005
        while loop.time() < end:
            due = loop.time() + period
            await asyncio.sleep(period)
            lag = max(0.0, loop.time() - due)
            lags.append(lag)
            if supervisor.chunks:
                running.append(lag)
        supervisor.stop("bench done")
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        ordered = sorted(lags)
        return {
            "seconds": seconds,
            "generations": float(supervisor.generation),
            "chunks": float(supervisor.chunks),
            "hot_swaps": float(len(swaps)),
            "best_fitness": float(supervisor.best_fitness or 1.0),
            "loop_lag_max_ms": 1000.0 * ordered[-1],
            "loop_lag_p99_ms": 1000.0 * ordered[int(0.99 * (len(ordered) - 1))],
            "loop_lag_mean_ms": 1000.0 * float(np.mean(ordered)),
            "loop_lag_max_evolving_ms": 1000.0 * max(running, default=0.0),
        }

    return asyncio.run(main())
