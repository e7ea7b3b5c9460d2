"""What a decision costs with its confidence: the controller's outputs alone, and with the best
few's vote and the frame's novelty, for an evolved lineage on the synthetic felt track."""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from roverd.bench.budgets import DECIDE_MS
from roverd.bench.core import _world
from roverd.core.cases import CaseTable, RegionValues
from roverd.core.confidence import Familiar, Judge, Voters, best_genomes
from roverd.core.controller import Decider
from roverd.core.evolve import Evolution, GAParams
from roverd.core.regions import RegionLayout
from roverd.core.settings import LearningConfig


def _ms(fn: Callable[[], object], calls: int = 300) -> tuple[float, float]:
    """The median and the 10th percentile of `calls` timed calls, in ms (the low one is the cost
    on a quiet core: on a shared machine the median carries the neighbours' load)."""
    fn()
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e3, float(np.percentile(times, 10)) * 1e3


def bench_decide(seed: int = 0, generations: int = 200, voters: int = 5) -> dict[str, Any]:
    """Per-frame cost of deciding for fixed10 and static32: the outputs alone
    (`Controller.outputs`), a decision as the daemon makes it with the shipped settings
    (`Judge.assess` as `Asking.judge` builds it, the decider), and `Judge.assess` with the
    margin and novelty, and with `voters` voters too."""
    library, cases, frames = _world(seed)
    frame = frames[1]
    table = CaseTable(library.integrals_from_cells(list(cases.cells())), cases.labels)
    results: dict[str, Any] = {"voters": voters, "budget_ms": DECIDE_MS}
    for name in ("fixed10", "static32"):
        layout = RegionLayout.parse(name)
        evolution = Evolution(layout, GAParams(), table, np.random.default_rng(seed))
        evolution.run(generations)
        controller = evolution.controller(library)
        state = evolution.state
        crowd = Voters.of(layout, best_genomes(state.population, state.fitness, voters))
        inputs = RegionValues(table, layout).inputs(controller.coords[None].astype(np.float64))[0]
        alone = _ms(partial(controller.outputs, frame))
        familiar = Familiar.of(controller.coords, inputs)
        # what the control loop does for a decision with the shipped [learning]: its Judge and
        # its decider, as `Asking.judge` and the control loop take them
        learning = LearningConfig()
        shipped = learning.judge(controller, crowd, familiar)
        decider = learning.decider(controller)

        def as_the_daemon(judge: Judge = shipped, decider: Decider = decider) -> None:
            assessment = judge.assess(frame)
            decider.choose(assessment.outputs, assessment.road_ahead)

        decided = _ms(as_the_daemon)
        row: dict[str, Any] = {"outputs_ms": alone[0], "outputs_p10_ms": alone[1],
                               "decided_ms": decided[0], "decided_p10_ms": decided[1],
                               "decided_signal": learning.ask_signal,
                               "distinct_voter_boxes": len(crowd.unique_boxes)}
        for what, judge in (("margin_novelty", Judge(controller, None, familiar)),
                            ("all_signals", Judge(controller, crowd, familiar))):
            judged = _ms(partial(judge.assess, frame))
            row[f"{what}_ms"], row[f"{what}_p10_ms"] = judged
        results[name] = row
    return results


def print_decide(result: dict[str, Any]) -> None:
    """The figures as `roverd bench` prints them."""
    print(f"Deciding with its confidence (ms per frame, median / 10th percentile; {result['voters']} voters, "
          f"budget {result['budget_ms']:g} ms for 10 regions):")
    for name in ("fixed10", "static32"):
        r = result[name]
        print(f"  {name:<9} outputs {r['outputs_ms']:.2f} / {r['outputs_p10_ms']:.2f}; as the daemon "
              f"decides ({r['decided_signal']}, the road ahead) "
              f"{r['decided_ms']:.2f} / {r['decided_p10_ms']:.2f}; + margin and novelty "
              f"{r['margin_novelty_ms']:.2f} / {r['margin_novelty_p10_ms']:.2f}; + agreement "
              f"{r['all_signals_ms']:.2f} / {r['all_signals_p10_ms']:.2f} "
              f"({r['distinct_voter_boxes']} distinct boxes)")
