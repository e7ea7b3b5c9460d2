"""A stored controller whose numbers are not finite is refused (it would always say forward)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from roverd.core.controller import Controller
from roverd.core.net import n_weights
from roverd.core.regions import RegionLayout
from roverd.core.vision import RoadLibrary
from roverd.errors import StateError


def _controller_json() -> dict[str, object]:
    library = RoadLibrary()
    library.add_patch(np.full((50, 50, 3), (200, 150, 70), np.uint8))
    weights = np.linspace(-1.0, 1.0, n_weights(1))
    controller = Controller(RegionLayout.parse("fixed1"), np.array([0, 0]), weights, library, 0.25)
    data: dict[str, object] = json.loads(controller.to_json())
    return data


@pytest.mark.parametrize(
    ("field", "value"),
    [("weights", "nan"), ("weights", "inf"), ("fitness", "nan"), ("fitness", "-inf")],
)
def test_non_finite_numbers_are_refused_with_the_field_named(field: str, value: str) -> None:
    data = _controller_json()
    if field == "weights":
        weights = list(data["weights"])  # type: ignore[call-overload]
        weights[2] = float(value)
        data["weights"] = weights
    else:
        data[field] = float(value)
    with pytest.raises(StateError, match=f"controller.json: {field}"):
        Controller.from_json(json.dumps(data), source="controller.json")
