"""The person's hands on the phone page: what the page sends for each touch or key, and their gestures."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from roverd.core.commands import Command
from roverd.core.remote import ClientMessage, DriveMessage, ReleaseMessage
from roverd.errors import InputError
from roverd.sim.settings import SimConfig

REPEAT_S = 0.1  # the page repeats a held button this often (roverd/web/app.js, REPEAT_MS)
# The page's keys for the drive buttons (app.js, KEYS): the arrow keys the person uses.
KEY_CODES = {Command.FORWARD: "ArrowUp", Command.LEFT: "ArrowLeft", Command.RIGHT: "ArrowRight"}
THUMBS = ("p1", "p2")  # app.js's heldBy for a pointer: "p" + the pointer id
# How long the old key or thumb stays down after the new one pressed, drawn per change
# (estimated: a rollover of a few tens of milliseconds; the page ignores that lift unless
# the new press is a tap shorter than it, docs/simulator.md).
OVERLAP_S = (0.03, 0.15)

HandsName = Literal["touch", "keys", "holding"]


@dataclass(frozen=True, slots=True)
class Touch:
    """A finger or a key going down on a drive button, or coming up: what the page's handlers see."""

    at: float
    down: bool
    by: str  # app.js's heldBy: "p<pointer id>" for a touch, "key:<code>" for a key
    command: Command


class PageButtons:
    """The drive buttons of roverd/web/app.js (startHold, stopHold, their pointer and key
    handlers), sans-I/O: a touch in, the messages the page sends out.

    A press sends `drive` at once and restarts the repeat; a press of another button or by
    another finger or key takes over without a `release` (stopHold(false)); only the lift of
    the finger or key that holds sends `release`, any other lift sends nothing. The OS's key
    autorepeat, which the page ignores, is not modelled: these hands never autorepeat."""

    def __init__(self) -> None:
        self.held: Command | None = None
        self.held_by: str | None = None

    def down(self, by: str, command: Command) -> list[ClientMessage]:
        """pointerdown on a button, or keydown of its key."""
        self.held, self.held_by = command, by
        return [DriveMessage(command=command.letter)]

    def up(self, by: str) -> list[ClientMessage]:
        """pointerup (or lostpointercapture), or keyup."""
        if self.held_by != by:
            return []
        was, self.held, self.held_by = self.held, None, None
        return [ReleaseMessage(up=True)] if was is not None else []

    def repeat(self) -> list[ClientMessage]:
        """The repeat timer fired."""
        return [DriveMessage(command=self.held.letter)] if self.held is not None else []


def _span(name: str, value: tuple[float, float]) -> None:
    low, high = value
    if not (0 <= low <= high and math.isfinite(high)):
        raise InputError(f"person {name} {value}: need 0 <= low <= high, finite")


@dataclass(frozen=True)
class HandParams:
    """How the person's hands use the page (docs/simulator.md, "The person's hands").

    `hands`: "touch" (thumbs on the phone's buttons), "keys" (the arrow keys) or "holding"
    (the earlier model: no taps, a change of button with no release). `two_thumb_share`:
    with touch, the share of changes from one held button to another made with a second
    thumb (pressed before the first lifts); the rest are one thumb: a release, the thumb's
    travel, a press. `tap_margin_deg`: a turn the person judges at most this far beyond the
    dead band is a short correction, and tapped (a press of `tap_s`, shorter than a step);
    longer ones are held. `travel_s`: one thumb's travel between two buttons, drawn per
    change; `tap_s`: a tap's contact time, drawn per tap."""

    hands: HandsName = "touch"
    two_thumb_share: float = 0.0
    tap_margin_deg: float = 7.5
    tap_s: tuple[float, float] = (0.05, 0.15)
    travel_s: tuple[float, float] = (0.15, 0.40)

    def __post_init__(self) -> None:
        if self.hands not in ("touch", "keys", "holding"):
            raise InputError(f"person hands {self.hands!r}: choose touch, keys or holding")
        if not 0 <= self.two_thumb_share <= 1:
            raise InputError(f"person two_thumb_share {self.two_thumb_share}: must be in 0..1")
        if not (self.tap_margin_deg >= 0 and math.isfinite(self.tap_margin_deg)):
            raise InputError(f"person tap_margin_deg {self.tap_margin_deg}: must be a finite number >= 0")
        _span("tap_s", self.tap_s)
        _span("travel_s", self.travel_s)

    @classmethod
    def from_config(cls, config: SimConfig) -> HandParams:
        return cls(config.person_hands, config.person_two_thumb_share, config.person_tap_margin_deg,
                   config.person_tap_s, config.person_travel_s)


