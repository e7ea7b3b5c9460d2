"""Coaching against the noise-free rule: each press is needed, noise or agreeing, and only one."""

from __future__ import annotations

from itertools import product

from roverd.core.commands import COMMANDS, Command
from roverd.sim.noise import NoiseTally

F, L, R = Command.FORWARD, Command.LEFT, Command.RIGHT


def test_a_press_on_the_rule_against_a_step_off_it_is_needed() -> None:
    tally = NoiseTally()
    tally.pressed(L, F, L, L, 1.25)  # the rule said L where the step began, the rover stepped F
    tally.pressed(L, None, None, L, 2.0)  # no step seen: nothing agreed with the rule
    assert (tally.needed, tally.noise, tally.agreeing) == (2, 0, 0)
    assert tally.needed_at == [1.25, 2.0]
    assert tally.needed_close == 0


def test_needed_presses_within_the_misjudgement_are_counted_apart() -> None:
    tally = NoiseTally()
    tally.pressed(L, F, L, L, 1.0, close=True)  # needed, its step within the misjudgement
    tally.pressed(L, F, L, L, 1.5)  # needed, the step further off
    tally.pressed(L, None, None, L, 2.0, close=True)  # no step seen: never close
    tally.pressed(R, F, L, L, 2.5, close=True)  # noise: not a needed press at all
    assert (tally.needed, tally.needed_close, tally.noise) == (3, 1, 1)


def test_a_right_step_the_scene_changed_under_is_agreeing_not_needed() -> None:
    """The rover stepped F where the rule said F; a look later the rule says L and the
    person presses L: on the rule, but the rover was right when it decided."""
    tally = NoiseTally()
    tally.pressed(L, F, F, L, 0.5)
    assert (tally.needed, tally.noise, tally.agreeing) == (0, 0, 1)
    assert tally.needed_at == []


def test_a_press_off_the_rule_is_noise_whatever_the_rover_did() -> None:
    tally = NoiseTally()
    tally.pressed(R, F, L, L, 0.5)  # the rover was off the rule too: the press is still wrong
    tally.pressed(R, L, L, L, 0.7)  # the rover was on it
    assert (tally.needed, tally.noise, tally.agreeing) == (0, 2, 0)
    assert tally.needed_at == []


def test_every_press_falls_in_exactly_one_bucket() -> None:
    tally = NoiseTally()
    cases = list(product(COMMANDS, [*COMMANDS, None], [*COMMANDS, None], COMMANDS))
    for pressed, step, step_rule, intended in cases:
        tally.pressed(pressed, step, step_rule, intended, 0.0)
    assert tally.presses == len(cases)
    assert tally.noise == sum(1 for p, _s, _r, i in cases if p != i)
    assert tally.agreeing == sum(1 for p, s, r, i in cases if p == i and s is not None and s == r)
    assert tally.needed == sum(1 for p, s, r, i in cases if p == i and (s is None or s != r))


def test_looks_are_counted_apart_from_presses() -> None:
    tally = NoiseTally()
    for judged, intended in ((F, F), (L, F), (L, F), (R, R)):
        tally.judged(judged, intended)
    assert (tally.looks, tally.differed, tally.presses) == (4, 2, 0)
