"""The interfaces between the runtime and the outside world: camera, motor link, remote, clock.

Each has a real adapter (roverd.adapters) and a simulated one (roverd.sim); the runtime
is given instances chosen by configuration and never imports a backend directly.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from roverd.errors import ClockError, InputError

if TYPE_CHECKING:
    from roverd.core.remote import ClientMessage, ErrorReply, Role, ServerMessage

FrameArray = npt.NDArray[np.uint8]


class Frame:
    """One camera image (BGR uint8, H x W x 3) with its capture time and sequence number.

    `t` is when the image was captured where the camera says so (Picamera2: the start of the
    exposure), else when it was read. It must be on the control loop's clock (the runtime's
    `Clock`, `clock.now()`: the wall's monotonic clock on the rover, virtual time under
    `roverd/app/lab/virtual_time.py`), because the control loop compares it with its own
    times (a frame taken before a step ended is not that step's decision frame; a stale
    camera is one whose newest `t` is old). A camera written outside this repository must
    stamp its frames with that clock, not with `time.time()`.

    A frame may be developed on demand: with `image` None, `develop()` makes the image the
    first time it is read (the simulated camera renders only the frames somebody looks at).
    """

    __slots__ = ("_develop", "_image", "_size", "seq", "t")

    def __init__(
        self, image: FrameArray | None, t: float, seq: int,
        develop: Callable[[], FrameArray] | None = None, size: tuple[int, int] | None = None,
    ) -> None:
        """`size` (height, width): what `develop` will make, known before it runs."""
        if image is None and (develop is None or size is None):
            raise InputError(f"frame {seq}: give an image, or develop=... with its size=(h, w)")
        self._image = image
        self._develop = develop
        self._size = (int(image.shape[0]), int(image.shape[1])) if image is not None else size
        self.t = t
        self.seq = seq

    @property
    def size(self) -> tuple[int, int]:
        """(height, width) of the image, without developing it."""
        assert self._size is not None
        return self._size

    @property
    def image(self) -> FrameArray:
        """The image (developed now if it was not yet)."""
        if self._image is None:
            assert self._develop is not None
            self._image, self._develop = self._develop(), None
        return self._image

    @property
    def developed(self) -> bool:
        """Whether the image exists yet."""
        return self._image is not None

    def __repr__(self) -> str:
        return f"Frame(seq={self.seq}, t={self.t:.4f}, developed={self.developed})"


class FrameSlot:
    """The newest frame of a camera and the tasks waiting for a newer one.

    Every Camera keeps frames this way: one slot, never a queue, so a frame nobody took
    before the next arrived is dropped. Use it on the event loop (a reader thread hands
    frames over with `loop.call_soon_threadsafe(slot.publish, frame)`).
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._latest: Frame | None = None
        self._arrived = asyncio.Event()
        self._closed: str | None = "not started; call start() first"

    def open(self) -> None:
        """Accept waiters (the camera started)."""
        self._closed = None

    def close(self, reason: str = "closed") -> None:
        """Wake every waiter with CameraError(reason) (the camera stopped)."""
        self._closed = reason
        self._arrived.set()

    def publish(self, frame: Frame) -> None:
        """Make `frame` the newest and wake the waiters."""
        self._latest = frame
        arrived, self._arrived = self._arrived, asyncio.Event()
        arrived.set()

    def latest(self) -> Frame | None:
        """The newest frame, or None before the first."""
        return self._latest

    async def next_frame(self, after_seq: int) -> Frame:
        """Wait for a frame newer than `after_seq` (-1 for any)."""
        while True:
            frame = self._latest
            if frame is not None and frame.seq > after_seq:
                return frame
            if self._closed is not None:
                from roverd.errors import CameraError

                raise CameraError(f"{self.name}: {self._closed}")
            await self._arrived.wait()


@dataclass(frozen=True, slots=True)
class LinkHealth:
    """What the motor link reports about itself."""

    connected: bool
    firmware: str | None = None
    last_reply_age: float | None = None
    detail: str = ""


class EventSink(Protocol):
    """Where a part reports what happened: `sink("camera_open", source="0")` (the daemon's
    EventLog is one; a part given none logs through the `logging` module)."""

    def __call__(self, event: str, **fields: object) -> None: ...


def logging_sink(name: str) -> EventSink:
    """An EventSink that writes `event key=value ...` to the `logging` logger `name`."""
    import logging

    logger = logging.getLogger(name)

    def sink(event: str, **fields: object) -> None:
        level = str(fields.get("level", "info")).upper()
        detail = " ".join(f"{key}={value}" for key, value in fields.items() if key != "level")
        logger.log(logging.getLevelName(level) if level in ("WARNING", "ERROR") else logging.INFO,
                   "%s %s", event, detail)

    return sink


# How far the brightness (exposure x gain) may move, relative, before the road's colours count
# as sampled under other settings; and each colour gain, or the colour temperature.
BRIGHTNESS_TOLERANCE = 0.2
BALANCE_TOLERANCE = 0.1


