"""A BLE remote: a bleak central connected to a Nordic UART peripheral that sends command lines.

The peripheral (a button box, or a phone app in peripheral mode) notifies lines on the NUS TX
characteristic: `F`, `L`, `R` (drive, repeated while held, like the web page), `S` (stop:
latches the e-stop), `C` (clear the e-stop), `M <mode>` (idle, train_vision, training,
autonomous). Refused lines are answered with `err <reason>` on the NUS RX characteristic.
The same dead-man rule as the web remote applies; a disconnect releases and the central
reconnects with exponential backoff. The bleak client is made by an injected factory.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any, Protocol

from roverd.adapters.settings import RemoteConfig
from roverd.core.commands import Command
from roverd.core.remote import (
    MODE_NAMES,
    DriverArbiter,
    ModeName,
    RateLimiter,
    Release,
    RemoteEvent,
    Reset,
    SetMode,
    Stop,
)
from roverd.errors import LinkError

log = logging.getLogger(__name__)

NUS_SERVICE = "6e400001-b5a3-f393-e0a9-e50e24dcca9e"
NUS_RX = "6e400002-b5a3-f393-e0a9-e50e24dcca9e"
"""Central -> peripheral (write): our `err` replies."""
NUS_TX = "6e400003-b5a3-f393-e0a9-e50e24dcca9e"
"""Peripheral -> central (notify): the command lines."""

CLIENT_ID = "ble"


class BleClient(Protocol):
    """The part of bleak.BleakClient this adapter uses."""

    @property
    def is_connected(self) -> bool: ...

    async def connect(self) -> Any: ...

    async def disconnect(self) -> Any: ...

    async def start_notify(self, char_specifier: str, callback: Callable[..., Any]) -> None: ...

    async def write_gatt_char(
        self, char_specifier: str, data: bytes, response: bool | None = None
    ) -> None: ...


ClientFactory = Callable[[Callable[[], None]], Awaitable[BleClient]]
"""Given the disconnect callback, find the peripheral and return an unconnected client."""


class LineDecoder:
    """Bytes in, complete lines out; a line longer than `max_bytes` is dropped whole."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._buffer = bytearray()
        self._overflow = False
        self.dropped = 0

    def feed(self, data: bytes) -> list[str]:
        """The lines completed by `data` (without line ends, stripped, non-empty)."""
        lines: list[str] = []
        for byte in data:
            if byte in (0x0A, 0x0D):
                if self._overflow:
                    self.dropped += 1
                elif self._buffer:
                    text = self._buffer.decode("utf-8", "replace").strip()
                    if text:
                        lines.append(text)
                self._buffer.clear()
                self._overflow = False
            elif not self._overflow:
                self._buffer.append(byte)
                if len(self._buffer) > self.max_bytes:
                    self._buffer.clear()
                    self._overflow = True
        return lines


def parse_line(line: str) -> Command | RemoteEvent | str:
    """A Command to hold, an event, or an error text naming what was wrong. Never raises."""
    text = line.strip()
    word, _, rest = text.partition(" ")
    upper = word.upper()
    if upper in ("F", "L", "R") and not rest:
        return Command.from_letter(upper)
    if upper == "S" and not rest:
        return Stop(CLIENT_ID)
    if upper == "C" and not rest:
        return Reset(CLIENT_ID)
    if upper == "M":
        mode = rest.strip().lower()
        if mode in MODE_NAMES:
            name: ModeName = mode
            return SetMode(name, CLIENT_ID)
        return f"mode {mode!r} unknown; one of {', '.join(MODE_NAMES)}"
    return f"line {text[:40]!r} unknown; send F, L, R, S, C or M <mode>"


async def bleak_factory(config: RemoteConfig, scan_timeout: float = 10.0) -> ClientFactory:
    """The real factory: scan for the configured address or name, then a BleakClient."""
    from bleak import BleakClient, BleakScanner

    async def make(on_disconnect: Callable[[], None]) -> BleClient:
        if config.ble_address:
            device = await BleakScanner.find_device_by_address(config.ble_address, timeout=scan_timeout)
        else:
            device = await BleakScanner.find_device_by_name(config.ble_name, timeout=scan_timeout)
        if device is None:
            wanted = config.ble_address or config.ble_name
            raise LinkError(
                f"BLE remote {wanted!r} not found in {scan_timeout:g} s; is it on and advertising "
                "the Nordic UART Service? (remote.ble_address / remote.ble_name)"
            )
        client: BleClient = BleakClient(device, disconnected_callback=lambda _c: on_disconnect())
        return client

    return make


