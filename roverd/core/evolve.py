"""Evolution of regions and net weights: Algorithm 2's fitness and a seeded generational GA.

The GA is ask/tell over numpy arrays (population x genes) with an injected
`numpy.random.Generator`; the same seed gives the same run bit for bit. A genome is
`<weights..., x1, y1, ..., xn, yn>` as in the thesis. Fitness is minimised.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt

from roverd.core.cases import CaseTable, CaseValues, RegionValues
from roverd.core.net import backprop, forward, n_weights
from roverd.core.regions import GRID_H, GRID_W, RegionLayout
from roverd.errors import InputError

if TYPE_CHECKING:
    from roverd.core.controller import Controller
    from roverd.core.vision import RoadLibrary

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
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


@dataclass(frozen=True)
class GAParams:
    """The GA's settings; defaults are the thesis's (Tables 4.1 and 4.3)."""

    population: int = 75
    tournament: int = 3
    mutation_rate: float = 0.2
    mutation_step: float = 0.1
    coordinate_step: int = 2
    elitism: int = 2
    weight_init: float = 1.0
    weights: Literal["evolve", "backprop"] = "evolve"
    backprop_iterations: int = 40
    backprop_rate: float = 0.5
    optimiser: Literal["ga", "self_adaptive"] = "ga"

    def __post_init__(self) -> None:
        if self.population < max(self.tournament, self.elitism + 1, 2):
            raise InputError(
                f"population {self.population} too small for tournament {self.tournament} "
                f"and elitism {self.elitism}"
            )
        if self.tournament < 2:
            raise InputError(f"tournament {self.tournament}: two parents need a tournament of >= 2")

    @classmethod
    def from_config(cls, config: Any) -> GAParams:
        """From an EvolutionConfig-like object (attributes of the same names)."""
        names = cls.__dataclass_fields__
        return cls(**{name: getattr(config, name) for name in names if hasattr(config, name)})


@dataclass(frozen=True)
class GenerationReport:
    """Progress of one generation."""

    generation: int
    best_fitness: float
    mean_fitness: float


# Self-adaptive weight steps: each individual's step lives in [STEP_MIN, STEP_MAX] and is
# multiplied by exp(TAU * N(0, 1)) in every child (Schwefel's 1/sqrt(n) rule uses n ~ 45).
STEP_MIN, STEP_MAX, TAU = 0.01, 2.0, 0.15


class GeneticAlgorithm:
    """Generational GA as ask/tell: tournament of 3, the two best are parents, uniform crossover,
    per-gene mutation, elitism. Fitness starts at 0.0, so the first selection is random.

    `optimiser="ga"` mutates a weight by U[-mutation_step, mutation_step] (the thesis);
    `"self_adaptive"` gives each individual its own step, inherited from its first parent
    and perturbed log-normally, and mutates by N(0, step): steps that make better children
    spread through the population (an evolution strategy's self-adaptation).
    """

    def __init__(self, layout: RegionLayout, params: GAParams, rng: np.random.Generator) -> None:
        self.layout = layout
        self.params = params
        self.rng = rng
        self.n_weights = n_weights(layout.n)
        self.n_genes = self.n_weights + layout.n_coord_genes
        p = params.population
        weights = rng.uniform(-params.weight_init, params.weight_init, size=(p, self.n_weights))
        coords = layout.random_coords(rng, p).astype(np.float64)
        self.population: Array = np.concatenate([weights, coords], axis=1)
        self.fitness: Array = np.zeros(p)
        self.steps: Array = np.full(p, params.mutation_step)
        self._asked_steps: Array = self.steps
        self._coord_max = np.tile([GRID_W - 1, GRID_H - 1], layout.n_coord_genes // 2)

    def ask(self) -> Array:
        """The next generation (P, genes): the elite copied, the rest bred by tournament."""
        p, rng = self.params, self.rng
        order = np.argsort(self.fitness, kind="stable")
        elite = self.population[order[: p.elitism]]
        m = p.population - p.elitism
        contestants = rng.integers(0, p.population, size=(m, p.tournament))
        ranked = np.argsort(self.fitness[contestants], axis=1, kind="stable")
        first = np.take_along_axis(contestants, ranked[:, :1], axis=1)[:, 0]
        second = np.take_along_axis(contestants, ranked[:, 1:2], axis=1)[:, 0]
        take_first = rng.random((m, self.n_genes)) < 0.5
        children = np.where(take_first, self.population[first], self.population[second])
        steps = self.steps[first]
        if p.optimiser == "self_adaptive":
            steps = np.clip(steps * np.exp(TAU * rng.standard_normal(m)), STEP_MIN, STEP_MAX)
        self._mutate(children, steps)
        self._asked_steps = np.concatenate([self.steps[order[: p.elitism]], steps])
        return np.concatenate([elite, children], axis=0)

    def _mutate(self, children: Array, steps: Array) -> None:
        p, rng, w = self.params, self.rng, self.n_weights
        hit = rng.random(children.shape) < p.mutation_rate
        if p.optimiser == "self_adaptive":
            noise = rng.standard_normal((children.shape[0], w)) * steps[:, None]
        else:
            noise = rng.uniform(-p.mutation_step, p.mutation_step, size=(children.shape[0], w))
        children[:, :w] += np.where(hit[:, :w], noise, 0.0)
        if self.layout.n_coord_genes:
            step = p.coordinate_step
            moves = rng.integers(1, step + 1, size=(children.shape[0], self.layout.n_coord_genes))
            moves *= rng.choice(np.array([-1, 1]), size=moves.shape)
            coords = children[:, w:] + np.where(hit[:, w:], moves, 0)
            children[:, w:] = np.clip(coords, 0, self._coord_max)

    def tell(self, population: Array, fitness: Array) -> None:
        """Adopt an evaluated generation."""
        if population.shape != self.population.shape or fitness.shape != (population.shape[0],):
            raise InputError(
                f"tell: expected population {self.population.shape} and fitness ({population.shape[0]},)"
            )
        self.population = population
        self.fitness = fitness
        if self._asked_steps.shape == fitness.shape:
            self.steps = self._asked_steps


@dataclass
class Evolution:
    """A GA bound to a case table: `run(generations)` evolves, `best` is the current best.

    Picklable, so a process pool can run chunks of generations and send it back.
    """

    layout: RegionLayout
    params: GAParams
    table: CaseTable | CaseValues  # CaseValues: the box values already taken (workers)
    rng: np.random.Generator
    generation: int = 0
    history: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.ga = GeneticAlgorithm(self.layout, self.params, self.rng)
        self._values = self._values_of(self.table)
        self._evaluated = False

    def _values_of(self, table: CaseTable | CaseValues) -> RegionValues:
        if isinstance(table, CaseValues):
            if table.values.layout != self.layout:
                raise InputError(f"case values are for {table.values.layout.name}, not {self.layout.name}")
            return table.values
        return RegionValues(table, self.layout)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        del state["_values"]  # rebuilt from the table on arrival; it can be tens of MB
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._values = self._values_of(self.table)

    def set_table(self, table: CaseTable | CaseValues) -> None:
        """New cases arrived: evaluate on them from now on (the current generation is rescored)."""
        self.table = table
        self._values = self._values_of(table)
        if self._evaluated:
            population, scores = self.evaluate(self.ga.population)
            self.ga.tell(population, scores)

    def evaluate(self, population: Array) -> tuple[Array, Array]:
        """Fitness of each genome; the backprop variant also returns its trained weights."""
        w = self.ga.n_weights
        inputs = self._values.inputs(population[:, w:])
        weights = population[:, :w]
        if self.params.weights == "backprop":
            weights = backprop(
                weights, inputs, self.table.labels, self.params.backprop_iterations, self.params.backprop_rate
            )
            population = np.concatenate([weights, population[:, w:]], axis=1)
        outputs = forward(weights.astype(np.float32), inputs)
        return population, fitness_batch(outputs, self.table.labels)

    def run(
        self, generations: int, on_generation: Callable[[GenerationReport], None] | None = None
    ) -> list[GenerationReport]:
        """Evolve `generations` more generations; returns one report per generation."""
        reports = []
        for _ in range(generations):
            population, scores = self.evaluate(self.ga.ask())
            self.ga.tell(population, scores)
            self._evaluated = True
            self.generation += 1
            best = float(scores.min())
            self.history.append(best)
            report = GenerationReport(self.generation, best, float(scores.mean()))
            reports.append(report)
            if on_generation is not None:
                on_generation(report)
        return reports

    @property
    def best(self) -> tuple[Array, float]:
        """The best genome of the current generation and its fitness (1.0 before any generation)."""
        if not self._evaluated:
            return self.ga.population[0].copy(), 1.0
        i = int(np.argmin(self.ga.fitness))
        return self.ga.population[i].copy(), float(self.ga.fitness[i])

    def controller(self, library: RoadLibrary, provenance: dict[str, Any] | None = None) -> Controller:
        """The current best as a Controller that can drive."""
        from roverd.core.controller import Controller

        if self.table.fingerprint and library.fingerprint() != self.table.fingerprint:
            raise InputError(
                "library: this is not the road library the case table was built from (its "
                "fingerprint differs); pass the library given to cases.table(), or rebuild the "
                "table with this one and evolve on it"
            )
        genome, score = self.best
        w = self.ga.n_weights
        info = {"generation": self.generation, "layout": self.layout.name, **(provenance or {})}
        return Controller(
            layout=self.layout,
            coords=np.rint(genome[w:]).astype(np.int64),
            weights=genome[:w].astype(np.float64),
            library=library.copy(),
            fitness=score,
            provenance=info,
        )