def _moved(then: float, now: float, tolerance: float) -> bool:
    return then > 0 and now > 0 and abs(math.log(now / then)) > math.log1p(tolerance)


@dataclass(frozen=True, slots=True)
class CameraSettings:
    """The exposure, gain and white balance a camera took its newest frame under, as it reports
    them (None: not reported). `held`: each of them is fixed (by [camera] or a hold), so none
    moves by itself. White balance is either [red, blue] `colour_gains` (Picamera2, the
    simulator) or a colour temperature `white_balance_k` (V4L2)."""

    exposure_us: float | None = None
    gain: float | None = None
    colour_gains: tuple[float, float] | None = None
    white_balance_k: float | None = None
    held: bool = False

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready form (the road library's record, the status)."""
        return {
            "exposure_us": self.exposure_us,
            "gain": self.gain,
            "colour_gains": list(self.colour_gains) if self.colour_gains is not None else None,
            "white_balance_k": self.white_balance_k,
            "held": self.held,
        }

    @classmethod
    def from_dict(cls, data: object) -> CameraSettings:
        """The settings `to_dict` wrote; InputError naming the field that is wrong."""
        if not isinstance(data, dict):
            raise InputError(f"camera settings: expected an object, got {data!r}")
        unknown = set(data) - {"exposure_us", "gain", "colour_gains", "white_balance_k", "held"}
        if unknown:
            raise InputError(f"camera settings: unknown field(s) {sorted(unknown)}")

        def number(name: str) -> float | None:
            value = data.get(name)
            if value is None:
                return None
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
                    or value < 0:
                raise InputError(f"camera settings: {name} = {value!r} is not a number >= 0")
            return float(value)

        gains = data.get("colour_gains")
        pair: tuple[float, float] | None = None
        if gains is not None:
            if not isinstance(gains, list | tuple) or len(gains) != 2 or not all(
                isinstance(g, int | float) and not isinstance(g, bool) and math.isfinite(g) and g > 0
                for g in gains
            ):
                raise InputError(f"camera settings: colour_gains = {gains!r} is not [red, blue] gains > 0")
            pair = (float(gains[0]), float(gains[1]))
        held = data.get("held", False)
        if not isinstance(held, bool):
            raise InputError(f"camera settings: held = {held!r} is not true or false")
        return cls(number("exposure_us"), number("gain"), pair, number("white_balance_k"), held)

    @property
    def known(self) -> bool:
        """Whether the camera reported anything at all."""
        return any(v is not None for v in (self.exposure_us, self.gain, self.colour_gains,
                                           self.white_balance_k))

    def describe(self) -> str:
        """`exposure 8000 us, gain 2, colour gains [1.80, 1.50] (held)`."""
        parts = [f"{name} {text}" for name, text in self._texts().items() if text]
        return (", ".join(parts) or "nothing reported") + (" (held)" if self.held else "")

    def _texts(self) -> dict[str, str]:
        wb = self.colour_gains
        return {
            "exposure": f"{self.exposure_us:.0f} us" if self.exposure_us is not None else "",
            "gain": f"{self.gain:.3g}" if self.gain is not None else "",
            "white balance": f"[{wb[0]:.2f}, {wb[1]:.2f}]" if wb is not None else (
                f"{self.white_balance_k:.0f} K" if self.white_balance_k is not None else ""),
        }

    def changes_since(self, sampled: CameraSettings) -> list[str]:
        """What moved from `sampled` to these settings far enough to change the road's colours
        (`exposure 8000 us -> 12000 us`); empty when nothing did. The brightness is exposure x
        gain (an automatic exposure trades one for the other), compared over what both report."""
        then, now = sampled._texts(), self._texts()
        changes: list[str] = []
        pairs = [(sampled.exposure_us, self.exposure_us), (sampled.gain, self.gain)]
        both = [(a, b) for a, b in pairs if a is not None and b is not None]
        brightness = (math.prod(a for a, _ in both), math.prod(b for _, b in both))
        if both and _moved(*brightness, BRIGHTNESS_TOLERANCE):
            changes += [f"{name} {then[name]} -> {now[name]}" for name in ("exposure", "gain")
                        if then[name] and now[name] and then[name] != now[name]]
        wb_then, wb_now = sampled.colour_gains, self.colour_gains
        k_then, k_now = sampled.white_balance_k, self.white_balance_k
        if wb_then is not None and wb_now is not None:
            balance = any(_moved(a, b, BALANCE_TOLERANCE) for a, b in zip(wb_then, wb_now, strict=True))
        elif k_then is not None and k_now is not None:
            balance = _moved(k_then, k_now, BALANCE_TOLERANCE)
        else:  # one kind then, the other now (another camera), or not reported
            balance = bool(then["white balance"] and now["white balance"])
        if balance:
            changes.append(f"white balance {then['white balance']} -> {now['white balance']}")
        return changes


@runtime_checkable
class Clock(Protocol):
    """Monotonic time and sleeping; the simulator can run it faster than the wall."""

    def now(self) -> float: ...

    async def sleep(self, seconds: float) -> None: ...


@runtime_checkable
class Camera(Protocol):
    """A source of frames that keeps only the newest one, each stamped on the control loop's
    clock (`Frame.t`)."""

    async def start(self) -> None: ...

    async def close(self) -> None: ...

    def latest(self) -> Frame | None:
        """The newest frame, or None before the first one arrives."""
        ...

    async def next_frame(self, after_seq: int) -> Frame:
        """Wait for a frame newer than `after_seq` (use -1 for any)."""
        ...

    @property
    def fps(self) -> float: ...

    def colour_settings(self) -> CameraSettings | None:
        """The exposure, gain and white balance of the newest frame (None: the camera cannot say)."""
        ...

    def hold_colours(self, settings: CameraSettings | None) -> None:
        """From the next frame on, and at every reopen, hold exposure, gain and white balance at
        `settings`: each one the camera's configuration leaves automatic and `settings` gives (a
        value the configuration fixes stays). None: back to the configured settings."""
        ...


@runtime_checkable
class MotorLink(Protocol):
    """The link to the motor board: wheel speeds in -255..255, stop, health."""

    async def run(self) -> None:
        """Keep the link alive (connect, reconnect, heartbeat) until cancelled; stops on exit."""
        ...

    async def drive(self, left: int, right: int) -> None: ...

    async def stop(self) -> None: ...

    def emergency_stop(self) -> None:
        """Stop at once without waiting (sends the out-of-band stop byte where possible)."""
        ...

    @property
    def health(self) -> LinkHealth: ...


@runtime_checkable
class RemoteHub(Protocol):
    """The runtime's one remote policy, as an adapter sees it (roverd.app.daemon.remote_hub).

    An adapter registers each of its clients with `connect`, hands over every message it
    decoded with `receive` and says `disconnect` when the client is gone; the hub puts the
    events on the runtime's queue and calls `deliver` with the replies for that client.
    """

    def connect(
        self,
        client: str,
        deliver: Callable[[ServerMessage], None],
        *,
        claim: bool = False,
        keepalive: bool = True,
        press_claims: bool = False,
    ) -> None:
        """`client` (an id unique across remotes) arrived; `deliver` must not block or raise.
        `claim`: it becomes the driver at once. `keepalive=False`: its transport supervises the
        connection, so it counts as watching while connected; otherwise it must keep talking
        (the page pings) to count as a person watching Autonomous. `press_claims`: its drive
        press claims when nobody drives (a BLE box has no claim button)."""
        ...

    def disconnect(self, client: str) -> None:
        """`client` is gone: only its own hold is released (if it drove)."""
        ...

    def receive(self, client: str, message: ClientMessage | ErrorReply) -> None:
        """A message from `client`, or the ErrorReply the adapter made of a bad one."""
        ...

    def role(self, client: str) -> Role:
        """The client's role: driver or watcher."""
        ...

    @property
    def driver(self) -> str | None:
        """The client that drives, or None."""
        ...

    @property
    def clients(self) -> tuple[str, ...]:
        """Every connected client of every remote."""
        ...


class BoxPairing(Protocol):
    """Which BLE button boxes may connect, as the BLE remote asks it (roverd.app.state.paired_boxes)."""

    def is_paired(self, address: str) -> bool:
        """True when the box with this (normalised) address is paired or configured."""
        ...

    def seen(self, address: str, name: str) -> bool:
        """An unpaired box was found (listed in the status for pairing from the page); True
        the first time this address is seen, so it is logged once."""
        ...


@runtime_checkable
class RemoteChannel(Protocol):
    """A remote (phone page, BLE button box) as the runtime sees it."""

    async def run(self, hub: RemoteHub) -> None:
        """Serve until cancelled, handing every client and message to `hub`."""
        ...

    def publish_status(self, status: dict[str, object]) -> None:
        """Send this status to every client soon; never blocks."""
        ...

    def publish_frame(self, jpeg: bytes, camera: int = -1) -> None:
        """Offer the newest JPEG (of camera frame `camera`, -1: unknown) to every client; a
        client still busy with the last one skips it."""
        ...


class MonotonicClock:
    """The wall clock: time.monotonic and asyncio.sleep."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(seconds)


class LoopClock:
    """The running event loop's time and asyncio.sleep: what asyncio.timeout and every timer
    of the loop follow. On asyncio's standard loops that is time.monotonic, the wall clock;
    under roverd.app.lab.virtual_time it is virtual time. Ask it from a task: outside a running
    loop it raises ClockError."""

    def now(self) -> float:
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            raise ClockError("LoopClock.now(): no event loop runs in this thread; read the clock from "
                             "a task (a part built before the loop starts reads it on first use)") from None
        return loop.time()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(seconds)
