"""Caps on the phone server's open TCP connections, in all and per address, counted from accept on."""

from __future__ import annotations

import asyncio
import logging

from websockets.asyncio.server import ServerConnection

from roverd.ports import Clock, MonotonicClock

log = logging.getLogger(__name__)


class ConnectionCaps:
    """Open TCP connections, total and per address, counted from `accept` on.

    A connection over either cap is aborted in `connection_made`, before it costs a handler,
    a handshake timeout or a file descriptor for long; refusals are logged once a second.
    """

    def __init__(self, total: int, per_address: int, clock: Clock | None = None) -> None:
        self.total = total
        self.per_address = per_address
        self.open: dict[str, int] = {}
        self.refused = 0
        self._clock = clock or MonotonicClock()
        self._reported_at = -1e9
        self._reported = 0

    def admit(self, address: str) -> bool:
        """Count a new connection from `address`; False when it must be refused."""
        if sum(self.open.values()) >= self.total or self.open.get(address, 0) >= self.per_address:
            self.refused += 1
            if self._clock.now() - self._reported_at >= 1.0:
                log.warning(
                    "refused %d connection(s) over the caps (%d in all, %d per address; last from %s)",
                    self.refused - self._reported, self.total, self.per_address, address,
                )
                self._reported_at, self._reported = self._clock.now(), self.refused
            return False
        self.open[address] = self.open.get(address, 0) + 1
        return True

    def release(self, address: str) -> None:
        """A counted connection closed."""
        left = self.open.get(address, 0) - 1
        if left > 0:
            self.open[address] = left
        else:
            self.open.pop(address, None)

    def connection_class(self) -> type[ServerConnection]:
        """A ServerConnection that passes through these caps (websockets' `create_connection`)."""
        caps = self

        class CappedConnection(ServerConnection):
            _address: str | None = None

            def connection_made(self, transport: asyncio.BaseTransport) -> None:
                peer = transport.get_extra_info("peername")
                address = str(peer[0]) if isinstance(peer, tuple) and peer else "?"
                if not caps.admit(address):
                    if isinstance(transport, asyncio.Transport):
                        transport.abort()
                    else:
                        transport.close()
                    return
                self._address = address
                super().connection_made(transport)

            def connection_lost(self, exc: Exception | None) -> None:
                if self._address is None:
                    return  # refused in connection_made: nothing was set up
                caps.release(self._address)
                self._address = None
                super().connection_lost(exc)

        return CappedConnection
