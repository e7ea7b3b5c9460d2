"""How sure a decision is: output margin, the best few's vote, familiarity against the cases; pure.

Three signals, each scaled to 0..1 (1: sure), and their mean (`combined`):

- **margin**: the winning output minus the runner-up (the outputs are sigmoids, so 0..1). A
  net that puts two commands level does not know which.
- **agreement**: the share of the lineage's best few nets (`Voters`, each with its own
  regions and weights) whose argmax is the command chosen. Nets that fit the same cases
  equally well but disagree on a frame have not been taught that frame.
- **novelty**, as a familiarity: the distance from the frame's region values (under the
  controller's regions) to the nearest case's, against the cases' own spread (the median
  distance from a case to its nearest other case): `min(1, typical / nearest)`. A frame as
  close to some case as the cases are to each other scores 1; one twice as far, 0.5.

A signal that cannot be had (no lineage to vote, no case values for these regions) is None,
and a decision is then sure by it (`Confidence.sure`): asking needs evidence of doubt.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal, TypeAlias

import numpy as np
import numpy.typing as npt

from roverd.core.controller import Controller
from roverd.core.net import forward, n_weights
from roverd.core.regions import RegionLayout
from roverd.core.vision import ImageArray, RoadLibrary
from roverd.errors import InputError

Signal: TypeAlias = Literal["margin", "agreement", "novelty", "combined"]
SIGNALS: tuple[Signal, ...] = ("margin", "agreement", "novelty", "combined")
# The signals that read the best few's vote: the vote costs a product per voter and their
# boxes (35 distinct for fixed10's 5), so a decision judged by another signal goes without it.
VOTING_SIGNALS: frozenset[Signal] = frozenset({"agreement", "combined"})
FloatArray = npt.NDArray[np.float64]


def output_margin(outputs: npt.ArrayLike) -> float:
    """The largest output minus the second largest (0 for a tie)."""
    out = np.sort(np.asarray(outputs, dtype=np.float64).ravel())
    if out.size < 2:
        raise InputError(f"outputs: need at least two, got {out.size}")
    return float(out[-1] - out[-2])


def best_genomes(population: npt.ArrayLike, fitness: npt.ArrayLike, k: int) -> FloatArray:
    """The `k` genomes of lowest fitness (the best; fitness is an error), best first."""
    pop = np.asarray(population, dtype=np.float64)
    fit = np.asarray(fitness, dtype=np.float64)
    if pop.ndim != 2 or fit.shape != (pop.shape[0],):
        raise InputError(f"population {pop.shape} and fitness {fit.shape} do not match")
    if k < 1:
        raise InputError(f"voters {k}: must be >= 1")
    return pop[np.argsort(fit, kind="stable")[:k]]


@dataclass(frozen=True)
class Voters:
    """The best few nets of a lineage: each its own boxes and weights. A frame's region values
    are computed once per distinct box, however many nets look at it (`index`)."""

    layout: RegionLayout
    weights: FloatArray  # (k, n_weights)
    unique_boxes: npt.NDArray[np.int32]  # (u, 4)
    index: npt.NDArray[np.int64]  # (k, n): each net's boxes as rows of unique_boxes

    @classmethod
    def of(cls, layout: RegionLayout, genomes: npt.ArrayLike) -> Voters:
        """Voters of genomes laid out as evolution's (weights, then coordinate genes)."""
        g = np.asarray(genomes, dtype=np.float64)
        w = n_weights(layout.n)
        if g.ndim != 2 or g.shape[1] != w + layout.n_coord_genes or len(g) == 0:
            raise InputError(f"genomes {g.shape}: layout {layout.name} needs (k, {w + layout.n_coord_genes})")
        boxes = np.stack([layout.boxes(np.rint(row[w:]).astype(np.int64)) for row in g])
        unique, inverse = np.unique(boxes.reshape(-1, 4), axis=0, return_inverse=True)
        return cls(layout, g[:, :w].copy(), unique.astype(np.int32),
                   np.asarray(inverse, dtype=np.int64).reshape(len(g), layout.n))

    def __len__(self) -> int:
        return int(self.weights.shape[0])

    def votes(
        self, library: RoadLibrary, frame_bgr: ImageArray,
        known: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
        models: npt.NDArray[np.float32] | None = None,
    ) -> npt.NDArray[np.int64]:
        """Each net's command (0 forward, 1 left, 2 right) on one frame; `known`: boxes whose
        values are had already (the controller's, and its region values), not computed again;
        `models`: `library.models()`, when the caller keeps them."""
        values = np.full(len(self.unique_boxes), np.nan)
        if known is not None:
            boxes, had = np.asarray(known[0]), np.asarray(known[1], dtype=np.float64)
            same = (self.unique_boxes[:, None, :] == boxes[None, :, :]).all(axis=2)  # (u, known)
            found = same.any(axis=1)
            values[found] = had[same.argmax(axis=1)[found]]
        todo = np.flatnonzero(np.isnan(values))
        if todo.size:
            values[todo] = box_values(library, frame_bgr, self.unique_boxes[todo], models)
        inputs = values[self.index][:, None, :]  # (k, 1, n)
        return np.asarray(np.argmax(forward(self.weights, inputs)[:, 0], axis=1), dtype=np.int64)


