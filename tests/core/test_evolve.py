"""Algorithm 2's fitness and the GA: hand-computed cases, determinism, learning, grid bounds."""

from __future__ import annotations

import itertools
import pickle
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from roverd.core.cases import CaseTable
from roverd.core.evolve import Evolution, GAParams, ask, fitness, fitness_batch, initial_state
from roverd.core.regions import GRID_H, GRID_W, RegionLayout
from roverd.errors import InputError


def one_hot(labels: list[int], high: float = 0.9, low: float = 0.1) -> np.ndarray:
    out = np.full((len(labels), 3), low)
    out[np.arange(len(labels)), labels] = high
    return out


def test_all_correct_with_margin_is_zero() -> None:
    labels = [0, 1, 2, 0, 1, 2]
    assert fitness(one_hot(labels), labels) == pytest.approx(0.0, abs=1e-12)


def test_uniform_outputs_are_one() -> None:
    labels = [0, 1, 2, 2]
    assert fitness(np.full((4, 3), 0.5), labels) == pytest.approx(1.0)


def test_partial_margin_hand_computed() -> None:
    # one forward case, win 0.6, others 0.4 and 0.5: d = 0.2 -> 0.25, d = 0.1 -> 0.125
    # categories left/right absent; sum = 0.375, fitness = 1 - 0.375 / 3
    outputs = np.array([[0.6, 0.4, 0.5]])
    assert fitness(outputs, [0]) == pytest.approx(1 - 0.375 / 3)


def test_wrong_answers_are_penalised_beyond_uniform() -> None:
    labels = [0, 1, 2]
    wrong = one_hot([1, 2, 0])
    assert fitness(wrong, labels) > 1.0


def test_case_count_imbalance_does_not_change_a_commands_weight() -> None:
    # forward perfect, left and right uniform; 1 forward case or 20, the score is the same
    few = np.vstack([one_hot([0]), np.full((2, 3), 0.5)])
    many = np.vstack([one_hot([0] * 20), np.full((2, 3), 0.5)])
    assert fitness(few, [0, 1, 2]) == pytest.approx(fitness(many, [0] * 20 + [1, 2]))
    assert fitness(few, [0, 1, 2]) == pytest.approx(1 - 1 / 3)


def test_batched_fitness_equals_single() -> None:
    rng = np.random.default_rng(5)
    outputs = rng.uniform(0, 1, (6, 12, 3))
    labels = rng.integers(0, 3, 12)
    batch = fitness_batch(outputs, labels)
    assert batch.shape == (6,)
    for p in range(6):
        assert batch[p] == pytest.approx(fitness(outputs[p], labels))


def test_fitness_shape_errors() -> None:
    with pytest.raises(InputError, match="labels"):
        fitness(np.zeros((3, 3)), [0, 1])
    with pytest.raises(InputError, match="0 \\(forward\\)"):
        fitness(np.zeros((2, 3)), [0, 3])


def synthetic_table(rng: np.random.Generator, cases: int = 45) -> CaseTable:
    """Cases where the road value of cell column 20..25, rows 10..14 decides the command.

    value there ~0.1 -> right, ~0.5 -> forward, ~0.9 -> left; everywhere else noise.
    """
    labels = np.arange(cases) % 3
    level = np.array([0.5, 0.9, 0.1])[labels]
    cells = rng.uniform(0.0, 1.0, (cases, GRID_H, GRID_W)).astype(np.float32)
    cells[:, 10:14, 20:26] = level[:, None, None] + rng.normal(0, 0.03, (cases, 4, 6))
    sums = cells * 400.0
    integral = np.zeros((cases, GRID_H + 1, GRID_W + 1, 2), np.float32)
    integral[:, 1:, 1:, 0] = sums.cumsum(1).cumsum(2)
    integral[:, 1:, 1:, 1] = integral[:, 1:, 1:, 0] * 0.5  # a second, weaker model
    return CaseTable(integral, labels.astype(np.int64))


