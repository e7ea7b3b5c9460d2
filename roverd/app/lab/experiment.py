"""The thesis experiment (Tables 4.2, 4.4-4.9): configurations x training sets on any Executor.

One run = one training set = one seed: a fresh teacher drive (Train Vision, Training),
evolution, and the two test laps (`roverd.app.lab.training_set`). Runs are independent, so they go
to a `concurrent.futures.Executor`: a local process pool by default, or a Dask distributed
client's executor — the same code path either way.

Set k uses seed k for every configuration, so configurations are compared on the same
teacher drives (a paired comparison); the thesis drove new sets for each table.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from roverd.app.config import RoverConfig
from roverd.app.lab.training_set import TrainingSetSpec, run_training_set
from roverd.core.regions import RegionLayout
from roverd.errors import InputError, ToolMissingError
from roverd.workers import spawn_pool

Weights = Literal["evolve", "backprop"]


@dataclass(frozen=True)
class Configuration:
    """One row of the thesis's results: regions, generations, how weights are found, its numbers."""

    name: str
    regions: str
    generations: int
    weights: Weights = "evolve"
    label: str = ""
    table: str | None = None
    thesis_success: float | None = None
    thesis_best_set: float | None = None
    thesis_coverage: float | None = None  # of the best set's regions, where the thesis gives it

    @property
    def generations_label(self) -> str:
        """`200`, or `75 + 40 it.` for the backprop variant."""
        return f"{self.generations} + bp" if self.weights == "backprop" else str(self.generations)


THESIS: tuple[Configuration, ...] = (
    Configuration("static32", "static32", 200, "evolve", "32 static regions", "4.2",
                  0.8667, 0.9167, 1.0),
    Configuration("fixed2", "fixed2", 200, "evolve", "2 fixed regions", "4.4", 0.575, 0.7083),
    Configuration("fixed3", "fixed3", 200, "evolve", "3 fixed regions", "4.5", 0.7833, 0.8333,
                  0.08),
    Configuration("fixed5", "fixed5", 200, "evolve", "5 fixed regions", "4.6", 0.7083, 0.7917),
    Configuration("fixed10", "fixed10", 200, "evolve", "10 fixed regions", "4.7", 0.775, 0.8333),
    Configuration("fixed10@300", "fixed10", 300, "evolve", "10 fixed regions", "4.8", 0.8167,
                  0.9167, 0.26),
    Configuration("variable10@300", "variable10", 300, "evolve", "10 variable regions", "4.9",
                  0.75, 0.875, 0.64),
    Configuration("backprop10", "fixed10", 75, "backprop", "10 fixed regions, backprop weights",
                  "4.3.5", 0.0, 0.0),
)
CONFIG_NAMES: tuple[str, ...] = tuple(c.name for c in THESIS)

_CUSTOM = re.compile(r"^(?P<bp>backprop)?(?P<regions>(static|fixed|variable)?\d+)(@(?P<gen>\d+))?$")


def configuration(name: str) -> Configuration:
    """A thesis configuration by name, or a custom `REGIONS@GENERATIONS` (e.g. `variable5@100`)."""
    for known in THESIS:
        if name == known.name or (name == f"{known.regions}@{known.generations}" and (
            known.weights == "evolve"
        )):
            return known
    match = _CUSTOM.match(name)
    if match is None:
        raise InputError(
            f"unknown configuration {name!r}: use one of {', '.join(CONFIG_NAMES)} "
            "or REGIONS@GENERATIONS such as fixed4@150"
        )
    backprop = match.group("bp") is not None
    regions = match.group("regions")
    if regions[0].isdigit():
        regions = f"fixed{regions}"
    RegionLayout.parse(regions)
    generations = int(match.group("gen") or (75 if backprop else 200))
    if generations < 1:
        raise InputError(f"configuration {name!r}: generations must be >= 1")
    return Configuration(name, regions, generations, "backprop" if backprop else "evolve", name)


@dataclass(frozen=True)
class RunTask:
    """Everything one worker needs for one training set (picklable)."""

    config: Configuration
    set_number: int
    seed: int
    track: str
    rover_config: RoverConfig | None = None