def box_values(library: RoadLibrary, frame_bgr: ImageArray, boxes: npt.ArrayLike,
               models: npt.NDArray[np.float32] | None = None) -> FloatArray:
    """`RoadLibrary.region_probabilities` of many boxes, as float64; `models`: `library.models()`,
    when the caller keeps them."""
    return np.asarray(library.region_probabilities(frame_bgr, boxes, models), dtype=np.float64)


def vote_share(votes: npt.ArrayLike, chosen: int) -> float:
    """The share of `votes` that are `chosen`."""
    v = np.asarray(votes)
    if v.size == 0:
        raise InputError("votes: none")
    return float(np.mean(v == int(chosen)))


@dataclass(frozen=True)
class Familiar:
    """The cases' region values under one controller's boxes (`coords`), and their spread."""

    coords: npt.NDArray[np.int64]
    inputs: npt.NDArray[np.float32]  # (C, n)
    typical: float  # the median distance from a case to its nearest other case

    @classmethod
    def of(cls, coords: npt.ArrayLike, inputs: npt.ArrayLike) -> Familiar | None:
        """From the cases' values (None with fewer than two cases or no spread at all)."""
        x = np.asarray(inputs, dtype=np.float32)
        if x.ndim != 2 or len(x) < 2:
            return None
        return cls(np.asarray(coords, dtype=np.int64).copy(), x, _typical(x))

    def matches(self, controller: Controller) -> bool:
        """Whether these are values under `controller`'s regions."""
        return self.coords.shape == controller.coords.shape and bool(np.all(self.coords == controller.coords))

    def nearest(self, values: npt.ArrayLike) -> float:
        """The distance from `values` (n,) to the nearest case's."""
        v = np.asarray(values, dtype=np.float32).ravel()
        if v.shape != (self.inputs.shape[1],):
            raise InputError(f"values {v.shape}: the cases have {self.inputs.shape[1]} regions")
        return float(np.sqrt(((self.inputs - v) ** 2).sum(axis=1).min()))

    def familiarity(self, values: npt.ArrayLike) -> float:
        """`min(1, typical / nearest)`: 1 when as close to a case as the cases are to each other."""
        nearest = self.nearest(values)
        return 1.0 if nearest <= self.typical else self.typical / nearest

    def with_case(self, values: npt.ArrayLike) -> Familiar:
        """These values and one more case's (a case just stored, before evolution sends more)."""
        x = np.vstack([self.inputs, np.asarray(values, dtype=np.float32).reshape(1, -1)])
        return Familiar(self.coords, x, self.typical)


def _typical(x: npt.NDArray[np.float32], block: int = 256) -> float:
    """The median nearest-other-row distance of `x`, over rows with a positive one (a case and
    its exact copy say nothing of the spread); a small floor when every row is the same."""
    nearest = np.empty(len(x), dtype=np.float64)
    for start in range(0, len(x), block):
        d = ((x[start:start + block, None, :] - x[None, :, :]) ** 2).sum(axis=2)
        for i in range(d.shape[0]):
            d[i, start + i] = np.inf
        nearest[start:start + block] = np.sqrt(d.min(axis=1))
    positive = nearest[nearest > 0]
    return float(np.median(positive)) if positive.size else 1e-6


