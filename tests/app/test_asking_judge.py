"""The daemon judges a decision with the best few's vote only when its asking signal reads it
(the vote costs a product per voter and their boxes, several ms a frame)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from app_fakes import make_runtime, small_config

from roverd.core.confidence import SIGNALS, VOTING_SIGNALS, Voters
from roverd.core.controller import Controller
from roverd.core.net import n_weights
from roverd.core.regions import RegionLayout
from roverd.core.vision import RoadLibrary

pytestmark = pytest.mark.timeout(30)
LAYOUT = RegionLayout.parse("fixed1")


def _controller() -> Controller:
    library = RoadLibrary()
    library.add_patch(np.full((50, 50, 3), (200, 150, 70), np.uint8))
    return Controller(LAYOUT, np.array([0, 0]), np.zeros(n_weights(1)), library, 0.5)


@pytest.mark.parametrize("signal", SIGNALS)
def test_the_vote_is_had_only_for_a_signal_that_reads_it(tmp_path: Path, signal: str) -> None:
    runtime = make_runtime(tmp_path, small_config(learning={"ask_signal": signal}))
    runtime.state.voters = Voters.of(LAYOUT, np.zeros((3, n_weights(1) + 2)))
    controller = _controller()
    judge = runtime.control.asking.judge(controller)
    assessment = judge.assess(np.zeros((480, 640, 3), np.uint8))
    if signal in VOTING_SIGNALS:
        assert judge.voters is runtime.state.voters and assessment.votes is not None
        assert assessment.confidence(0).agreement is not None
    else:
        assert judge.voters is None and assessment.votes is None
        assert assessment.confidence(0).agreement is None
    assert runtime.control.asking.judge(controller) is judge  # kept while nothing changed
    assert set(SIGNALS) >= VOTING_SIGNALS
