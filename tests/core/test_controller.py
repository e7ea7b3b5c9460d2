"""The controller: decisions from evolved regions, JSON round trip, schema errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from roverd.core.commands import Command
from roverd.core.controller import Controller
from roverd.core.net import n_weights
from roverd.core.regions import RegionLayout
from roverd.core.vision import RoadLibrary
from roverd.errors import StateError


def make_controller() -> Controller:
    library = RoadLibrary()
    library.add_patch(np.full((50, 50, 3), (200, 150, 70), np.uint8))
    weights = np.zeros(n_weights(1))
    # hidden node 0 follows the single region; output left follows hidden 0, right its inverse
    weights[0] = 10.0
    weights[3] = -5.0  # hidden bias 0
    weights[6 + 3 * 1 + 0] = 10.0  # output left <- hidden 0
    weights[6 + 3 * 2 + 0] = -10.0  # output right <- hidden 0
    weights[-3:] = [0.0, -5.0, 5.0]
    return Controller(RegionLayout.parse("fixed1"), np.array([0, 0]), weights, library, 0.25, {"seed": 1})


def test_decides_from_its_region() -> None:
    controller = make_controller()
    road = np.zeros((480, 640, 3), np.uint8)
    road[:80, :120] = (200, 150, 70)
    assert controller.decide(road) == Command.LEFT
    assert controller.decide(np.zeros((480, 640, 3), np.uint8)) == Command.RIGHT
    assert controller.boxes.tolist() == [[0, 0, 120, 80]]


def test_json_round_trip_is_exact() -> None:
    controller = make_controller()
    again = Controller.from_json(controller.to_json())
    np.testing.assert_array_equal(again.weights, controller.weights)
    np.testing.assert_array_equal(again.library.histograms, controller.library.histograms)
    assert again.provenance == {"seed": 1}
    assert again.fitness == 0.25
    frame = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    np.testing.assert_array_equal(again.outputs(frame), controller.outputs(frame))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(version=2), "version"),
        (lambda d: d.update(weights=[0.0]), "weights"),
        (lambda d: d.update(layout="blob3"), "blob3"),
        (lambda d: d.update(histograms_b64="***"), "controller.json"),
        (lambda d: d.update(surprise=1), "surprise"),
        (lambda d: d.pop("coords"), "coords"),
    ],
)
def test_bad_json_names_the_field(edit: object, message: str) -> None:
    data = json.loads(make_controller().to_json())
    edit(data)  # type: ignore[operator]
    with pytest.raises(StateError, match=message):
        Controller.from_json(json.dumps(data), source="controller.json")