@dataclass(frozen=True)
class Confidence:
    """A decision's signals, each 0..1 (1: sure) or None when it cannot be had."""

    margin: float
    agreement: float | None = None
    familiarity: float | None = None

    def value(self, signal: Signal) -> float | None:
        """The chosen signal's value; `combined` is the mean of those there are."""
        if signal == "margin":
            return self.margin
        if signal == "agreement":
            return self.agreement
        if signal == "novelty":
            return self.familiarity
        if signal == "combined":
            there = [v for v in (self.margin, self.agreement, self.familiarity) if v is not None]
            return float(np.mean(there))
        raise InputError(f"signal {signal!r}: use one of {', '.join(SIGNALS)}")

    def sure(self, signal: Signal, threshold: float) -> bool:
        """Whether the decision is sure by `signal` at `threshold` (a missing signal: sure)."""
        value = self.value(signal)
        return value is None or value >= threshold

    def as_status(self, signal: Signal, threshold: float) -> dict[str, object]:
        """The status's `confidence`: the chosen signal, its value, whether sure, and all three."""
        value = self.value(signal)
        return {"signal": signal, "value": None if value is None else round(value, 3),
                "sure": self.sure(signal, threshold), "threshold": threshold,
                "margin": round(self.margin, 3),
                "agreement": None if self.agreement is None else round(self.agreement, 3),
                "familiarity": None if self.familiarity is None else round(self.familiarity, 3)}


@dataclass(frozen=True)
class Assessment:
    """One frame judged: the controller's outputs and region values, the voters' commands
    (None: no voters), the frame's familiarity (None: no case values for these regions) and
    the road ahead (`Controller.road_ahead`; None: not read)."""

    outputs: FloatArray
    values: npt.NDArray[np.float32]
    votes: npt.NDArray[np.int64] | None
    familiarity: float | None
    road_ahead: float | None = None

    def confidence(self, chosen: int) -> Confidence:
        """How sure the decision for `chosen` (the command the decider drives) is."""
        agreement = None if self.votes is None else vote_share(self.votes, chosen)
        return Confidence(output_margin(self.outputs), agreement, self.familiarity)


@dataclass(frozen=True)
class Judge:
    """What a decision is judged with: the controller, and the voters and case values there are;
    `road`: also read the road ahead (the decider's `turn_until_road`)."""

    controller: Controller
    voters: Voters | None = None
    familiar: Familiar | None = None
    road: bool = False

    @functools.cached_property
    def _models(self) -> npt.NDArray[np.float32]:
        """The controller's road models (its library never changes: a controller owns a copy)."""
        return self.controller.library.models()

    def assess(self, frame_bgr: ImageArray) -> Assessment:
        """The controller's outputs on one frame (exactly `Controller.outputs`), its region
        values, the voters' commands, the frame's familiarity and the road ahead: all a
        decision reads of the frame."""
        c = self.controller
        if getattr(c.outputs, "__func__", None) is Controller.outputs:  # the net on the values, once
            values = c.region_values(frame_bgr)
            outputs = np.asarray(forward(c.weights[None, :], values.astype(np.float64)[None, None, :])[0, 0],
                                 dtype=np.float64)
        else:  # a controller of its own kind (the simulator's rule-driven rover)
            outputs = np.asarray(c.outputs(frame_bgr), dtype=np.float64)
            wanted = self.voters is not None or self.familiar is not None
            values = c.region_values(frame_bgr) if wanted else np.zeros(0, dtype=np.float32)
        votes = None
        if self.voters is not None and self.voters.layout == c.layout:
            votes = self.voters.votes(c.library, frame_bgr, known=(c.boxes, values), models=self._models)
        familiarity = None
        if self.familiar is not None and self.familiar.matches(c):
            familiarity = self.familiar.familiarity(values)
        road_ahead = c.road_ahead(frame_bgr) if self.road else None
        return Assessment(outputs, values, votes, familiarity, road_ahead)