def run(layout: str, seed: int, generations: int, table: CaseTable, **kw: Any) -> Evolution:
    evolution = Evolution(RegionLayout.parse(layout), GAParams(**kw), table, np.random.default_rng(seed))
    evolution.run(generations)
    return evolution


def test_same_seed_same_result_bit_for_bit() -> None:
    table = synthetic_table(np.random.default_rng(0))
    a = run("fixed3", 42, 30, table)
    b = run("fixed3", 42, 30, table)
    c = run("fixed3", 43, 30, table)
    np.testing.assert_array_equal(a.state.population, b.state.population)
    assert a.history == b.history
    assert not np.array_equal(a.state.population, c.state.population)


def test_ga_learns_when_one_region_decides_the_command() -> None:
    """The GA finds the deciding region and weights that separate three levels of its value.

    Separating three levels needs weights of about 10; the thesis's mutation step of 0.1
    moves a weight at most 0.1 a generation, which takes ~250-400 generations even with
    the regions given (measured, see docs/core.md), so this uses a step of 0.5.
    """
    table = synthetic_table(np.random.default_rng(1))
    evolution = run("fixed2", 0, 200, table, mutation_step=0.5)
    assert evolution.best[1] < 0.1
    genome, _ = evolution.best
    boxes = evolution.layout.boxes(genome[evolution.n_weights :])
    deciding = [20 * 20, 10 * 20, 26 * 20, 14 * 20]
    overlaps = [
        max(0, min(b[2], deciding[2]) - max(b[0], deciding[0]))
        * max(0, min(b[3], deciding[3]) - max(b[1], deciding[1]))
        for b in boxes
    ]
    assert max(overlaps) >= 0.5 * 120 * 80  # one region sits mostly on the deciding cells


def test_thesis_step_makes_steady_progress() -> None:
    table = synthetic_table(np.random.default_rng(1))
    history = run("fixed2", 0, 200, table).history
    assert history[-1] < 0.6 * history[0]


@pytest.mark.parametrize("layout", ["fixed5", "variable4"])
def test_evolved_coordinates_stay_on_the_grid(layout: str) -> None:
    table = synthetic_table(np.random.default_rng(2), cases=15)
    evolution = run(layout, 3, 40, table, mutation_rate=0.9, coordinate_step=5)
    coords = evolution.state.population[:, evolution.n_weights :]
    assert np.array_equal(coords, np.rint(coords))
    assert coords[:, 0::2].min() >= 0 and coords[:, 0::2].max() <= GRID_W - 1
    assert coords[:, 1::2].min() >= 0 and coords[:, 1::2].max() <= GRID_H - 1
    assert coords[:, 0::2].max() == GRID_W - 1  # strong mutation reaches the clamp


def test_first_selection_is_random_then_elitism_keeps_the_best() -> None:
    """Fitness starts at 0.0 for all, so the first tournaments pick their parents by draw order
    alone: every child of the first generation is made of its first two drawn contestants."""
    params = GAParams(mutation_rate=0.0)
    state = initial_state(RegionLayout.parse("fixed2"), params, np.random.default_rng(11))
    assert np.all(state.fitness == 0.0)
    replay = state.generator()
    children = ask(state, params).candidates[params.elitism :]
    contestants = replay.integers(0, params.population, size=(len(children), params.tournament))
    for child, drawn in zip(children, contestants, strict=True):
        a, b = state.population[drawn[0]], state.population[drawn[1]]
        assert np.all((child == a) | (child == b))
    table = synthetic_table(np.random.default_rng(4))
    history = run("fixed2", 11, 60, table).history
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(history))


def test_static_layout_evolves_weights_only() -> None:
    table = synthetic_table(np.random.default_rng(5))
    start = Evolution(RegionLayout.parse("static32"), GAParams(), table, np.random.default_rng(1))
    before = start.state.population
    start.run(5)
    assert start.state.population.shape[1] == start.n_weights == 111  # no coordinate genes at all
    assert start.state.population.shape == before.shape and not np.array_equal(start.state.population, before)
    inputs = start._values.inputs(np.zeros((2, 0)))
    np.testing.assert_array_equal(inputs[0], inputs[1])  # every individual sees the 32 tiles


