"""The one remote policy, sans-I/O: who drives, who watches, rate limits and the dead-man rule.

Every remote (the phone pages, the BLE button box) hands its clients' messages to one
`RemoteSession`, so there is one driver across all of them and one set of rules:

- STOP: anyone, driver or watcher, at any rate; never rate-limited, never refused.
- Everything else counts against the client's token bucket (`max_messages_per_s`, burst as
  large); a refused message is dropped, and the first and every 50th refusal of a client
  get an ErrorReply with field `(rate)`.
- A bad message (the adapter's ErrorReply from parsing) is answered with that ErrorReply.
- `ping` is answered with a `pong` for anyone; `claim` makes the client the driver (the latest
  asker wins; the previous driver becomes a watcher and its held command is released).
- `cases` (the stored cases, to review them) is answered for anyone, at most
  `CASE_LISTS_PER_S` a second per client (a list of a full store is ~0.5 MB and a few ms on
  the loop; more get an ErrorReply with field `(rate)`): it comes out as a `ListCases`
  request (`Outcome.case_lists`) the hub answers from the case store.
- `drive`, `release`, `reset`, `mode`, `pair`, `unpair` and the changes of the teaching data
  (`undo`, `exclude`, `clear`, `fresh_lineage`: `EditData` events) are the driver's; from a watcher
  they are refused with "<type>: <who> drives and you are watching; send claim to drive".
  A client connected with `press_claims` (the BLE box, which has no claim button) claims with
  its drive press (or its "go on") when nobody drives; when somebody else drives the press is
  refused so.
- A driver that leaves is remembered: when the same client id comes back before anyone else
  claimed (a BLE dropout and reconnect), it drives again; otherwise it comes back watching.
  Nobody else's role changes either way, and nothing is driven until its next press.
- `pair`/`unpair` from the driver come out as `PairBox` requests (`Outcome.pairings`) for the
  paired-box list; they are not events for the runtime's queue.
- A held drive command expires `hold_timeout` after its last repeat (`tick`); the driver
  leaving releases it, a watcher leaving changes nothing for the driver.
- Supervision: a person watches while some connected client was heard (any message, a ping
  included) within `autonomy_timeout`, or is a client whose transport supervises itself (a
  BLE box, `keepalive=False`). When that stops being true (the last client left, or every
  page fell silent) a `Supervision(False)` event goes out at once; when a client is heard
  again, `Supervision(True)`. Autonomous needs it (roverd.core.modes).
- Watching means seeing: every status published has a sequence number (`status_published`),
  and a client whose pings carry `seen` (the newest status it has shown) counts as watching
  only while it keeps up: once a status published `autonomy_timeout` ago or more is newer
  than its `seen`, it no longer counts, however often it pings (a page that stopped reading
  its socket). A client that never sends `seen` (an older page) is judged by hearing alone.

Every method takes the time and returns what must happen: events for the runtime's queue and
replies addressed to clients. No I/O, no clock, no event loop (roverd.app.daemon.remote_hub runs it).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple, TypeAlias

from roverd.core.commands import Command
from roverd.core.remote import (
    CasesRequest,
    ClaimMessage,
    ClientMessage,
    Drive,
    DriveMessage,
    EditData,
    EditMessage,
    ErrorReply,
    GoOn,
    GoOnMessage,
    ListCases,
    ModeMessage,
    PairBox,
    PairMessage,
    PingMessage,
    PongMessage,
    Release,
    ReleaseMessage,
    RemoteEvent,
    Reset,
    ResetMessage,
    Role,
    RoleMessage,
    SetMode,
    Stop,
    StopMessage,
    Supervision,
    UnpairMessage,
    teaching_edit,
)

REFUSAL_NOTICE_EVERY = 50
"""A flooding client is told about the first refused message and then every this many."""
CASE_LISTS_PER_S = 2.0
"""How many case lists a client is answered a second (burst as many)."""

ReplyMessage: TypeAlias = RoleMessage | ErrorReply | PongMessage
"""What the session answers a client with (the adapters encode it for their transport)."""


@dataclass(frozen=True, slots=True)
class Reply:
    """`message` for the client `client` (only that client's adapter delivers it)."""

    client: str
    message: ReplyMessage


class Outcome(NamedTuple):
    """What a call of the session asks for: events for the runtime, replies for clients, the
    driver's requests to pair or unpair a BLE box (for the paired-box list), and requests for
    the stored cases (for the case store)."""

    events: list[RemoteEvent]
    replies: list[Reply]
    pairings: tuple[PairBox, ...] = ()
    case_lists: tuple[ListCases, ...] = ()


class RateLimiter:
    """A token bucket: `rate` messages a second on average, bursts up to `burst`."""

    def __init__(self, rate: float, burst: float | None = None) -> None:
        self.rate = float(rate)
        self.burst = float(burst if burst is not None else max(rate, 1.0))
        self._tokens = self.burst
        self._last: float | None = None

    def allow(self, now: float) -> bool:
        """Take one token if there is one; False means the message must be refused."""
        if self._last is not None:
            self._tokens = min(self.burst, self._tokens + (now - self._last) * self.rate)
        self._last = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


@dataclass(frozen=True, slots=True)
class RoleChange:
    """A client's role changed; that client is told."""

    client: str
    role: Role
    reason: str


class DriverArbiter:
    """Who drives, and the dead-man rule: a held command expires `hold_timeout` after a repeat.

    Every method takes the current time and returns what must happen: events for the runtime's
    queue and role changes to tell clients. No I/O, no clock of its own.
    """

    def __init__(self, hold_timeout: float) -> None:
        self.hold_timeout = float(hold_timeout)
        self.driver: str | None = None
        self.held: Command | None = None
        self._deadline: float | None = None

    def claim(self, client: str) -> tuple[list[RemoteEvent], list[RoleChange]]:
        """`client` becomes the driver; a held command of the previous driver is released."""
        if self.driver == client:
            return [], [RoleChange(client, "driver", "you are the driver")]
        events: list[RemoteEvent] = []
        changes: list[RoleChange] = []
        if self.driver is not None:
            changes.append(RoleChange(self.driver, "watcher", f"{client} took over driving"))
            if self.held is not None:
                events.append(Release("driver changed"))
        self._clear()
        self.driver = client
        changes.append(RoleChange(client, "driver", "you are the driver"))
        return events, changes

    def drive(self, client: str, command: Command, now: float) -> list[RemoteEvent]:
        """A drive repeat from `client`; only the driver's count. Returns Drive or nothing."""
        if client != self.driver:
            return []
        self.held = command
        self._deadline = now + self.hold_timeout
        return [Drive(command, client)]

    def release(self, client: str, reason: str = "released", *, let_go: bool = False) -> list[RemoteEvent]:
        """The driver's button is no longer held (`let_go`: the finger or key was lifted)."""
        if client != self.driver or self.held is None:
            return []
        self._clear()
        return [Release(reason, let_go=let_go)]

    def disconnect(self, client: str) -> list[RemoteEvent]:
        """`client` is gone; if it was the driver, Release (always) and nobody drives."""
        if client != self.driver:
            return []
        self._clear()
        self.driver = None
        return [Release("driver disconnected")]

    def tick(self, now: float) -> list[RemoteEvent]:
        """Release a held command whose repeat is late."""
        if self._deadline is not None and now >= self._deadline:
            self._clear()
            return [Release("hold timeout: drive repeat late")]
        return []

    @property
    def deadline(self) -> float | None:
        """When the held command expires unless repeated (None when nothing is held)."""
        return self._deadline

    def _clear(self) -> None:
        self.held = None
        self._deadline = None


@dataclass(slots=True)
class _Client:
    limiter: RateLimiter
    heard: float
    keepalive: bool = True  # False: the transport supervises the connection (a BLE box)
    press_claims: bool = False  # its drive press claims when nobody drives (a BLE box)
    refused: int = 0
    lists: RateLimiter = field(default_factory=lambda: RateLimiter(CASE_LISTS_PER_S))
    seen: int | None = None  # the newest status seq it said it showed (None: it never says)


class RemoteSession:
    """The policy every remote shares (module docstring): `receive(client, message, now)`.

    Client ids are the adapters' ("web-3", "ble"); a client is known from `connect` to
    `disconnect`. There is never more than one driver.
    """

    def __init__(
        self,
        hold_timeout: float,
        max_messages_per_s: float,
        burst: float | None = None,
        autonomy_timeout: float = 1.0,
    ) -> None:
        self.max_messages_per_s = float(max_messages_per_s)
        self.autonomy_timeout = float(autonomy_timeout)
        self._burst = burst
        self._arbiter = DriverArbiter(hold_timeout)
        self._clients: dict[str, _Client] = {}
        self._watched = False
        self._resume: str | None = None  # the driver that left, while nobody claimed since
        self._status_seq = 0
        self._recent: deque[tuple[int, float]] = deque()  # (seq, when) published within the timeout
        self._aged_seq = 0  # the newest seq published `autonomy_timeout` ago or more

    # ------------------------------------------------------------------ clients

    def connect(
        self, client: str, now: float, *, claim: bool = False, keepalive: bool = True,
        press_claims: bool = False,
    ) -> Outcome:
        """`client` arrived: a watcher (told so), or the driver at once when `claim`, or when
        it drove when it left and nobody claimed since (module docstring).
        `keepalive=False`: its transport supervises the connection, so it watches while
        connected without sending (a BLE box); a page must keep talking (pings).
        `press_claims`: its drive press claims when nobody drives (a box has no claim button)."""
        known = self._clients.get(client)
        if known is None:
            self._clients[client] = _Client(
                RateLimiter(self.max_messages_per_s, self._burst), now, keepalive, press_claims
            )
        else:
            known.heard, known.keepalive, known.press_claims = now, keepalive, press_claims
        watch = self._supervision(now, f"{client} connected")
        resumes = self._resume == client and self._arbiter.driver is None
        if claim or resumes:
            events, replies = self._claim(client)[:2]
            if resumes and not claim:
                replies = [Reply(client, RoleMessage(role="driver", reason="reconnected: you drive again"))]
            return Outcome(watch + events, replies)
        return Outcome(watch, [Reply(client, RoleMessage(role=self.role(client), reason="connected"))])

    def disconnect(self, client: str, now: float) -> Outcome:
        """`client` left: if it drove, its hold is released and nobody drives (it drives again
        if it comes back before anyone claims); if it was the last one watching,
        Supervision(False) at once."""
        self._clients.pop(client, None)
        if client == self._arbiter.driver:
            self._resume = client
        events = self._arbiter.disconnect(client)
        return Outcome(events + self._supervision(now, f"{client} left"), [])

    # ------------------------------------------------------------------ messages

    def receive(self, client: str, message: ClientMessage | ErrorReply, now: float) -> Outcome:
        """One message from `client` (or the ErrorReply its adapter made of a bad one)."""
        if isinstance(message, StopMessage):  # safety first: anyone, never rate-limited
            known = self._clients.get(client)
            if known is not None:
                known.heard = now
            return Outcome([Stop(client), *self._supervision(now, f"{client} is answering")], [])
        state = self._clients.get(client)
        if state is None:
            return Outcome([], [])  # not connected (any more): nobody to answer
        state.heard = now  # any message, even a refused one, says the client is there
        if isinstance(message, PingMessage) and message.seen is not None:
            state.seen = max(state.seen or 0, message.seen)
        watch = self._supervision(now, f"{client} is answering")
        outcome = self._answer(client, state, message, now)
        return Outcome(watch + outcome.events, outcome.replies) if watch else outcome

    def _answer(
        self, client: str, state: _Client, message: ClientMessage | ErrorReply, now: float
    ) -> Outcome:
        """`message` from a known client: the rate limit, then what it asks for."""
        if not state.limiter.allow(now):
            state.refused += 1
            if state.refused == 1 or state.refused % REFUSAL_NOTICE_EVERY == 0:
                notice = ErrorReply(
                    field="(rate)",
                    message=f"over {self.max_messages_per_s:g} messages a second; message dropped",
                )
                return Outcome([], [Reply(client, notice)])
            return Outcome([], [])
        if isinstance(message, ErrorReply):
            return Outcome([], [Reply(client, message)])
        if isinstance(message, PingMessage):
            return Outcome([], [Reply(client, PongMessage(id=message.id))])
        if isinstance(message, ClaimMessage):
            return self._claim(client)
        if isinstance(message, CasesRequest):
            if not state.lists.allow(now):
                notice = ErrorReply(field="(rate)",
                                    message=f"cases: at most {CASE_LISTS_PER_S:g} lists a second; ask again")
                return Outcome([], [Reply(client, notice)])
            return Outcome([], [], case_lists=(ListCases(client, message.after),))
        driver = self._arbiter.driver
        if client != driver:
            if isinstance(message, DriveMessage | GoOnMessage) and state.press_claims and driver is None:
                claimed = self._claim(client)  # the box's press is its claim: nobody drives
                return Outcome(claimed.events + self._driver_message(client, message, now), claimed.replies)
            refusal = ErrorReply(
                field="type",
                message=f"{message.type}: {driver or 'nobody'} drives and you are watching; "
                "send claim to drive",
            )
            return Outcome([], [Reply(client, refusal)])
        assert not isinstance(message, StopMessage)  # handled first, in receive()
        if isinstance(message, PairMessage | UnpairMessage):
            return Outcome([], [], (PairBox(message.address, isinstance(message, PairMessage), client),))
        return Outcome(self._driver_message(client, message, now), [])

    def tick(self, now: float) -> list[RemoteEvent]:
        """The dead-man rule (Release a held command whose repeat is late) and supervision
        (Supervision(False) once no client has been heard, or kept up with the status, for
        `autonomy_timeout`)."""
        heard = any(now - c.heard < self.autonomy_timeout for c in self._clients.values())
        silent = (f"no client has shown the status for {self.autonomy_timeout:g} s" if heard
                  else f"no client heard for {self.autonomy_timeout:g} s")
        return self._arbiter.tick(now) + self._supervision(now, silent)

    def status_published(self, now: float) -> int:
        """A status goes out to every client now: its sequence number (for the status's `seq`)."""
        self._status_seq += 1
        self._recent.append((self._status_seq, now))
        return self._status_seq

    # ------------------------------------------------------------------ state

    @property
    def deadline(self) -> float | None:
        """When `tick` must run next: the held command's expiry or the moment the watching
        clients would all have been silent for `autonomy_timeout` (None: nothing due)."""
        deadlines = [d for d in (self._arbiter.deadline, self._watch_deadline()) if d is not None]
        return min(deadlines) if deadlines else None

    @property
    def watched(self) -> bool:
        """True while a person watches (module docstring: supervision)."""
        return self._watched

    @property
    def driver(self) -> str | None:
        """The client that drives, or None."""
        return self._arbiter.driver

    @property
    def clients(self) -> tuple[str, ...]:
        """The connected clients, in the order they came."""
        return tuple(self._clients)

    def role(self, client: str) -> Role:
        """`client`'s role: "driver" or "watcher" (an unknown client watches)."""
        return "driver" if client == self._arbiter.driver else "watcher"

    # ------------------------------------------------------------------ internals

    def _watching_now(self, now: float) -> bool:
        self._age(now)
        return any(not c.keepalive or now < self._watches_until(c) for c in self._clients.values())

    def _age(self, now: float) -> None:
        """Statuses published `autonomy_timeout` ago or more leave `_recent` for `_aged_seq`."""
        while self._recent and now - self._recent[0][1] >= self.autonomy_timeout:
            self._aged_seq = self._recent.popleft()[0]

    def _watches_until(self, c: _Client) -> float:
        """When a keepalive client stops counting unless heard again (and keeping up)."""
        until = c.heard + self.autonomy_timeout
        if c.seen is None:
            return until
        if c.seen < self._aged_seq:
            return float("-inf")  # a status it was sent long enough ago is still unseen
        unseen = next((at for seq, at in self._recent if seq > c.seen), None)
        return until if unseen is None else min(until, unseen + self.autonomy_timeout)

    def _watch_deadline(self) -> float | None:
        if not self._watched or any(not c.keepalive for c in self._clients.values()):
            return None
        until = [self._watches_until(c) for c in self._clients.values()]
        return max(until) if until else None

    def _supervision(self, now: float, reason: str) -> list[RemoteEvent]:
        """Supervision(watched) when whether anyone watches changed, else nothing."""
        watched = self._watching_now(now)
        if watched == self._watched:
            return []
        self._watched = watched
        if not watched and not self._clients:
            reason = f"{reason}; no client is connected"
        return [Supervision(watched, reason)]

    def _claim(self, client: str) -> Outcome:
        """`client` drives (events for the runtime, role replies for the clients)."""
        self._resume = None  # somebody claimed: a driver that left comes back watching
        events, changes = self._arbiter.claim(client)
        replies = [Reply(c.client, RoleMessage(role=c.role, reason=c.reason)) for c in changes]
        return Outcome(events, replies)

    def _driver_message(
        self, client: str,
        message: DriveMessage | ReleaseMessage | ResetMessage | ModeMessage | GoOnMessage | EditMessage,
        now: float,
    ) -> list[RemoteEvent]:
        if isinstance(message, DriveMessage):
            return self._arbiter.drive(client, message.drive_command, now)
        if isinstance(message, ReleaseMessage):
            return self._arbiter.release(client, let_go=message.up)
        if isinstance(message, ResetMessage):
            return [Reset(client)]
        if isinstance(message, ModeMessage):
            return [SetMode(message.mode, client)]
        if isinstance(message, GoOnMessage):
            return [GoOn(message.frame, client)]
        return [EditData(teaching_edit(message), client)]