@dataclass(frozen=True)
class SetResult:
    """The numbers of one training set."""

    config: str
    set_number: int
    seed: int
    corners_passed: int
    corners_total: int
    coverage: float
    middle_third: float
    best_fitness: float
    failed: dict[str, list[int]]
    seconds: float
    profile: str = "thesis"
    presses: int = 0
    teaching_minutes: float = 0.0
    interventions: tuple[int, ...] = ()
    # per coaching pass: the presses sorted against the noise-free rule, the floor, put-backs
    # (roverd.app.lab.training_result.TrainingSetResult has the definitions)
    coaching_needed: tuple[int, ...] = ()
    coaching_noise: tuple[int, ...] = ()
    coaching_agreeing: tuple[int, ...] = ()
    coaching_needed_close: tuple[int, ...] = ()
    coaching_floor: tuple[int, ...] = ()
    floor_needed: tuple[int, ...] = ()
    floor_noise: tuple[int, ...] = ()
    floor_agreeing: tuple[int, ...] = ()
    coaching_placements: tuple[int, ...] = ()
    needed_at: tuple[tuple[float, ...], ...] = ()
    looks_off_rule: tuple[int, ...] = ()
    learning_seconds: float = 0.0
    # per case kind, (labels the noise-free rule agrees with, labels): the label audit
    label_agreement: dict[str, tuple[int, int]] = field(default_factory=dict)
    demonstration_presses: int = 0
    cases_refused: int = 0  # recorded cases the control loop refused (two on their way already)
    coaching_look_s: tuple[float, ...] = ()  # the person's looking time per coaching pass
    help_requests: dict[str, int] = field(default_factory=dict)  # the rover's questions

    @property
    def success(self) -> float:
        """Share of corners passed (0..1)."""
        return self.corners_passed / self.corners_total if self.corners_total else 0.0


def run_set(task: RunTask) -> SetResult:
    """Run one training set (in a worker process or thread); the result is small and picklable."""
    c = task.config
    spec = TrainingSetSpec(
        regions=c.regions, generations=c.generations, weights=c.weights, seed=task.seed,
        track=task.track,
    )
    result = run_training_set(spec, task.rover_config)
    return SetResult(
        config=c.name,
        set_number=task.set_number,
        seed=task.seed,
        failed={lap.direction: [corner for corner, _ in lap.failed] for lap in result.laps},
        **{name: getattr(result, name) for name in _FROM_SESSION},
    )


# The SetResult fields that are the session result's own, under the same names.
_FROM_SESSION = (
    "corners_passed", "corners_total", "coverage", "middle_third", "best_fitness", "seconds",
    "profile", "presses", "teaching_minutes", "interventions", "learning_seconds",
    "label_agreement", "demonstration_presses", "cases_refused", "coaching_needed", "coaching_noise",
    "coaching_agreeing", "coaching_floor", "floor_needed", "floor_noise", "floor_agreeing",
    "coaching_placements", "needed_at", "looks_off_rule", "coaching_look_s", "help_requests",
    "coaching_needed_close",
)

PASS_FIGURES = ("interventions", "coaching_needed", "coaching_noise", "coaching_agreeing", "coaching_floor",
                "floor_needed", "floor_noise", "floor_agreeing", "coaching_placements",
                "coaching_needed_close")
PASS_NAMES = ("presses", "needed", "noise", "agreeing", "floor", "floor_needed", "floor_noise",
              "floor_agreeing", "putbacks", "needed_close")