def test_backprop_variant_trains_weights_and_is_deterministic() -> None:
    table = synthetic_table(np.random.default_rng(6), cases=15)
    a = run("fixed3", 9, 3, table, weights="backprop", backprop_iterations=40)
    b = run("fixed3", 9, 3, table, weights="backprop", backprop_iterations=40)
    np.testing.assert_array_equal(a.state.population, b.state.population)
    plain = run("fixed3", 9, 3, table)
    assert not np.array_equal(a.state.population[:, :12], plain.state.population[:, :12])


def test_evolution_pickles_and_continues_identically() -> None:
    """A process pool ships an Evolution to a worker and back: it travels as its values."""
    table = synthetic_table(np.random.default_rng(7), cases=15)
    straight = run("variable3", 5, 20, table)
    halfway = run("variable3", 5, 10, table)
    resumed: Evolution = pickle.loads(pickle.dumps(halfway))
    assert not resumed.state.population.flags.writeable  # still a frozen value after the trip
    resumed.run(10)
    np.testing.assert_array_equal(resumed.state.population, straight.state.population)
    assert resumed.generation == 20 and resumed.history == straight.history


def test_set_table_rescores_current_generation() -> None:
    rng = np.random.default_rng(8)
    evolution = run("fixed2", 5, 20, synthetic_table(rng, cases=30))
    evolution.set_table(synthetic_table(rng, cases=45))
    assert len(evolution.table) == 45
    _, score = evolution.best
    assert score == pytest.approx(float(evolution.state.fitness.min()))
    assert evolution.generation == 20 and len(evolution.history) == 20  # rescoring is no generation
    evolution.run(5)
    assert evolution.generation == 25


def test_params_validation() -> None:
    with pytest.raises(ValidationError, match="population"):
        GAParams(population=2, tournament=3)
    with pytest.raises(ValidationError, match="population 5 too small for tournament 6"):
        GAParams(population=5, tournament=6)


def test_self_adaptive_steps_are_inherited_perturbed_and_bounded() -> None:
    from roverd.core.evolve import STEP_MAX, STEP_MIN

    table = synthetic_table(np.random.default_rng(1))
    evolution = run("fixed2", 0, 200, table, mutation_step=0.5, optimiser="self_adaptive")
    steps = evolution.state.steps
    assert steps.shape == (75,) and np.all((steps >= STEP_MIN) & (steps <= STEP_MAX))
    assert len(np.unique(steps)) > 10  # each individual carries its own step now
    assert evolution.best[1] < 0.1  # and it learns the deciding region as the plain GA does
    again = run("fixed2", 0, 200, table, mutation_step=0.5, optimiser="self_adaptive")
    np.testing.assert_array_equal(again.state.steps, steps)  # seeded like everything else
    plain = run("fixed2", 0, 5, table, mutation_step=0.5)
    assert np.all(plain.state.steps == 0.5)


def test_controller_refuses_a_library_other_than_the_tables() -> None:
    from roverd.core.cases import TrainingCases
    from roverd.core.vision import RoadLibrary

    rng = np.random.default_rng(3)
    library = RoadLibrary()
    library.add_patch(np.full((50, 50, 3), (200, 150, 70), np.uint8))
    cases = TrainingCases(per_command=1, min_per_command=1)
    for command in range(3):
        cases.add(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), command)
    evolution = Evolution(RegionLayout.parse("fixed2"), GAParams(population=8), cases.table(library), rng)
    evolution.run(1)
    assert evolution.controller(library).fitness == evolution.best[1]
    other = library.copy()
    other.add_patch(np.full((50, 50, 3), (90, 90, 90), np.uint8))
    with pytest.raises(InputError, match="not the road library the case table was built from"):
        evolution.controller(other)
