"""The controller's 3-layer net: n inputs, 3 hidden, 3 outputs (forward, left, right), sigmoid.

Weights are one flat vector per individual, laid out as: input->hidden (3 x n, row per
hidden node), hidden biases (3), hidden->output (3 x 3, row per output), output biases (3);
3n + 15 in all (111 for 32 regions, 45 for 10).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from roverd.errors import InputError

HIDDEN = 3
OUTPUTS = 3
Array = npt.NDArray[np.floating]


def n_weights(n_inputs: int) -> int:
    """Weight count of an n-3-3 net with biases: 3n + 9 + 6."""
    return HIDDEN * n_inputs + HIDDEN + OUTPUTS * HIDDEN + OUTPUTS


def n_inputs_for(weight_count: int) -> int:
    """The input count whose net has `weight_count` weights."""
    n, rest = divmod(weight_count - (HIDDEN + OUTPUTS * HIDDEN + OUTPUTS), HIDDEN)
    if rest or n < 1:
        raise InputError(f"{weight_count} weights do not form an n-3-3 net (need 3n + 15)")
    return n


class Layers(NamedTuple):
    """A batch of nets as matrices: w1 (P, 3, n), b1 (P, 3), w2 (P, 3, 3), b2 (P, 3)."""

    w1: Array
    b1: Array
    w2: Array
    b2: Array


def unpack(weights: Array, n_inputs: int) -> Layers:
    """Split (P, W) flat weights into layer matrices (views, no copy)."""
    p = weights.shape[0]
    a = HIDDEN * n_inputs
    b = a + HIDDEN
    c = b + OUTPUTS * HIDDEN
    return Layers(
        weights[:, :a].reshape(p, HIDDEN, n_inputs),
        weights[:, a:b],
        weights[:, b:c].reshape(p, OUTPUTS, HIDDEN),
        weights[:, c : c + OUTPUTS],
    )


def sigmoid(x: Array) -> Array:
    """The logistic function, computed without overflow warnings."""
    return np.asarray(0.5 * (1.0 + np.tanh(0.5 * x)), dtype=x.dtype)


def _sigmoid_in_place(x: Array) -> Array:
    """`sigmoid(x)` written into `x` (the same operations, so the same numbers, no scratch)."""
    np.multiply(x, 0.5, out=x)
    np.tanh(x, out=x)
    np.add(x, 1.0, out=x)
    np.multiply(x, 0.5, out=x)
    return x


def forward_hidden(weights: Array, inputs: Array) -> tuple[Array, Array]:
    """Hidden and output activations: weights (P, W), inputs (P, C, n) -> (P, C, 3) twice."""
    if weights.ndim != 2 or inputs.ndim != 3 or inputs.shape[0] != weights.shape[0]:
        raise InputError(
            f"forward: weights must be (P, W) and inputs (P, C, n); got {weights.shape} and {inputs.shape}"
        )
    n = inputs.shape[2]
    if weights.shape[1] != n_weights(n):
        raise InputError(f"forward: {n} inputs need {n_weights(n)} weights, got {weights.shape[1]}")
    layers = unpack(weights, n)
    hidden = sigmoid(inputs @ layers.w1.transpose(0, 2, 1) + layers.b1[:, None, :])
    outputs = sigmoid(hidden @ layers.w2.transpose(0, 2, 1) + layers.b2[:, None, :])
    return hidden, outputs


def forward_columns(
    weights: Array, inputs: Array, out: tuple[Array, Array] | None = None
) -> Array:
    """Outputs (P, 3, C) of P nets on C cases laid out by column: inputs (P, n, C), or (n, C)
    shared by every net. The same net as `forward`, shaped for evolution: a generation's
    matrix products are (3 x n) @ (n x C), and the activations are computed in place, into
    `out` (two (P, 3, C) arrays of the inputs' dtype: the hidden layer's, the outputs') when
    given, so a generation allocates nothing of the cases' size."""
    shared = inputs.ndim == 2
    if weights.ndim != 2 or inputs.ndim not in (2, 3) or (not shared and inputs.shape[0] != weights.shape[0]):
        raise InputError(
            f"forward: weights must be (P, W) and inputs (P, n, C) or (n, C); got {weights.shape} "
            f"and {inputs.shape}"
        )
    n = inputs.shape[-2]
    if weights.shape[1] != n_weights(n):
        raise InputError(f"forward: {n} inputs need {n_weights(n)} weights, got {weights.shape[1]}")
    layers = unpack(weights, n)
    hidden, outputs = out if out is not None else (None, None)
    hidden = np.matmul(layers.w1, inputs, out=hidden)
    hidden += layers.b1[:, :, None]
    _sigmoid_in_place(hidden)
    outputs = np.matmul(layers.w2, hidden, out=outputs)
    outputs += layers.b2[:, :, None]
    return _sigmoid_in_place(outputs)


def forward(weights: Array, inputs: Array) -> Array:
    """Outputs (P, C, 3) of P nets on C cases each; columns are (forward, left, right)."""
    return forward_hidden(weights, inputs)[1]


def forward_one(weights: Array, inputs: Array) -> Array:
    """Outputs (3,) of one net on one input vector (n,)."""
    w = np.asarray(weights, dtype=np.float64)[None, :]
    x = np.asarray(inputs, dtype=np.float64)[None, None, :]
    out: Array = forward(w, x)[0, 0]
    return out


def backprop(
    weights: Array, inputs: Array, labels: npt.NDArray[np.int64], iterations: int, rate: float
) -> npt.NDArray[np.float64]:
    """Train P nets by full-batch gradient descent on squared error to one-hot targets.

    Returns the trained (P, W) weights; the thesis's backpropagation variant (4.3.5).
    """
    w = np.array(weights, dtype=np.float64, copy=True)
    x = np.asarray(inputs, dtype=np.float64)
    n, cases = x.shape[2], x.shape[1]
    target = np.eye(OUTPUTS)[labels][None, :, :]
    layers = unpack(w, n)
    for _ in range(iterations):
        hidden, out = forward_hidden(w, x)
        d_out = (out - target) * out * (1.0 - out) / cases
        d_hidden = (d_out @ layers.w2) * hidden * (1.0 - hidden)
        layers.w2[...] -= rate * (d_out.transpose(0, 2, 1) @ hidden)
        layers.b2[...] -= rate * d_out.sum(axis=1)
        layers.w1[...] -= rate * (d_hidden.transpose(0, 2, 1) @ x)
        layers.b1[...] -= rate * d_hidden.sum(axis=1)
    return w