@dataclass(frozen=True)
class ConfigurationResult:
    """One row of our table: the sets of a configuration summed up, beside the thesis's row."""

    config: Configuration
    sets: tuple[SetResult, ...]

    @property
    def corners_passed(self) -> int:
        return sum(s.corners_passed for s in self.sets)

    @property
    def corners_total(self) -> int:
        return sum(s.corners_total for s in self.sets)

    @property
    def success(self) -> float:
        """Corners passed over corners tried, all sets together (the thesis's "Total")."""
        return self.corners_passed / self.corners_total if self.corners_total else 0.0

    @property
    def best(self) -> SetResult:
        """The best set (most corners; the first of equals)."""
        return max(self.sets, key=lambda s: (s.success, -s.set_number))

    @property
    def interval(self) -> tuple[float, float]:
        """A 95 % interval of the mean success per set (Student's t over the sets)."""
        return mean_interval([s.success for s in self.sets])

    def coaching_passes(self) -> list[dict[str, int]]:
        """Per coaching pass, summed over the sets: presses, needed, noise, floor, put-backs
        (a figure no set measured is left out)."""
        passes = max((len(s.interventions) for s in self.sets), default=0)
        out: list[dict[str, int]] = []
        for i in range(passes):
            sums = {}
            for figure, name in zip(PASS_FIGURES, PASS_NAMES, strict=True):
                values = [getattr(s, figure) for s in self.sets]
                if all(i < len(v) for v in values):
                    sums[name] = sum(v[i] for v in values)
            out.append(sums)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of `roverd experiment --json`."""
        c, best = self.config, self.best
        n = len(self.sets)
        low, high = self.interval
        return {
            "config": c.name,
            "profile": self.sets[0].profile if self.sets else "",
            "presses": sum(s.presses for s in self.sets) / n,
            "teaching_minutes": sum(s.teaching_minutes for s in self.sets) / n,
            "learning_seconds_max": max(s.learning_seconds for s in self.sets),
            "success_interval": [low, high],
            "regions": c.regions,
            "weights": c.weights,
            "generations": c.generations,
            "sets": len(self.sets),
            "corners_passed": self.corners_passed,
            "corners_total": self.corners_total,
            "success": self.success,
            "best_set": best.success,
            "best_set_number": best.set_number,
            "coverage": best.coverage,
            "middle_third": best.middle_third,
            "middle_third_mean": sum(s.middle_third for s in self.sets) / len(self.sets),
            "best_fitness_mean": sum(s.best_fitness for s in self.sets) / len(self.sets),
            "coaching_passes": self.coaching_passes(),
            # the person's effort a set: coaching presses plus put-backs, seconds spent looking
            "coaching_effort": sum(sum(s.interventions) + sum(s.coaching_placements) for s in self.sets) / n,
            "person_look_s": sum(sum(s.coaching_look_s) for s in self.sets) / n,
            "help_requests": {k: sum(s.help_requests.get(k, 0) for s in self.sets)
                              for k in ("asked", "answered", "go_on", "needed")},
            "thesis_table": c.table,
            "thesis_success": c.thesis_success,
            "thesis_best_set": c.thesis_best_set,
            "thesis_coverage": c.thesis_coverage,
            "per_set": [asdict(s) | {"success": s.success} for s in self.sets],
        }


# Two-sided 97.5 % quantiles of Student's t for 1..30 degrees of freedom (then ~normal).
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
         2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
         2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def mean_interval(values: Sequence[float]) -> tuple[float, float]:
    """The 95 % confidence interval of the mean of `values` (t distribution), clipped to 0..1."""
    n = len(values)
    if n == 0:
        return (0.0, 0.0)
    mean = sum(values) / n
    if n == 1:
        return (mean, mean)
    sd = (sum((v - mean) ** 2 for v in values) / (n - 1)) ** 0.5
    t = _T975[n - 2] if n - 1 <= len(_T975) else 1.96
    half = t * sd / n**0.5
    return (max(0.0, mean - half), min(1.0, mean + half))


def local_executor(workers: int | None = None) -> ProcessPoolExecutor:
    """A spawn process pool (safe with OpenCV and threads) whose workers end with this process;
    each runs whole training sets, which are not the rover's memory budget (malloc untuned)."""
    n = workers if workers is not None else (os.cpu_count() or 1)
    return spawn_pool(max(1, n), give_back_memory=False)


@contextmanager
def open_executor(scheduler: str | None = None, workers: int | None = None) -> Iterator[Executor]:
    """The executor runs go to: a local process pool, or the Dask cluster at `scheduler`."""
    if scheduler is None:
        with local_executor(workers) as pool:
            yield pool
        return
    try:
        from distributed import Client
    except ImportError:
        raise ToolMissingError(
            "--scheduler needs Dask distributed: install the cluster extra (pip install 'roverd[cluster]')"
        ) from None
    try:
        client = Client(scheduler, timeout="10s")  # type: ignore[no-untyped-call]
    except OSError as error:
        raise InputError(
            f"cannot reach the Dask scheduler at {scheduler}: {error}; start one with `dask scheduler`"
        ) from None
    try:
        with client.get_executor(pure=False) as executor:  # type: ignore[no-untyped-call]
            yield executor
    finally:
        client.close()  # type: ignore[no-untyped-call]


