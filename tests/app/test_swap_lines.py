"""A controller swapped in is a routine line, apart from the notices, and says what it is: a new
one (evolved further) or the one in use scored again; a controller read back at start is
announced as restored, its first rescoring as the restored one's, never as "new"."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from app_fakes import make_runtime, memory_log, small_config, wait_until

from roverd.app.daemon.runtime import Runtime
from roverd.app.learning.evolution_worker import InlineExecutor
from roverd.bench.evolution import synthetic_training

pytestmark = pytest.mark.timeout(120)
BUDGET = 40  # small_config's generations


def _daemon(state: Path) -> Runtime:
    runtime = make_runtime(state, small_config(), executor_factory=InlineExecutor)
    cases, library = synthetic_training(seed=5, n_cases=30, n_samples=3)
    runtime.state.cases, runtime.state.library = cases, library  # the same cases each start
    return runtime


async def _evolve(runtime: Runtime, swaps: int) -> None:
    """Run until the lineage's budget is spent and `swaps` controllers were swapped in."""
    task = asyncio.create_task(runtime.run())
    await asyncio.wait_for(runtime.ready.wait(), 10)
    runtime.supervisor.start()
    await wait_until(lambda: runtime.supervisor.generation >= BUDGET and runtime.supervisor.swaps >= swaps,
                     60.0, f"generation {BUDGET}")
    runtime.request_stop("test")
    assert await task == 0


async def test_swaps_are_routine_lines_and_a_restored_controller_is_called_restored(tmp_path: Path) -> None:
    first = _daemon(tmp_path)
    await _evolve(first, 1)
    assert first.supervisor.swaps >= 1
    swapped = memory_log(first).events("controller_swapped")[-1]
    assert first.state.routine == (f"new controller: generation {swapped['generation']}, error "
                                   f"{float(swapped['fitness']):.3f} on 30 cases (lower is better)")
    assert first.state.notice_seq == 0 and first.state.notice == ""  # no notice was replaced
    status = first.status()
    assert status["routine"] == first.state.routine and status["notice_seq"] == 0
    saved = first.state.controller
    assert saved is not None

    second = _daemon(tmp_path)
    generation = saved.provenance["generation"]
    assert second.state.notice == (
        f"restored the saved controller (lineage s1, generation {generation}, "
        f"error {saved.fitness:.3f} on the cases it was saved with): Auto is ready")
    told = second.state.notice_seq
    assert told == 1
    await _evolve(second, 1)  # the budget was spent: the restored lineage is only scored again
    assert second.supervisor.generation == BUDGET
    assert second.state.routine.startswith(f"the restored controller (generation {generation}), "
                                           "scored on the cases now: error "), second.state.routine
    assert "new controller" not in second.state.routine
    assert second.state.notice_seq == told  # the swap told no notice
