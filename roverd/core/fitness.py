"""Algorithm 2: the fitness of nets' outputs on the training cases (0 is perfect, minimised)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from roverd.errors import InputError

Array = npt.NDArray[np.float64]
MARGIN = 0.4
CATEGORIES = 3



def fitness_batch(outputs: npt.ArrayLike, labels: npt.ArrayLike) -> Array:
    """Algorithm 2 for P nets at once: outputs (P, C, 3), labels (C,) -> fitness (P,), minimised.

    For every case, each of the two other outputs adds 0.5 / N_cat when the expected output
    leads it by at least 0.4, and proportionally less (or a penalty) otherwise; fitness is
    1 - sum / 3. Every command weighs the same whatever its case count.
    """
    out = np.asarray(outputs)
    if out.ndim != 3 or out.shape[2] != CATEGORIES:
        raise InputError(f"outputs: expected (P, C, 3), got {out.shape}")
    return fitness_columns(out.transpose(0, 2, 1), labels)


def fitness_columns(
    outputs: npt.ArrayLike, labels: npt.ArrayLike, scratch: tuple[Array, Array] | None = None
) -> Array:
    """`fitness_batch` of outputs laid out by column, (P, 3, C), as evolution computes them.

    `scratch`, float64 arrays of shapes (P, 3, C) and (2, P, C), holds the temporaries, so a
    generation allocates nothing of the cases' size.
    """
    out = np.asarray(outputs)
    lab = np.asarray(labels)
    if out.ndim != 3 or out.shape[1] != CATEGORIES:
        raise InputError(f"outputs: expected (P, 3, C), got {out.shape}")
    p, _, c = out.shape
    if lab.shape != (c,):
        raise InputError(f"labels: expected ({c},) to match outputs, got {lab.shape}")
    if lab.size and (lab.min() < 0 or lab.max() >= CATEGORIES):
        raise InputError("labels: commands must be 0 (forward), 1 (left) or 2 (right)")
    lab = lab.astype(np.int64)
    if scratch is None or scratch[0].shape != out.shape or scratch[1].shape != (2, p, c):
        scratch = (np.empty(out.shape), np.empty((2, p, c)))
    lead, (win, credit) = scratch[0], scratch[1]
    np.copyto(lead, out)
    np.take(lead.reshape(p, CATEGORIES * c), lab * c + np.arange(c), axis=1, out=win, mode="clip")  # (P, C)
    # the lead over the expected output itself is exactly 0, so it earns no credit
    np.subtract(win[:, None, :], lead, out=lead)
    np.divide(lead, MARGIN, out=lead)
    np.minimum(lead, 1.0, out=lead).sum(axis=1, out=credit)  # (P, C), halved below
    counts = np.bincount(lab, minlength=CATEGORIES).astype(np.float64)
    weight = 0.5 / counts[lab]
    return np.asarray(1.0 - (credit @ weight) / CATEGORIES, dtype=np.float64)


def fitness(outputs: npt.ArrayLike, labels: npt.ArrayLike) -> float:
    """Algorithm 2 for one net: outputs (C, 3), labels (C,) -> fitness (0 is perfect)."""
    out = np.asarray(outputs, dtype=np.float64)
    if out.ndim != 2:
        raise InputError(f"outputs: expected (C, 3), got {out.shape}")
    return float(fitness_batch(out[None], labels)[0])