def tasks_for(
    configs: Sequence[Configuration], sets: int, track: str = "testing",
    rover_config: RoverConfig | None = None, first_seed: int = 1,
) -> list[RunTask]:
    """Every (configuration, set) run; set k uses seed first_seed + k - 1."""
    if sets < 1:
        raise InputError(f"--sets {sets}: need at least one training set")
    return [
        RunTask(c, k, first_seed + k - 1, track, rover_config)
        for c in configs
        for k in range(1, sets + 1)
    ]


def run_experiment(
    configs: Sequence[Configuration],
    sets: int,
    executor: Executor,
    *,
    track: str = "testing",
    rover_config: RoverConfig | None = None,
    first_seed: int = 1,
    on_result: Callable[[SetResult, int, int], None] | None = None,
) -> list[ConfigurationResult]:
    """Run every set of every configuration on `executor`; rows come back in `configs` order.

    `on_result(result, done, total)` is called as each run finishes (in completion order).
    """
    tasks = tasks_for(configs, sets, track, rover_config, first_seed)
    futures: dict[Future[SetResult], RunTask] = {executor.submit(run_set, t): t for t in tasks}
    results: dict[tuple[str, int], SetResult] = {}
    for done, future in enumerate(as_completed(futures), start=1):
        result = future.result()
        results[(result.config, result.set_number)] = result
        if on_result is not None:
            on_result(result, done, len(tasks))
    return [
        ConfigurationResult(c, tuple(results[(c.name, k)] for k in range(1, sets + 1)))
        for c in configs
    ]


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.2f} %"


def format_table(rows: Sequence[ConfigurationResult]) -> str:
    """Our table beside the thesis's, as Markdown."""
    lines = [
        "| configuration | profile | generations | success | 95 % interval | thesis | best set | "
        "thesis best | coverage (best set) | thesis coverage | middle third (best set) | presses |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        c, best = row.config, row.best
        low, high = row.interval
        presses = sum(s.presses for s in row.sets) / len(row.sets)
        lines.append(
            f"| {c.label or c.name} (`{c.name}`) | {best.profile} | {c.generations_label} | "
            f"{_pct(row.success)} ({row.corners_passed}/{row.corners_total}) | "
            f"{100 * low:.1f}-{100 * high:.1f} % | {_pct(c.thesis_success)} | "
            f"{_pct(best.success)} | {_pct(c.thesis_best_set)} | {_pct(best.coverage)} | "
            f"{_pct(c.thesis_coverage)} | {_pct(best.middle_third)} | {presses:.0f} |"
        )
    coached = [row for row in rows if row.coaching_passes()]
    if coached:
        lines += ["", "| configuration | sets | pass | presses | needed | noise | agreeing | floor | "
                  "floor: needed | floor: noise | floor: agreeing | put back | "
                  "needed, within the misjudgement |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for row in coached:
            for number, sums in enumerate(row.coaching_passes(), start=1):
                cells = " | ".join(str(sums.get(name, "—")) for name in PASS_NAMES)
                lines.append(f"| `{row.config.name}` | {len(row.sets)} | {number} | {cells} |")
    return "\n".join(lines)


def progress_line(result: SetResult, done: int, total: int) -> str:
    """One line per finished run."""
    failed = "; ".join(
        f"{direction} failed {','.join(map(str, corners)) or 'none'}"
        for direction, corners in result.failed.items()
    )
    return (
        f"[{done}/{total}] {result.config} set {result.set_number} (seed {result.seed}): "
        f"{result.corners_passed}/{result.corners_total} corners ({100 * result.success:.1f} %), "
        f"fitness {result.best_fitness:.3f}, {result.presses} presses, {failed}, "
        f"{result.seconds:.1f} s"
    )
