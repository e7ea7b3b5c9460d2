"""The coaching figures: the press rate is blank until it means something and counts only
coached time; the trend is whole minutes of coaching, bounded."""

from __future__ import annotations

import pytest

from roverd.core.coaching import MINUTES_KEPT, PressTally
from roverd.errors import InputError


def coached(start: float = 0.0) -> PressTally:
    tally = PressTally()
    tally.coaching(True, start)
    return tally


def test_the_first_press_gives_no_rate() -> None:
    tally = coached()
    tally.press(1.0)
    assert tally.per_minute(1.0) is None  # not 60/min
    assert tally.per_minute(40.0) is None  # 30 s of coaching, but one press
    tally.press(41.0)
    tally.press(42.0)
    assert tally.per_minute(42.0) == pytest.approx(60.0 * 3 / 42.0, abs=0.01)


def test_three_quick_presses_wait_for_30_s_of_coaching() -> None:
    tally = coached()
    for t in (1.0, 2.0, 3.0):
        tally.press(t)
    assert tally.per_minute(29.9) is None
    assert tally.per_minute(30.0) == 6.0  # 3 presses in 30 s


def test_a_whole_window_without_presses_is_a_rate_of_zero() -> None:
    tally = coached()
    assert tally.per_minute(119.0) is None
    assert tally.per_minute(120.0) == 0.0  # the rover drove two minutes on its own: news
    tally.press(130.0)
    assert tally.per_minute(130.0) == 0.5


def test_the_rate_counts_the_last_two_minutes_of_coaching_only() -> None:
    tally = coached()
    for t in range(0, 60, 2):  # 30 presses in the first minute
        tally.press(float(t))
    assert tally.per_minute(60.0) == 30.0
    assert tally.per_minute(120.0) == 15.0
    assert tally.per_minute(170.0) == pytest.approx(60.0 * 5 / 120.0)  # presses at 50..58 s left
    assert tally.per_minute(181.0) == 0.0


def test_time_out_of_coaching_neither_dilutes_the_rate_nor_adds_minutes() -> None:
    tally = coached(100.0)
    for t in (110.0, 120.0, 130.0, 140.0):
        tally.press(t)
    tally.coaching(False, 160.0)  # 60 s coached, then 10 minutes in Idle
    assert tally.per_minute(760.0) == 4.0
    assert tally.trend(760.0) == (0, [4])
    tally.coaching(True, 760.0)
    tally.press(770.0)
    assert tally.coached_s(790.0) == 90.0
    assert tally.per_minute(790.0) == pytest.approx(60.0 * 5 / 90.0, abs=0.01)
    tally.coaching(True, 795.0)  # already coaching: changes nothing
    assert tally.coached_s(800.0) == 100.0


def test_the_trend_is_whole_minutes_with_the_quiet_ones_as_zeros() -> None:
    tally = coached()
    assert tally.trend(59.0) == (0, [])  # the minute under way is not a minute's rate
    for t in (5.0, 10.0, 15.0, 70.0, 200.0, 201.0):
        tally.press(t)
    assert tally.trend(200.0) == (0, [3, 1, 0])
    assert tally.trend(250.0) == (0, [3, 1, 0, 2])
    assert tally.trend(400.0) == (0, [3, 1, 0, 2, 0, 0])
    assert tally.presses == 6


def test_the_trend_keeps_the_newest_hour() -> None:
    tally = coached()
    minutes = 3 * MINUTES_KEPT
    for minute in range(minutes):
        for k in range(minute % 4):
            tally.press(60.0 * minute + k)
    first, counts = tally.trend(60.0 * minutes)
    assert len(counts) == MINUTES_KEPT and first == minutes - MINUTES_KEPT
    assert counts == [m % 4 for m in range(first, minutes)]
    assert len(tally._minutes) <= MINUTES_KEPT + 1


def test_a_long_quiet_spell_keeps_the_bound() -> None:
    tally = coached()
    tally.press(1.0)
    tally.press(60.0 * 500 + 1.0)  # 500 quiet minutes later
    assert len(tally._minutes) <= MINUTES_KEPT + 1
    first, counts = tally.trend(60.0 * 501)
    assert (first, len(counts)) == (501 - MINUTES_KEPT, MINUTES_KEPT)
    assert counts[-1] == 1 and sum(counts) == 1


def test_status_carries_the_figures() -> None:
    tally = coached()
    for t in (1.0, 2.0, 3.0):
        tally.press(t)
    # 1.5 minutes coached: the rate is over those 1.5 minutes, and says so (not "2 min")
    assert tally.status(90.0) == {"per_minute": 2.0, "window_s": 120.0, "rate_span_s": 90.0,
                                  "coached_s": 90.0, "trend": [3], "trend_from": 0}
    assert tally.status(600.0)["rate_span_s"] == 120.0  # later, the whole window
    assert coached().status(10.0)["rate_span_s"] is None  # no rate, no span


@pytest.mark.parametrize("kw", [{"window_s": 0.0}, {"minute_s": -1.0}, {"min_coached_s": 200.0},
                                {"min_presses": -1}, {"minutes_kept": 0}])
def test_bad_settings_are_refused(kw: dict[str, float]) -> None:
    with pytest.raises(InputError):
        PressTally(**kw)  # type: ignore[arg-type]
