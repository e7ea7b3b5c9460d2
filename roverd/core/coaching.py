"""Coaching figures a person can trust: the press rate and the session's presses by minute.

Pure, time is a parameter. The rate is over the newest coached time and blank until it means
something; the trend counts the presses in each whole minute of coaching. Coached time is
the time the rover drove itself in Autonomous with coaching on: Idle, Training or an e-stop
in between neither dilutes the rate nor adds empty minutes to the trend, so a falling trend
means fewer presses per minute of the rover driving, which is what should fall.
"""

from __future__ import annotations

from collections import deque

from roverd.errors import InputError

RATE_WINDOW_S = 120.0
"""The press rate counts the presses in the newest this much coached time (the last two
minutes: long enough that one press does not swing it, short enough to show a change)."""
RATE_MIN_COACHED_S = 30.0
RATE_MIN_PRESSES = 3
"""The rate is blank until there are RATE_MIN_COACHED_S of coaching and RATE_MIN_PRESSES
presses, or a whole window of coaching (then 0/min is news: the rover drove on its own)."""
MINUTE_S = 60.0
MINUTES_KEPT = 60  # the trend keeps the newest hour of whole coached minutes
# A press is a change of the command held, at most one per message the remote hub lets
# through (40 a second): 4,800 in a window of two minutes. The bound is never reached by a
# person; it keeps a flood from growing the deque.
PRESSES_KEPT = 5000


class PressTally:
    """Coaching presses (interventions) on the clock of coached time."""

    def __init__(
        self, window_s: float = RATE_WINDOW_S, min_coached_s: float = RATE_MIN_COACHED_S,
        min_presses: int = RATE_MIN_PRESSES, minute_s: float = MINUTE_S, minutes_kept: int = MINUTES_KEPT,
    ) -> None:
        if not window_s > 0 or not minute_s > 0:
            raise InputError(f"press tally: window_s {window_s:g} and minute_s {minute_s:g} must be > 0")
        if not 0 <= min_coached_s <= window_s:
            raise InputError(f"press tally: min_coached_s {min_coached_s:g} must be in [0, window_s]")
        if min_presses < 0 or minutes_kept < 1:
            raise InputError(f"press tally: min_presses {min_presses} must be >= 0 and "
                             f"minutes_kept {minutes_kept} >= 1")
        self.window_s = window_s
        self.min_coached_s = min_coached_s
        self.min_presses = min_presses
        self.minute_s = minute_s
        self.minutes_kept = minutes_kept
        self.presses = 0
        self._coached_before = 0.0  # coached seconds of the spells that ended
        self._since: float | None = None  # when the spell under way began (None: not coaching)
        self._stamps: deque[float] = deque(maxlen=PRESSES_KEPT)  # presses' coached times, in the window
        # presses per minute of coached time, the minute under way last; minute numbers from 0
        self._minutes: deque[int] = deque(maxlen=minutes_kept + 1)
        self._minutes_made = 0  # minute slots made so far: the newest is number _minutes_made - 1

    # ------------------------------------------------------------------ inputs

    def coaching(self, on: bool, now: float) -> None:
        """Coaching began (the rover drives itself, a person may press) or ended, at `now`."""
        if on and self._since is None:
            self._since = now
        elif not on and self._since is not None:
            self._coached_before += max(0.0, now - self._since)
            self._since = None

    def press(self, now: float) -> None:
        """A person pressed a direction to correct the rover at `now`."""
        self.presses += 1
        c = self.coached_s(now)
        self._stamps.append(c)
        minute = int(c // self.minute_s)
        slots = self.minutes_kept + 1
        missing = minute + 1 - self._minutes_made
        if missing > slots:  # a long spell without presses: only zeros are dropped
            self._minutes.clear()
            self._minutes_made = minute + 1 - slots
            missing = slots
        if missing > 0:
            self._minutes.extend([0] * missing)
            self._minutes_made += missing
        i = len(self._minutes) - (self._minutes_made - minute)
        if i >= 0:
            self._minutes[i] += 1

    # ------------------------------------------------------------------ figures

    def coached_s(self, now: float) -> float:
        """Seconds coached so far (the spell under way up to `now` included)."""
        running = max(0.0, now - self._since) if self._since is not None else 0.0
        return self._coached_before + running

    def per_minute(self, now: float) -> float | None:
        """Presses per minute over the newest `window_s` of coached time (over all of it while
        shorter); None while it would mislead (module constants: too little coaching, too few
        presses)."""
        c = self.coached_s(now)
        if c < self.min_coached_s or (self.presses < self.min_presses and c < self.window_s):
            return None
        span = min(self.window_s, c)
        while self._stamps and self._stamps[0] < c - span:
            self._stamps.popleft()
        if span <= 0:
            return None  # (min_coached_s 0 and no coaching yet)
        return round(60.0 * len(self._stamps) / span, 2)

    def trend(self, now: float) -> tuple[int, list[int]]:
        """(the number of the first minute, presses in each whole minute of coaching from it),
        the newest `minutes_kept` minutes; the minute under way is not in it (a part of a
        minute is not a minute's rate)."""
        current = int(self.coached_s(now) // self.minute_s)
        first_slot = self._minutes_made - len(self._minutes)
        start = max(0, current - self.minutes_kept)
        counts = []
        for minute in range(start, current):
            i = minute - first_slot
            counts.append(self._minutes[i] if 0 <= i < len(self._minutes) else 0)
        return start, counts

    def status(self, now: float) -> dict[str, object]:
        """The figures as the status's `coaching` entry carries them (docs/remote.md)."""
        first, minutes = self.trend(now)
        rate = self.per_minute(now)
        return {
            "per_minute": rate,
            "window_s": self.window_s,
            # the coached time the rate is over: the window, or all of it while shorter
            "rate_span_s": round(min(self.window_s, self.coached_s(now)), 1) if rate is not None else None,
            "coached_s": round(self.coached_s(now), 1),
            "trend": minutes,
            "trend_from": first,
        }
