"""Confidence per decision: the output margin, the best few's vote, the frame's familiarity."""

from __future__ import annotations

import numpy as np
import pytest

from roverd.core.confidence import (
    Confidence,
    Familiar,
    Judge,
    Voters,
    best_genomes,
    box_values,
    output_margin,
    vote_share,
)
from roverd.core.controller import Controller
from roverd.core.net import n_weights
from roverd.core.regions import RegionLayout
from roverd.core.vision import RoadLibrary
from roverd.errors import InputError

ROAD = (200, 150, 70)
LAYOUT = RegionLayout.parse("fixed1")


def _library() -> RoadLibrary:
    library = RoadLibrary()
    library.add_patch(np.full((50, 50, 3), ROAD, np.uint8))
    return library


def _weights(sign: float) -> np.ndarray:
    """A net on one region: left when the region is road (sign +1), right when not (-1 flips it)."""
    w = np.zeros(n_weights(1))
    w[0], w[3] = 10.0, -5.0
    w[6 + 3 * 1] = 10.0 * sign
    w[6 + 3 * 2] = -10.0 * sign
    w[-3:] = [0.0, -5.0 * sign, 5.0 * sign]
    return w


def _frame(road_share: float) -> np.ndarray:
    """A frame whose top-left 120 x 80 box is road over `road_share` of its rows."""
    frame = np.zeros((480, 640, 3), np.uint8)
    frame[: round(80 * road_share), :120] = ROAD
    return frame


def test_margin_is_the_winner_minus_the_runner_up() -> None:
    assert output_margin([0.9, 0.2, 0.6]) == pytest.approx(0.3)
    assert output_margin([0.5, 0.5, 0.1]) == 0.0
    with pytest.raises(InputError):
        output_margin([1.0])


def test_best_genomes_are_the_lowest_fitness_first() -> None:
    population = np.arange(12.0).reshape(4, 3)
    best = best_genomes(population, [0.3, 0.1, 0.4, 0.2], 2)
    assert best.tolist() == [population[1].tolist(), population[3].tolist()]
    with pytest.raises(InputError):
        best_genomes(population, [0.1, 0.2], 2)


def test_voters_share_boxes_and_vote_their_own_nets() -> None:
    w = n_weights(1)
    genomes = np.zeros((3, w + 2))
    genomes[0, :w], genomes[1, :w], genomes[2, :w] = _weights(1), _weights(1), _weights(-1)
    genomes[2, w:] = [5, 5]  # the third looks elsewhere (never road)
    voters = Voters.of(LAYOUT, genomes)
    assert len(voters.unique_boxes) == 2  # the first two share their box
    votes = voters.votes(_library(), _frame(1.0))
    # the first two see road: left; the third sees none, and its flipped net says left too
    assert votes.tolist() == [1, 1, 1]
    assert vote_share(votes, 1) == 1.0
    genomes[2, w:] = [0, 0]  # now it sees the road as well: its flipped net says right
    assert Voters.of(LAYOUT, genomes).votes(_library(), _frame(1.0)).tolist() == [1, 1, 2]
    assert vote_share([1, 1, 2], 1) == pytest.approx(2 / 3)


def test_familiarity_is_distance_against_the_cases_own_spread() -> None:
    cases = np.array([[0.0], [0.1], [0.2], [0.3]], np.float32)  # nearest neighbours 0.1 apart
    familiar = Familiar.of([0, 0], cases)
    assert familiar is not None
    assert familiar.typical == pytest.approx(0.1)
    assert familiar.familiarity([0.15]) == 1.0  # closer than cases are to each other
    assert familiar.familiarity([0.5]) == pytest.approx(0.5)  # twice as far: 0.5
    assert familiar.familiarity([1.3]) == pytest.approx(0.1)
    assert familiar.with_case([1.3]).familiarity([1.3]) == 1.0
    assert Familiar.of([0, 0], cases[:1]) is None


def test_combined_is_the_mean_and_a_missing_signal_is_sure() -> None:
    c = Confidence(0.2, 0.6, None)
    assert c.value("combined") == pytest.approx(0.4)
    assert not c.sure("margin", 0.3)
    assert c.sure("agreement", 0.5)
    assert c.sure("novelty", 0.99)  # no case values: nothing says the frame is new
    status = c.as_status("combined", 0.5)
    assert status["sure"] is False and status["value"] == pytest.approx(0.4)


def test_judge_gives_the_controllers_own_outputs_and_all_signals() -> None:
    controller = Controller(LAYOUT, np.array([0, 0]), _weights(1), _library(), 0.25)
    w = n_weights(1)
    genomes = np.zeros((2, w + 2))
    genomes[0, :w], genomes[1, :w] = _weights(1), _weights(-1)
    cases = np.array([[0.0], [0.05], [0.95], [1.0]], np.float32)
    judge = Judge(controller, Voters.of(LAYOUT, genomes), Familiar.of([0, 0], cases))
    for share in (0.0, 0.5, 1.0):
        frame = _frame(share)
        a = judge.assess(frame)
        assert np.array_equal(a.outputs, controller.outputs(frame))
        assert a.votes is not None and a.votes.tolist()[0] == int(np.argmax(a.outputs))
    sure = judge.assess(_frame(1.0))
    assert sure.familiarity == 1.0 and sure.confidence(1).agreement == 0.5
    new = judge.assess(_frame(0.5))  # half road: half way between the cases
    assert new.familiarity is not None and new.familiarity < 0.2
    assert new.confidence(0).margin < sure.confidence(1).margin
    other = Controller(LAYOUT, np.array([3, 3]), _weights(1), _library(), 0.25)
    assert Judge(other, None, judge.familiar).assess(_frame(1.0)).familiarity is None  # other regions


def test_box_values_are_algorithm_1s_and_known_boxes_are_not_computed_again() -> None:
    rng = np.random.default_rng(3)
    frame = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    frame[100:300, 200:400] = ROAD
    library = _library()
    layout = RegionLayout.parse("fixed10")
    boxes = layout.boxes(layout.random_coords(rng, 1)[0])
    assert np.allclose(box_values(library, frame, boxes), library.region_probabilities(frame, boxes),
                       rtol=0, atol=1e-6)
    w = n_weights(1)
    genomes = np.zeros((1, w + 2))
    genomes[0, :w] = _weights(1)
    voters = Voters.of(LAYOUT, genomes)
    road = _frame(1.0)
    assert voters.votes(library, road).tolist() == [1]  # road in its box: left
    known = (np.array([[0, 0, 120, 80]]), np.array([0.0]))  # told the box holds no road
    assert voters.votes(library, road, known=known).tolist() == [2]  # so it is not computed again


def test_a_controller_of_its_own_kind_decides_by_its_own_outputs() -> None:
    class Fixed(Controller):
        def outputs(self, frame_bgr: np.ndarray) -> np.ndarray:
            return np.array([0.0, 0.0, 1.0])

    fixed = Fixed(LAYOUT, np.array([0, 0]), _weights(1), _library(), 0.25)
    a = Judge(fixed).assess(_frame(1.0))
    assert a.outputs.tolist() == [0.0, 0.0, 1.0] and a.confidence(2).margin == 1.0
