"""A MotorLink over any byte stream: connect, handshake, heartbeat, reconnect with backoff.

The serial and BLE adapters differ only in how bytes move; both hand a `ByteStream` opener
to `ReconnectingMotorLink`, which runs the sans-I/O `roverd.core.link.MotorProtocol` on it.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Awaitable, Callable
from typing import Protocol

from roverd.adapters.settings import LinkConfig
from roverd.core.link import (
    BoardStopped,
    FirmwareIdentified,
    LinkEvent,
    LinkLost,
    MotorProtocol,
    Rejected,
    Unexpected,
)
from roverd.errors import LinkError
from roverd.ports import Clock, LinkHealth, MonotonicClock

log = logging.getLogger(__name__)


class ByteStream(Protocol):
    """One open connection to the board."""

    async def read(self) -> bytes:
        """Some received bytes; raises LinkError when the connection is gone."""
        ...

    async def write(self, data: bytes) -> None:
        """Send bytes in order; raises LinkError when the connection is gone."""
        ...

    def write_urgent(self, data: bytes) -> None:
        """Send bytes as soon as possible without waiting (the stop byte)."""
        ...

    async def close(self) -> None: ...


Opener = Callable[[], Awaitable[ByteStream]]


class ReconnectingMotorLink:
    """MotorLink: keeps one connection alive while `run` runs; drops commands while it is down.

    After any reconnection the board is at rest and stays so until the next `drive`: a
    command given while the link was down is not replayed.
    """

    def __init__(
        self,
        opener: Opener,
        config: LinkConfig,
        *,
        name: str,
        clock: Clock | None = None,
    ) -> None:
        self._opener = opener
        self._config = config
        self._name = name
        self._clock = clock or MonotonicClock()
        self._protocol = MotorProtocol(config)
        self._stream: ByteStream | None = None
        self._wake = asyncio.Event()
        self._write_lock = asyncio.Lock()
        self._detail = "not started"
        self._connections = 0
        self._ready_event = asyncio.Event()
        self._session_ready = False

    # ------------------------------------------------------------ MotorLink

    @property
    def health(self) -> LinkHealth:
        reply_at = self._protocol.last_reply_at
        age = None if reply_at is None else max(0.0, self._clock.now() - reply_at)
        return LinkHealth(
            connected=self._stream is not None and self._protocol.ready,
            firmware=self._protocol.firmware,
            last_reply_age=age,
            detail=self._detail,
        )

    @property
    def connections(self) -> int:
        """How many connections completed the handshake so far."""
        return self._connections

    async def wait_ready(self) -> None:
        """Return once a connection has completed its handshake."""
        await self._ready_event.wait()

    async def drive(self, left: int, right: int) -> None:
        # Validates the speeds (InputError) even while the link is down, then drops them.
        if self._protocol.drive(left, right, self._clock.now()):
            self._wake.set()
            await self._flush()

    async def stop(self) -> None:
        self._protocol.stop(self._clock.now())
        if self._stream is not None:
            self._wake.set()
            await self._flush()

    def emergency_stop(self) -> None:
        """Send `!` now; LinkError when there is no connection to send it on."""
        self._protocol.emergency_stop(self._clock.now())
        stream = self._stream
        if stream is None:
            raise LinkError(
                f"{self._name}: e-stop not sent, the link is down (the firmware stops the "
                "motors 0.5 s after the last line it got)"
            )
        data = self._protocol.data_to_send()
        if data:
            stream.write_urgent(data)
        self._wake.set()

    async def run(self) -> None:
        backoff = self._config.reconnect_initial_s
        while True:
            try:
                # asyncio.timeout, not wait_for: on Python 3.11 wait_for returns the stream
                # when a cancel arrives just as it opens, and the link runs on.
                async with asyncio.timeout(self._config.connect_timeout_s):
                    stream = await self._opener()
            except (LinkError, OSError, TimeoutError) as error:
                self._detail = f"{self._name}: {error or 'connect timed out'}"
                log.warning("motor link down: %s; retrying in %.1f s", self._detail, backoff)
                await self._clock.sleep(backoff)
                backoff = min(backoff * 2, self._config.reconnect_max_s)
                continue
            try:
                await self._session(stream)
            except LinkError as error:
                self._detail = f"{self._name}: {error}"
                log.warning("motor link lost: %s", self._detail)
            finally:
                await self._end_session(stream)
            if self._session_ready:
                backoff = self._config.reconnect_initial_s
            await self._clock.sleep(backoff)
            backoff = min(backoff * 2, self._config.reconnect_max_s)

    # ------------------------------------------------------------ session

    async def _session(self, stream: ByteStream) -> None:
        self._stream = stream
        self._session_ready = False
        self._protocol.connection_made(self._clock.now())
        self._detail = f"{self._name}: connected, waiting for the firmware version"
        await self._flush()
        reader = asyncio.create_task(self._read_loop(stream))
        ticker = asyncio.create_task(self._tick_loop())
        try:
            done, _ = await asyncio.wait({reader, ticker}, return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                task.result()
        finally:
            for task in (reader, ticker):
                task.cancel()
            # asyncio.wait never raises: a cancel of this task meanwhile is not swallowed.
            await asyncio.wait((reader, ticker))
            for task in (reader, ticker):
                if not task.cancelled():
                    task.exception()  # retrieved: the reader's LinkError was handled above

    async def _end_session(self, stream: ByteStream) -> None:
        """Stop the motors on every way out of a session, then close."""
        was_ready = self._session_ready
        self._stream = None
        self._protocol.connection_lost()
        self._ready_event.clear()
        if was_ready:
            with contextlib.suppress(LinkError, OSError, TimeoutError):
                async with asyncio.timeout(0.5):
                    await stream.write(b"S\n")
        with contextlib.suppress(LinkError, OSError, TimeoutError):
            async with asyncio.timeout(1.0):
                await stream.close()

    async def _read_loop(self, stream: ByteStream) -> None:
        while True:
            data = await stream.read()
            self._handle(self._protocol.feed(data, self._clock.now()))
            await self._flush()

    async def _tick_loop(self) -> None:
        while True:
            deadline = self._protocol.next_deadline()
            if deadline is None:
                await self._wake.wait()
            else:
                delay = deadline - self._clock.now()
                if delay > 0:
                    # asyncio.timeout, not wait_for: on Python 3.11 wait_for can swallow a
                    # cancel that arrives just as the event is set, and the link ran on.
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(delay):
                            await self._wake.wait()
            self._wake.clear()
            self._handle(self._protocol.tick(self._clock.now()))
            await self._flush()

    async def _flush(self) -> None:
        async with self._write_lock:
            data = self._protocol.data_to_send()
            stream = self._stream
            if data and stream is not None:
                await stream.write(data)

    def _handle(self, events: list[LinkEvent]) -> None:
        for event in events:
            if isinstance(event, LinkLost):
                raise LinkError(event.reason)
            if isinstance(event, FirmwareIdentified) and event.compatible:
                self._connections += 1
                self._session_ready = True
                self._detail = f"{self._name}: roverd-motor {event.version} (ready)"
                self._ready_event.set()
            elif isinstance(event, BoardStopped):
                log.info("motor board stopped on its own: %s", event.reason)
            elif isinstance(event, Rejected):
                log.warning("motor board rejected %r: %s", event.line, event.reason)
            elif isinstance(event, Unexpected):
                log.debug("motor board sent %r", event.text)
