"""The n-3-3 sigmoid net: weight count, batched forward, output order, backprop."""

from __future__ import annotations

import numpy as np
import pytest

from roverd.core.net import backprop, forward, forward_one, n_inputs_for, n_weights, unpack
from roverd.errors import InputError


@pytest.mark.parametrize(("n", "count"), [(32, 111), (5, 30), (10, 45), (2, 21)])
def test_weight_count_matches_thesis(n: int, count: int) -> None:
    assert n_weights(n) == count
    assert n_inputs_for(count) == n


def test_batched_forward_equals_per_individual_hand_computation() -> None:
    rng = np.random.default_rng(3)
    weights = rng.uniform(-1, 1, (4, n_weights(5)))
    inputs = rng.uniform(0, 1, (4, 7, 5))
    out = forward(weights, inputs)
    assert out.shape == (4, 7, 3)
    for p in range(4):
        w1, b1, w2, b2 = (a[p] for a in unpack(weights, 5))
        for c in range(7):
            hidden = 1 / (1 + np.exp(-(w1 @ inputs[p, c] + b1)))
            expected = 1 / (1 + np.exp(-(w2 @ hidden + b2)))
            np.testing.assert_allclose(out[p, c], expected, rtol=1e-12)
            np.testing.assert_allclose(forward_one(weights[p], inputs[p, c]), expected, rtol=1e-12)


def test_output_bias_selects_the_command() -> None:
    weights = np.zeros(n_weights(2))
    weights[-3:] = [0.0, 5.0, -5.0]  # output biases: forward, left, right
    out = forward_one(weights, np.array([0.3, 0.9]))
    assert int(np.argmax(out)) == 1


def test_shape_errors() -> None:
    with pytest.raises(InputError, match="need 21 weights"):
        forward(np.zeros((1, 20)), np.zeros((1, 3, 2)))
    with pytest.raises(InputError, match="3n"):
        n_inputs_for(17)


def test_backprop_reduces_squared_error() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (3, 30, 4))
    labels = (x[0, :, 0] > 0.5).astype(np.int64) + (x[0, :, 1] > 0.7).astype(np.int64)
    x[:] = x[0]
    w0 = rng.uniform(-1, 1, (3, n_weights(4)))
    target = np.eye(3)[labels]

    def error(w: np.ndarray) -> np.ndarray:
        return np.asarray(((forward(w, x) - target) ** 2).sum(axis=(1, 2)))

    trained = backprop(w0, x, labels, iterations=200, rate=2.0)
    assert np.all(error(trained) < error(w0))