class Hands:
    """The person's hands on the page's drive buttons: presses, taps and releases over time.

    `press` changes from whatever is held to a command the way these hands do (module
    docstring); each touch goes through `PageButtons`, and what the page would send goes to
    `send`, the repeats every REPEAT_S while a button is held. Durations are drawn from `rng`."""

    def __init__(
        self, params: HandParams, send: Callable[[ClientMessage], None], rng: np.random.Generator
    ) -> None:
        self.params = params
        self.rng = rng
        self.page = PageButtons()
        self.on_touch: list[Callable[[Touch], None]] = []
        self._send = send
        self._down: dict[str, Command] = {}  # fingers (or keys) down, and the button under each
        self._over: Command | None = None  # the button the one thumb rests above
        self._repeat: asyncio.Task[None] | None = None
        self._unsent: list[ClientMessage] = []  # a press's drive, on its way
        self.presses = 0
        self.taps = 0

    @property
    def held(self) -> Command | None:
        """The command the page holds (what it repeats)."""
        return self.page.held

    async def press(self, command: Command, *, tap: bool = False) -> None:
        """Press `command` from whatever is held now; `tap`: let go again after a tap's
        contact time (the "holding" hands never tap). Nothing happens if it is held."""
        if self.held == command:
            return
        p = self.params
        tap = tap and p.hands != "holding"
        self.presses += 1
        self.taps += int(tap)
        tap_s = self._draw(p.tap_s)
        if p.hands == "holding":
            self.touch(True, THUMBS[0], command)
            return
        if p.hands == "keys":
            await self._overlap(f"key:{KEY_CODES[command]}", command, tap, tap_s)
            return
        two = float(self.rng.random()) < p.two_thumb_share
        if self.held is not None and two:
            free = next(t for t in THUMBS if t not in self._down)
            await self._overlap(free, command, tap, tap_s)
            return
        thumb = next(iter(self._down), THUMBS[0])
        self.let_go()
        if self._over is not None and self._over != command:
            await asyncio.sleep(self._draw(p.travel_s))
        self._over = command
        self.touch(True, thumb, command)
        if tap:
            await asyncio.sleep(tap_s)
            self.touch(False, thumb, command)

    def let_go(self) -> None:
        """Lift every finger and key now."""
        for by, command in list(self._down.items()):
            self.touch(False, by, command)

    def stop(self) -> None:
        """The repeat stops (a lift of the holding finger, a new press, the page gone); a
        press not yet sent goes out first."""
        self._flush()
        if self._repeat is not None:
            self._repeat.cancel()
            self._repeat = None

    async def _overlap(self, by: str, command: Command, tap: bool, tap_s: float) -> None:
        """Press with `by` before the finger or key that holds lifts (two thumbs, keys)."""
        old = [(b, c) for b, c in self._down.items() if b != by]
        self._over = command
        self.touch(True, by, command)
        lifts = [(self._draw(OVERLAP_S), b, c) for b, c in old]
        if tap:
            lifts.append((tap_s, by, command))
        waited = 0.0
        for at, b, c in sorted(lifts, key=lambda lift: lift[0]):
            await asyncio.sleep(at - waited)
            waited = at
            self.touch(False, b, c)

    def _draw(self, span: tuple[float, float]) -> float:
        low, high = span
        return float(self.rng.uniform(low, high))

    def touch(self, down: bool, by: str, command: Command) -> None:
        """One finger or key `by` goes down on (or comes up from) the button of `command`."""
        touch = Touch(asyncio.get_running_loop().time(), down, by, command)
        for listener in self.on_touch:
            listener(touch)
        if down:  # app.js sends at once and restarts its repeat timer with every press
            self._down[by] = command
            self.stop()
            self._unsent = self.page.down(by, command)
            self._repeat = asyncio.get_running_loop().create_task(self._repeating(), name="person-repeat")
            return
        self._down.pop(by, None)
        messages = self.page.up(by)
        if self.page.held is None:
            self.stop()
        for message in messages:
            self._send(message)

    async def _repeating(self) -> None:
        # A press goes out on the loop's next turn at the same (virtual) time, as it reaches
        # the hub after the page sent it, never after a release that followed it.
        self._flush()
        while True:
            await asyncio.sleep(REPEAT_S)
            for message in self.page.repeat():
                self._send(message)

    def _flush(self) -> None:
        unsent, self._unsent = self._unsent, []
        for message in unsent:
            self._send(message)
