"""`roverd sim`'s console: hot swaps summed up at most once a simulated minute with their trend,
"lower is better" said once, and every line in the order of its events."""

from __future__ import annotations

import itertools
import re

from roverd.app.lab.story_console import SWAP_SUMMARY_S, StoryConsole, Swap


def heard(lines: list[str]) -> StoryConsole:
    return StoryConsole(lines.append)


def test_hundreds_of_swaps_are_a_line_a_simulated_minute_with_their_trend() -> None:
    lines: list[str] = []
    said_at: list[float] = []
    clock = [0.0]

    def say(line: str) -> None:
        lines.append(line)
        said_at.append(clock[0])

    console = StoryConsole(say)
    console.line("training: evolution starts", 0.0)
    for k in range(500):  # a swap every 1.2 simulated seconds, a case every 8
        clock[0] = 1.2 * (k + 1)
        console.swap(Swap(clock[0], 10 * (k + 1), 0.9 - 0.001 * k, 30 + k // 8))
    console.line("training: library complete", clock[0])
    summaries = [line for line in lines if "hot swap" in line]
    assert len(summaries) == 10 <= 1 + 500 * 1.2 / SWAP_SUMMARY_S  # not 500
    times = [t for t, line in zip(said_at, lines, strict=True) if "hot swap" in line]
    assert all(b - a >= SWAP_SUMMARY_S for a, b in itertools.pairwise(times[:-1]))
    assert lines[0] == "training: evolution starts" and lines[-1] == "training: library complete"
    assert sum("lower is better" in line for line in lines) == 1 and "lower is better" in summaries[0]
    assert "simulated" in summaries[0] and "simulated" not in summaries[1]
    first = summaries[0]
    assert re.search(r"^evolution: 50 hot swaps in the last 60 s of simulated time, up to generation 500: "
                     r"best fitness 0\.9000 -> 0\.8510 \(lower is better\), measured on 30 -> 36 cases$",
                     first), first
    # the next one starts from the controller the last one ended on
    assert "best fitness 0.8510 -> 0.8010" in summaries[1] and "36 -> 42 cases" in summaries[1]
    # every swap is counted once
    assert sum(int(line.split()[1]) for line in summaries) == 500


def test_a_line_of_the_story_says_the_swaps_before_it_first() -> None:
    lines: list[str] = []
    console = heard(lines)
    console.line("evolution starts", 0.0)
    console.swap(Swap(5.0, 10, 0.9, 30))
    console.swap(Swap(9.0, 20, 0.8, 30))
    assert len(lines) == 1  # within the minute: nothing said yet
    console.line("coaching pass 1 of 3", 12.0)
    assert lines[1:] == [
        "evolution: 2 hot swaps in the last 12 s of simulated time, up to generation 20: best "
        "fitness 0.9000 -> 0.8000 (lower is better), on the same 30 cases",
        "coaching pass 1 of 3",
    ]
    console.line("coaching pass 2 of 3", 20.0)  # no swap since: no summary
    console.swap(Swap(30.0, 30, 0.85, 34))
    console.flush()
    assert lines[3:] == [
        "coaching pass 2 of 3",
        "evolution: 1 hot swap in the last 10 s, up to generation 30: best fitness 0.8000 -> "
        "0.8500, measured on 30 -> 34 cases (more cases to fit: a rise is no loss)",
    ]
    console.flush()
    assert len(lines) == 5
