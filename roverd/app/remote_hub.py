"""The runtime's one remote policy: a RemoteSession on the event queue, the Clock and the dead-man timer.

Every remote adapter gets the same hub (roverd.ports.RemoteHub). It stamps each call with
`clock.now()`, puts the session's events on the runtime's queue, hands each reply to the
`deliver` callback of the adapter that connected that client, and `run()` releases a held
command whose repeat is late, sleeping until the session's deadline and woken when it moves.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from roverd.adapters.settings import RemoteConfig
from roverd.core.remote import ClientMessage, ErrorReply, RemoteEvent, Role, ServerMessage
from roverd.core.remote_session import Outcome, RemoteSession
from roverd.ports import Clock


class RemoteHub:
    """Runs `session` for every remote: see roverd.ports.RemoteHub for what adapters call."""

    def __init__(self, session: RemoteSession, events: asyncio.Queue[Any], clock: Clock) -> None:
        self.session = session
        self.events = events
        """The runtime's queue (a test fake remote may put events on it directly)."""
        self.clock = clock
        self._deliver: dict[str, Callable[[ServerMessage], None]] = {}
        self._deadline_moved = asyncio.Event()
        self._armed: float | None = None  # the deadline run() sleeps towards

    @classmethod
    def from_config(cls, config: RemoteConfig, events: asyncio.Queue[Any], clock: Clock) -> RemoteHub:
        """A hub with the `[remote]` limits: `hold_timeout_s` and `max_messages_per_s`."""
        return cls(RemoteSession(config.hold_timeout_s, config.max_messages_per_s), events, clock)

    # ------------------------------------------------------------------ adapters' side

    def connect(self, client: str, deliver: Callable[[ServerMessage], None], *, claim: bool = False) -> None:
        """Register `client` and where its replies go; `claim`: it drives at once."""
        self._deliver[client] = deliver
        self._apply(self.session.connect(client, self.clock.now(), claim=claim))

    def disconnect(self, client: str) -> None:
        """`client` is gone; its replies go nowhere any more."""
        outcome = self.session.disconnect(client, self.clock.now())
        self._deliver.pop(client, None)
        self._apply(outcome)

    def receive(self, client: str, message: ClientMessage | ErrorReply) -> None:
        """One decoded message (or the adapter's ErrorReply for a bad one) from `client`."""
        self._apply(self.session.receive(client, message, self.clock.now()))

    def role(self, client: str) -> Role:
        """`client`'s role now."""
        return self.session.role(client)

    @property
    def driver(self) -> str | None:
        """The client that drives, or None."""
        return self.session.driver

    @property
    def clients(self) -> tuple[str, ...]:
        """Every connected client of every remote."""
        return self.session.clients

    # ------------------------------------------------------------------ runtime's side

    async def run(self) -> None:
        """The dead-man timer, until cancelled: `tick` at each deadline of the session."""
        while True:
            self._deadline_moved.clear()
            self._emit(self.session.tick(self.clock.now()))
            deadline = self._armed = self.session.deadline
            if deadline is None:
                await self._deadline_moved.wait()
                continue
            delay = deadline - self.clock.now()
            if delay > 0:
                await self._sleep_or_moved(delay)

    async def _sleep_or_moved(self, delay: float) -> None:
        # asyncio.wait, not wait_for: neither cancels nor swallows a cancel of run() itself
        # (on Python 3.11 wait_for loses a cancel that arrives as the event is set).
        sleeper = asyncio.ensure_future(self.clock.sleep(delay))
        moved = asyncio.ensure_future(self._deadline_moved.wait())
        try:
            await asyncio.wait({sleeper, moved}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            sleeper.cancel()
            moved.cancel()

    def _apply(self, outcome: Outcome) -> None:
        self._emit(outcome.events)
        for reply in outcome.replies:
            deliver = self._deliver.get(reply.client)
            if deliver is not None:
                deliver(reply.message)
        if self.session.deadline != self._armed:
            self._deadline_moved.set()

    def _emit(self, events: list[RemoteEvent]) -> None:
        for event in events:
            self.events.put_nowait(event)
