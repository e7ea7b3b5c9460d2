"""Motor-link protocol, sans-I/O: encode commands, match replies, heartbeat and loss deadlines.

The firmware (firmware/roverd_motor) answers every line in order: `D<l>,<r>` and `S` with
`ok`, `?` with `roverd-motor <version>`, a bad line with `err <reason>`. It also sends three
lines on its own: `boot` after a reset, `stop` when its 500 ms link watchdog stopped the
motors, and `estop` after the out-of-band `!` byte (every line sent before it is void).

`MotorProtocol` keeps the state of one connection. An adapter calls `connection_made`,
passes received bytes to `feed`, calls `tick` at `next_deadline()`, and writes whatever
`data_to_send()` returns. Time is always a parameter.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Literal

from pydantic import Field

from roverd.core.settings import Section
from roverd.errors import InputError

SPEED_MAX = 255
FIRMWARE_NAME = "roverd-motor"
PROTOCOL_MAJOR = 1
ESTOP_BYTE = b"!"
REPLY_MAX = 128  # longest reply line accepted; the firmware's longest is 20 bytes
FIRMWARE_WATCHDOG_S = 0.5  # the firmware stops the motors after this long without a line


class LinkTiming(Section):
    """How often to send and how long to wait; the [link] section (`LinkConfig`) extends it."""

    heartbeat_s: float = Field(0.1, gt=0.0, le=0.45)  # below the firmware's 0.5 s watchdog
    reply_timeout_s: float = Field(0.3, gt=0.0, le=10.0)
    probe_interval_s: float = Field(1.0, gt=0.0, le=60.0)
    handshake_timeout_s: float = Field(3.0, gt=0.0, le=60.0)
    max_outstanding: int = Field(4, ge=1, le=5)  # the firmware buffers 64 bytes


# ---------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class Replied:
    """The board accepted `line` (`ok`, or the version for `?`) after `rtt` seconds."""

    line: str
    reply: str
    rtt: float


@dataclass(frozen=True, slots=True)
class Rejected:
    """The board answered `line` with `err <reason>`; the motors kept their state."""

    line: str
    reason: str


@dataclass(frozen=True, slots=True)
class FirmwareIdentified:
    """The board named its firmware; `compatible` when the major version matches."""

    version: str
    compatible: bool


@dataclass(frozen=True, slots=True)
class BoardStopped:
    """The board stopped the motors on its own: link watchdog, `!` acknowledged, or a reset."""

    reason: Literal["watchdog", "estop", "boot"]


@dataclass(frozen=True, slots=True)
class LinkLost:
    """The connection is dead (no reply in time, wrong firmware); reconnect."""

    reason: str


@dataclass(frozen=True, slots=True)
class Unexpected:
    """A line that answers nothing that was sent (noise, a late reply)."""

    text: str


LinkEvent = Replied | Rejected | FirmwareIdentified | BoardStopped | LinkLost | Unexpected


# ---------------------------------------------------------------- encoding


def encode_drive(left: int, right: int) -> bytes:
    """`D<left>,<right>\\n`; InputError unless both are ints in -255..255."""
    for name, value in (("left", left), ("right", right)):
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"drive {name} speed must be an int, got {value!r}")
        if not -SPEED_MAX <= value <= SPEED_MAX:
            raise InputError(f"drive {name} speed must be in -{SPEED_MAX}..{SPEED_MAX}, got {value}")
    return f"D{left},{right}\n".encode("ascii")


def parse_version(text: str) -> str | None:
    """The version in `roverd-motor 1.2.3`, or None if the line is not a version reply."""
    name, _, version = text.partition(" ")
    if name != FIRMWARE_NAME or not version:
        return None
    return version


def version_compatible(version: str, major: int = PROTOCOL_MAJOR) -> bool:
    """True when the version's major number equals `major`."""
    head = version.split(".", 1)[0]
    return head.isdigit() and int(head) == major


# ---------------------------------------------------------------- the protocol


@dataclass(slots=True)
class _Sent:
    line: str
    at: float