class BleRemote:
    """Keep a BLE remote connected and turn its lines into RemoteEvents; see roverd.ports.RemoteChannel."""

    def __init__(
        self,
        factory: ClientFactory | None,
        hold_timeout: float = 0.3,
        max_line_bytes: int = 64,
        max_lines_per_s: float = 40.0,
        backoff_initial: float = 0.5,
        backoff_max: float = 10.0,
        config: RemoteConfig | None = None,
        now: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
    ) -> None:
        self._factory = factory
        self._config = config
        self.hold_timeout = hold_timeout
        self.max_line_bytes = max_line_bytes
        self.max_lines_per_s = max_lines_per_s
        self.backoff_initial = backoff_initial
        self.backoff_max = backoff_max
        self._now = now
        self._sleep = sleep
        self.connected = False
        self.connections = 0
        self.failures = 0
        self.last_error = ""

    @classmethod
    def from_config(cls, config: RemoteConfig) -> BleRemote:
        """A BLE remote for `config.ble_address` (or `ble_name`) with the real bleak client."""
        return cls(
            None,
            hold_timeout=config.hold_timeout_s,
            max_line_bytes=min(config.max_message_bytes, 256),
            max_lines_per_s=config.max_messages_per_s,
            backoff_max=config.ble_reconnect_max_s,
            config=config,
        )

    def publish_status(self, status: dict[str, object]) -> None:
        """A button box has no screen: nothing to send."""

    def publish_frame(self, jpeg: bytes) -> None:
        """A button box has no screen: frames are not sent over BLE."""

    async def run(self, events: asyncio.Queue[RemoteEvent]) -> None:
        """Connect, serve, reconnect with exponential backoff; until cancelled."""
        if self._factory is None:
            assert self._config is not None
            self._factory = await bleak_factory(self._config)
        delay = self.backoff_initial
        while True:
            if await self._session(self._factory, events):
                delay = self.backoff_initial
            await self._sleep(delay)
            delay = min(delay * 2.0, self.backoff_max)

    async def _session(self, factory: ClientFactory, events: asyncio.Queue[RemoteEvent]) -> bool:
        """One connection, from connect to disconnect; True if it got connected."""
        gone = asyncio.Event()
        inbox: asyncio.Queue[bytes] = asyncio.Queue(maxsize=64)

        def on_data(_sender: object, data: bytearray) -> None:
            with contextlib.suppress(asyncio.QueueFull):  # a flooding box loses lines, not memory
                inbox.put_nowait(bytes(data))

        try:
            client = await factory(gone.set)
            await client.connect()
            await client.start_notify(NUS_TX, on_data)
        except (LinkError, OSError, TimeoutError) as error:
            self._failed(error)
            return False
        except Exception as error:  # bleak raises its own BleakError family
            if type(error).__module__.split(".")[0] != "bleak":
                raise
            self._failed(error)
            return False
        self.connected = True
        self.connections += 1
        log.info("BLE remote connected")
        arbiter = DriverArbiter(self.hold_timeout)
        arbiter.claim(CLIENT_ID)
        decoder = LineDecoder(self.max_line_bytes)
        limiter = RateLimiter(self.max_lines_per_s)
        try:
            while not gone.is_set() and client.is_connected:
                for event in await self._next_lines(inbox, gone, arbiter, decoder, limiter, client):
                    await events.put(event)
        finally:
            self.connected = False
            await events.put(Release("BLE remote disconnected"))
            with contextlib.suppress(Exception):
                await client.disconnect()
        return True

    async def _next_lines(
        self,
        inbox: asyncio.Queue[bytes],
        gone: asyncio.Event,
        arbiter: DriverArbiter,
        decoder: LineDecoder,
        limiter: RateLimiter,
        client: BleClient,
    ) -> list[RemoteEvent]:
        deadline = arbiter.deadline
        timeout = None if deadline is None else max(0.0, deadline - self._now())
        get = asyncio.ensure_future(inbox.get())
        lost = asyncio.ensure_future(gone.wait())
        try:
            done, _ = await asyncio.wait({get, lost}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in (get, lost):
                task.cancel()
        out: list[RemoteEvent] = []
        if get in done:
            for line in decoder.feed(get.result()):
                out.extend(await self._line(line, arbiter, limiter, client))
        out.extend(arbiter.tick(self._now()))
        return out

    async def _line(
        self, line: str, arbiter: DriverArbiter, limiter: RateLimiter, client: BleClient
    ) -> list[RemoteEvent]:
        parsed = parse_line(line)
        if isinstance(parsed, Stop):  # never rate-limited
            return [parsed]
        if not limiter.allow(self._now()):
            return []
        if isinstance(parsed, str):
            log.warning("BLE remote: %s", parsed)
            with contextlib.suppress(Exception):
                await client.write_gatt_char(NUS_RX, f"err {parsed}\n".encode()[:180], False)
            return []
        if isinstance(parsed, Command):
            return arbiter.drive(CLIENT_ID, parsed, self._now())
        return [parsed]

    def _failed(self, error: BaseException) -> None:
        self.failures += 1
        self.last_error = str(error) or type(error).__name__
        log.warning("BLE remote: connection failed: %s", self.last_error)
