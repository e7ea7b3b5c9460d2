"""The modeled executor of a training set: each chunk lands when the rover would finish it."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from concurrent.futures import Executor
from typing import Any

from roverd.app.config import SimConfig
from roverd.app.lab.virtual_time import ModeledExecutor
from roverd.app.learning.cost_model import cost_model_of
from roverd.app.learning.evolution_worker import CaseSnapshot, ChunkJob, run_chunk


class ModeledChunks(ModeledExecutor):
    """The modeled executor of a training set: a chunk of g generations lands g times the
    cost model's generation (its layout, population and the worker's case rows) virtual
    seconds after it was sent, or g / rate with a constant rate; the caller's pool is
    borrowed, never shut down."""

    def __init__(self, inner: Executor, sim: SimConfig) -> None:
        super().__init__(inner, self._seconds)
        self.rate = sim.evolution_generations_per_s
        self.model = None if self.rate else cost_model_of(sim.cost_model)
        self.rows = 0  # the case rows the worker holds
        self.sent: list[tuple[float, int]] = []  # (virtual time, generations) of every chunk
        self.seconds_sent = 0.0  # their modeled seconds
        self.case_changes: list[int] = []  # the first generation of each chunk on changed cases

    def _seconds(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> float:
        if fn is not run_chunk:
            return 0.0
        job: ChunkJob = args[0]
        if job.data is not None:
            self.rows = len(job.data.cases) if isinstance(job.data, CaseSnapshot) else len(job.data.kept)
            self.rows *= 2 if job.data.mirror else 1
        if job.rescore and job.state is not None:  # scored anew: its generations are on new cases
            self.case_changes.append(job.state.generation + 1)
        generations = int(job.generations)
        self.sent.append((asyncio.get_running_loop().time(), generations))
        if self.model is None:
            seconds = generations / self.rate
        else:
            seconds = generations * self.model.generation_s(job.layout, job.params.population, self.rows)
        self.seconds_sent += seconds
        return seconds

    @property
    def generations_per_s(self) -> float:
        """The rate the chunks were modeled at, on average."""
        generations = sum(g for _, g in self.sent)
        return generations / self.seconds_sent if self.seconds_sent else self.rate

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """The pool is the caller's: it outlives the training set."""
