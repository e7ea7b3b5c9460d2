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
    out = np.asarray(outputs, dtype=np.float64)
    lab = np.asarray(labels)
    if out.ndim != 3 or out.shape[2] != CATEGORIES:
        raise InputError(f"outputs: expected (P, C, 3), got {out.shape}")
    if lab.shape != (out.shape[1],):
        raise InputError(f"labels: expected ({out.shape[1]},) to match outputs, got {lab.shape}")
    if lab.size and (lab.min() < 0 or lab.max() >= CATEGORIES):
        raise InputError("labels: commands must be 0 (forward), 1 (left) or 2 (right)")
    lab = lab.astype(np.int64)
    win = np.take_along_axis(out, lab[None, :, None], axis=2)  # (P, C, 1)
    lead = win - out  # zero at the expected output itself
    credit = 0.5 * np.minimum(lead / MARGIN, 1.0)
    credit[:, np.arange(lab.size), lab] = 0.0
    per_case = credit.sum(axis=2)  # (P, C)
    counts = np.bincount(lab, minlength=CATEGORIES).astype(np.float64)
    weight = 1.0 / counts[lab]
    return np.asarray(1.0 - (per_case * weight[None, :]).sum(axis=1) / CATEGORIES, dtype=np.float64)


def fitness(outputs: npt.ArrayLike, labels: npt.ArrayLike) -> float:
    """Algorithm 2 for one net: outputs (C, 3), labels (C,) -> fitness (0 is perfect)."""
    out = np.asarray(outputs, dtype=np.float64)
    if out.ndim != 2:
        raise InputError(f"outputs: expected (C, 3), got {out.shape}")
    return float(fitness_batch(out[None], labels)[0])