class MotorProtocol:
    """State of one connection to the motor board; no I/O, no clock of its own."""

    def __init__(self, timing: LinkTiming | None = None, major: int = PROTOCOL_MAJOR) -> None:
        self.timing = timing or LinkTiming()
        self.major = major
        self._out = bytearray()
        self._inbuf = bytearray()
        self._discarding = False
        self._outstanding: deque[_Sent] = deque()
        self._target = (0, 0)
        self._target_sent = True
        self._open = False
        self._ready = False
        self._lost: str | None = None
        self._connected_at = 0.0
        self._last_sent_at = 0.0
        self._last_reply_at: float | None = None
        self._estop_at: float | None = None
        self.firmware: str | None = None
        self.last_rtt: float | None = None

    # ------------------------------------------------------------ state

    @property
    def ready(self) -> bool:
        """Handshake done with compatible firmware, link not lost: drive commands are sent."""
        return self._ready and self._lost is None

    @property
    def lost(self) -> str | None:
        """Why the link was declared lost, or None."""
        return self._lost

    @property
    def target(self) -> tuple[int, int]:
        """The speeds the host last asked for on this connection (zero after any stop)."""
        return self._target

    @property
    def outstanding(self) -> int:
        """Lines sent that have no reply yet."""
        return len(self._outstanding)

    @property
    def last_reply_at(self) -> float | None:
        return self._last_reply_at

    # ------------------------------------------------------------ commands

    def connection_made(self, now: float) -> None:
        """A fresh connection: forget everything, stop nothing, ask for the version."""
        self._out.clear()
        self._inbuf.clear()
        self._discarding = False
        self._outstanding.clear()
        self._target = (0, 0)
        self._target_sent = True
        self._open = True
        self._ready = False
        self._lost = None
        self._connected_at = now
        self._last_reply_at = None
        self._estop_at = None
        self.firmware = None
        # The newline ends whatever partial line the board may hold from before.
        self._out += b"\n"
        self._send_line("?", now)

    def connection_lost(self) -> None:
        """The transport closed; nothing more is sent until connection_made."""
        self._open = False
        self._ready = False
        self._target = (0, 0)
        self._outstanding.clear()
        self._out.clear()

    def drive(self, left: int, right: int, now: float) -> bool:
        """Ask for track speeds; False (nothing sent) unless the link is ready.

        The same speeds again within one heartbeat are not resent; when `max_outstanding`
        lines await replies the newest speeds are sent as soon as one is answered.
        """
        line = encode_drive(left, right).decode("ascii").rstrip("\n")
        if not self.ready:
            return False
        same = (left, right) == self._target and self._target_sent
        if same and now - self._last_sent_at < self.timing.heartbeat_s:
            return True
        self._target = (left, right)
        self._target_sent = False
        if len(self._outstanding) < self.timing.max_outstanding:
            self._send_line(line, now)
            self._target_sent = True
        return True

    def stop(self, now: float) -> bool:
        """Stop both tracks (`S`, sent even when the outstanding limit is reached)."""
        if not self.ready:
            self._target = (0, 0)
            return False
        self._target = (0, 0)
        self._target_sent = True
        self._send_line("S", now)
        return True

    def emergency_stop(self, now: float) -> None:
        """Queue the `!` byte ahead of everything else; the board answers `estop`."""
        self._target = (0, 0)
        self._target_sent = True
        if not self._open:
            return
        self._out[:0] = ESTOP_BYTE
        if self._estop_at is None:
            self._estop_at = now

    def data_to_send(self) -> bytes:
        """Bytes the adapter must write now (and forget)."""
        data = bytes(self._out)
        self._out.clear()
        return data

    # ------------------------------------------------------------ input

    def feed(self, data: bytes, now: float) -> list[LinkEvent]:
        """Bytes received from the board -> events (one per complete line, in order)."""
        events: list[LinkEvent] = []
        if not self._open or self._lost is not None:
            return events
        for byte in data:
            if byte == 0x0A:
                if self._discarding:
                    events.append(Unexpected(f"reply longer than {REPLY_MAX} bytes dropped"))
                else:
                    text = self._inbuf.decode("ascii", errors="replace").strip("\r")
                    if text:
                        events.extend(self._on_line(text, now))
                self._inbuf.clear()
                self._discarding = False
            elif not self._discarding:
                if len(self._inbuf) >= REPLY_MAX:
                    self._discarding = True
                    self._inbuf.clear()
                else:
                    self._inbuf.append(byte)
        return events

    def tick(self, now: float) -> list[LinkEvent]:
        """Send heartbeats and probes that are due; declare the link lost when replies are late."""
        events: list[LinkEvent] = []
        if not self._open or self._lost is not None:
            return events
        if not self._ready:
            if now - self._connected_at >= self.timing.handshake_timeout_s:
                return [
                    self._lose(
                        f"no `{FIRMWARE_NAME}` version reply within "
                        f"{self.timing.handshake_timeout_s:g} s of connecting; is the firmware "
                        "flashed (`roverd firmware flash`) and the baud rate 115200?"
                    )
                ]
            oldest = self._outstanding[0] if self._outstanding else None
            if oldest is None or now - oldest.at >= self.timing.reply_timeout_s:
                # A board that resets on open is in its bootloader for up to a second: ask again.
                self._outstanding.clear()
                self._out += b"\n"
                self._send_line("?", now)
            return events
        if self._estop_at is not None and now - self._estop_at >= self.timing.reply_timeout_s:
            return [self._lose(f"no `estop` within {self.timing.reply_timeout_s:g} s of the stop byte")]
        if self._outstanding:
            oldest = self._outstanding[0]
            if now - oldest.at >= self.timing.reply_timeout_s:
                return [self._lose(f"no reply to {oldest.line!r} within {self.timing.reply_timeout_s:g} s")]
        if len(self._outstanding) < self.timing.max_outstanding:
            if self._target != (0, 0):
                if not self._target_sent or now - self._last_sent_at >= self.timing.heartbeat_s:
                    self._send_line(self._drive_line(), now)
                    self._target_sent = True
            elif not self._outstanding and now - self._last_sent_at >= self.timing.probe_interval_s:
                self._send_line("?", now)
        return events

    def next_deadline(self) -> float | None:
        """When `tick` has something to do next, or None while nothing can happen."""
        if not self._open or self._lost is not None:
            return None
        if not self._ready:
            retry = (
                self._outstanding[0].at + self.timing.reply_timeout_s
                if self._outstanding
                else self._connected_at
            )
            return min(retry, self._connected_at + self.timing.handshake_timeout_s)
        deadlines: list[float] = []
        if self._outstanding:
            deadlines.append(self._outstanding[0].at + self.timing.reply_timeout_s)
        if self._estop_at is not None:
            deadlines.append(self._estop_at + self.timing.reply_timeout_s)
        if len(self._outstanding) < self.timing.max_outstanding:
            if self._target != (0, 0):
                due = self._last_sent_at + self.timing.heartbeat_s
                deadlines.append(self._last_sent_at if not self._target_sent else due)
            elif not self._outstanding:
                deadlines.append(self._last_sent_at + self.timing.probe_interval_s)
        return min(deadlines) if deadlines else None

    # ------------------------------------------------------------ internals

    def _drive_line(self) -> str:
        return f"D{self._target[0]},{self._target[1]}"

    def _send_line(self, line: str, now: float) -> None:
        self._out += line.encode("ascii") + b"\n"
        self._outstanding.append(_Sent(line, now))
        self._last_sent_at = now

    def _lose(self, reason: str) -> LinkLost:
        self._lost = reason
        self._ready = False
        self._target = (0, 0)
        self._outstanding.clear()
        return LinkLost(reason)

    def _on_line(self, text: str, now: float) -> list[LinkEvent]:
        if text == "boot":
            self._outstanding.clear()
            self._estop_at = None
            self._target = (0, 0)
            self._target_sent = True
            self._last_reply_at = now
            return [BoardStopped("boot")]
        if text == "stop":
            self._target = (0, 0)
            self._target_sent = True
            self._last_reply_at = now
            return [BoardStopped("watchdog")]
        if text == "estop":
            self._outstanding.clear()
            self._estop_at = None
            self._last_reply_at = now
            return [BoardStopped("estop")]
        version = parse_version(text)
        if not self._ready:
            if version is None:
                return [Unexpected(text)]  # bootloader noise, a reply from before the reset
            return self._identified(version, now)
        if not self._outstanding:
            return [Unexpected(text)]
        sent = self._outstanding[0]
        if version is not None:
            if sent.line != "?":
                return [Unexpected(text)]
            self._reply(now)
            self.firmware = version
            return [Replied(sent.line, text, now - sent.at)]
        if text == "ok" and sent.line != "?":
            rtt = self._reply(now)
            return [Replied(sent.line, text, rtt)]
        if text.startswith("err "):
            self._reply(now)
            return [Rejected(sent.line, text[4:])]
        return [Unexpected(text)]

    def _reply(self, now: float) -> float:
        sent = self._outstanding.popleft()
        self._last_reply_at = now
        self.last_rtt = now - sent.at
        return self.last_rtt

    def _identified(self, version: str, now: float) -> list[LinkEvent]:
        self._outstanding.clear()
        self._last_reply_at = now
        self.firmware = version
        compatible = version_compatible(version, self.major)
        event = FirmwareIdentified(version, compatible)
        if not compatible:
            return [
                event,
                self._lose(
                    f"firmware {FIRMWARE_NAME} {version} does not speak protocol {self.major}.x; "
                    f"flash the firmware of this roverd with `roverd firmware flash --port PORT`"
                ),
            ]
        self._ready = True
        return [event]
