"""The progress lines of `roverd sim`: the story's steps as they happen, its hot swaps summed up.

A hot swap is not a line of its own (a run has hundreds): the swaps since the last line are
summed up in one, at most one a `period_s` of simulated time (the story's own clock, so a
seed gives the same lines on any machine; a minute of it is a few seconds of wall time),
and before the story's next line, so every line stays in the order its events happened.
A summary says how many swaps, the generation reached, and the trend of the best fitness
from the controller before them to the newest, with the cases it was measured on: the
fitness is measured on the cases evolution has, so it can rise while cases arrive. The first
summary says that lower is better; the later ones do not repeat it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

SWAP_SUMMARY_S = 60.0  # simulated seconds between two summaries of hot swaps, at least


@dataclass(frozen=True)
class Swap:
    """One hot swap as the console hears it."""

    at: float  # simulated seconds
    generation: int
    fitness: float
    cases: int  # the cases stored when it landed


class StoryConsole:
    """The story's lines, said through `say` in the order of their events."""

    def __init__(self, say: Callable[[str], None], period_s: float = SWAP_SUMMARY_S) -> None:
        self.say = say
        self.period_s = period_s
        self.summaries = 0
        self._since: float | None = None  # the start of the summary's span: the last line
        self._now = 0.0
        self._last: Swap | None = None  # the newest swap already summed up
        self._pending: list[Swap] = []

    def line(self, text: str, now: float | None = None) -> None:
        """A step of the story at `now` (None: the last time heard): the swaps before it are
        summed up first."""
        self._heard(now)
        self.flush()
        self.say(text)

    def swap(self, swap: Swap) -> None:
        """A hot swap; a summary is said when `period_s` has passed since the last line."""
        self._heard(swap.at)
        self._pending.append(swap)
        if self._since is None:
            self._since = swap.at
        if swap.at - self._since >= self.period_s:
            self.flush()

    def flush(self) -> None:
        """Say the summary of the swaps not yet summed up, if any."""
        if self._pending:
            self.say(self.summary(self._pending, self._now - (self._since or 0.0)))
            self._last = self._pending[-1]
            self._pending = []
            self.summaries += 1
        self._since = self._now

    def summary(self, swaps: list[Swap], span_s: float) -> str:
        """The line summing up `swaps`, which landed over the last `span_s` simulated seconds."""
        first = self.summaries == 0
        before = self._last or swaps[0]
        newest = swaps[-1]
        count = f"{len(swaps)} hot swap{'s' if len(swaps) > 1 else ''}"
        clock = " of simulated time" if first else ""
        better = " (lower is better)" if first else ""
        if newest.cases != before.cases:
            cases = f", measured on {before.cases} -> {newest.cases} cases"
            if newest.fitness > before.fitness:
                cases += " (more cases to fit: a rise is no loss)"
        else:
            cases = f", on the same {newest.cases} cases"
        return (f"evolution: {count} in the last {span_s:.0f} s{clock}, up to generation "
                f"{newest.generation:,}: best fitness {before.fitness:.4f} -> {newest.fitness:.4f}"
                f"{better}{cases}")

    def _heard(self, now: float | None) -> None:
        if now is not None:
            self._now = max(self._now, now)
