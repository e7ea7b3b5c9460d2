"""The one remote policy, sans-I/O: messages and times in, events and addressed replies out."""

from __future__ import annotations

import pytest

from roverd.core.commands import Command
from roverd.core.remote import (
    ClaimMessage,
    Drive,
    DriveMessage,
    ErrorReply,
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
    RoleMessage,
    SetMode,
    Stop,
    StopMessage,
    Supervision,
    UnpairMessage,
)
from roverd.core.remote_session import DriverArbiter, Outcome, RateLimiter, RemoteSession, Reply

F, L, R = DriveMessage(command="F"), DriveMessage(command="L"), DriveMessage(command="R")


def session(rate: float = 40.0, hold: float = 0.3, autonomy: float = 60.0) -> RemoteSession:
    return RemoteSession(hold_timeout=hold, max_messages_per_s=rate, autonomy_timeout=autonomy)


def roles(outcome: Outcome) -> list[tuple[str, str]]:
    return [(r.client, r.message.role) for r in outcome.replies if isinstance(r.message, RoleMessage)]


# --------------------------------------------------------------------------- claim and watch


def test_a_new_client_is_told_it_watches() -> None:
    s = session()
    out = s.connect("web-1", 0.0)
    watching: list[RemoteEvent] = [Supervision(True, "web-1 connected")]
    assert out == Outcome(watching, [Reply("web-1", RoleMessage(role="watcher", reason="connected"))])
    assert s.clients == ("web-1",) and s.driver is None and s.role("web-1") == "watcher"


def test_the_latest_claim_wins_and_the_old_driver_is_told() -> None:
    s = session()
    s.connect("a", 0.0)
    s.connect("b", 0.0)
    assert roles(s.receive("a", ClaimMessage(), 0.0)) == [("a", "driver")]
    assert s.receive("a", F, 0.1).events == [Drive(Command.FORWARD, "a")]
    out = s.receive("b", ClaimMessage(), 0.2)
    assert out.events == [Release("driver changed")]  # a's held command ends
    assert roles(out) == [("a", "watcher"), ("b", "driver")]
    assert out.replies[0].message == RoleMessage(role="watcher", reason="b took over driving")
    assert (s.driver, s.role("a"), s.role("b")) == ("b", "watcher", "driver")


@pytest.mark.parametrize(
    "message", [F, ReleaseMessage(), ResetMessage(), ModeMessage(mode="training")]
)
def test_a_watchers_driving_messages_are_refused(message: DriveMessage) -> None:
    s = session()
    s.connect("a", 0.0)
    s.connect("b", 0.0)
    s.receive("a", ClaimMessage(), 0.0)
    out = s.receive("b", message, 0.1)
    assert out.events == []
    assert out.replies == [
        Reply("b", ErrorReply(
            field="type", message=f"{message.type}: a drives and you are watching; send claim to drive"
        ))
    ]


def test_the_drivers_messages_become_events() -> None:
    s = session()
    s.connect("a", 0.0)
    s.receive("a", ClaimMessage(), 0.0)
    assert s.receive("a", L, 0.1) == Outcome([Drive(Command.LEFT, "a")], [])
    assert s.receive("a", ReleaseMessage(up=True), 0.2) == Outcome([Release("released", let_go=True)], [])
    assert s.receive("a", ReleaseMessage(), 0.3) == Outcome([], [])  # nothing held
    s.receive("a", L, 0.35)
    # a release that is no lift (a lost touch, window or page) is no let-go: it stops at once
    assert s.receive("a", ReleaseMessage(), 0.38) == Outcome([Release("released", let_go=False)], [])
    assert s.receive("a", ResetMessage(), 0.4).events == [Reset("a")]
    assert s.receive("a", ModeMessage(mode="autonomous"), 0.5).events == [SetMode("autonomous", "a")]


def test_anyone_may_stop_and_ping() -> None:
    s = session()
    s.connect("a", 0.0)
    s.connect("b", 0.0)
    s.receive("a", ClaimMessage(), 0.0)
    assert s.receive("b", StopMessage(), 0.1) == Outcome([Stop("b")], [])
    assert s.receive("b", PingMessage(id=7), 0.1) == Outcome([], [Reply("b", PongMessage(id=7))])
    assert s.receive("nobody", StopMessage(), 0.1).events == [Stop("nobody")]  # even unknown


def test_a_bad_message_is_answered_with_its_error() -> None:
    s = session()
    s.connect("a", 0.0)
    bad = ErrorReply(field="command", message="command: bad")
    assert s.receive("a", bad, 0.0) == Outcome([], [Reply("a", bad)])


def test_a_client_connecting_with_claim_takes_the_wheel() -> None:
    s = session()
    s.connect("web-1", 0.0)
    s.receive("web-1", ClaimMessage(), 0.0)
    s.receive("web-1", F, 0.1)
    out = s.connect("web-2", 0.2, claim=True)
    assert out.events == [Release("driver changed")]
    assert roles(out) == [("web-1", "watcher"), ("web-2", "driver")]
    assert s.driver == "web-2"


def box(s: RemoteSession, now: float) -> Outcome:
    """The BLE box connects, as its adapter connects it."""
    return s.connect("ble", now, keepalive=False, press_claims=True)


def test_a_box_connecting_does_not_take_the_wheel_from_a_driving_phone() -> None:
    s = session()
    s.connect("web-1", 0.0)
    s.receive("web-1", ClaimMessage(), 0.0)
    s.receive("web-1", F, 0.1)
    out = box(s, 0.2)
    assert out.events == [] and roles(out) == [("ble", "watcher")]  # no Release, nobody told
    assert s.driver == "web-1"
    refused = s.receive("ble", L, 0.25)  # its press is refused, naming who drives
    assert refused == Outcome([], [Reply("ble", ErrorReply(
        field="type", message="drive: web-1 drives and you are watching; send claim to drive"
    ))])
    assert s.receive("web-1", F, 0.3).events == [Drive(Command.FORWARD, "web-1")]  # the hold goes on
    out = s.receive("ble", ClaimMessage(), 0.35)  # its T line: take over, as the page's claim
    assert roles(out) == [("web-1", "watcher"), ("ble", "driver")]


def test_a_box_press_claims_when_nobody_drives() -> None:
    s = session()
    s.connect("web-1", 0.0)
    box(s, 0.0)
    assert s.driver is None
    out = s.receive("ble", F, 0.1)
    assert out.events == [Drive(Command.FORWARD, "ble")]
    assert roles(out) == [("ble", "driver")]
    assert s.driver == "ble" and s.deadline == pytest.approx(0.4)
    # a page has its claim button: its press never claims
    s.disconnect("ble", 0.2)
    assert s.receive("web-1", F, 0.3) == Outcome([], [Reply("web-1", ErrorReply(
        field="type", message="drive: nobody drives and you are watching; send claim to drive"
    ))])


def test_a_driver_that_drops_out_comes_back_driving_if_nobody_claimed() -> None:
    s = session()
    s.connect("web-1", 0.0)
    box(s, 0.0)
    s.receive("ble", F, 0.1)
    assert s.disconnect("ble", 0.2).events == [Release("driver disconnected")]
    assert s.driver is None
    out = box(s, 0.5)
    back = RoleMessage(role="driver", reason="reconnected: you drive again")
    assert out == Outcome([], [Reply("ble", back)])
    assert s.driver == "ble" and s.role("web-1") == "watcher" and s.deadline is None  # nothing held
    # a claim in between: it comes back watching, the claimer drives on undisturbed
    s.disconnect("ble", 0.6)
    s.receive("web-1", ClaimMessage(), 0.7)
    s.receive("web-1", F, 0.8)
    out = box(s, 0.9)
    assert out.events == [] and roles(out) == [("ble", "watcher")]
    assert s.driver == "web-1" and s.deadline == pytest.approx(1.1)
    # and a watcher that leaves and comes back is a watcher
    s.disconnect("ble", 1.0)
    assert roles(box(s, 1.05)) == [("ble", "watcher")]


def test_pairing_is_the_drivers() -> None:
    s = session()
    s.connect("web-1", 0.0)
    s.connect("web-2", 0.0)
    s.receive("web-1", ClaimMessage(), 0.0)
    pair = PairMessage(address="aa:bb:cc:dd:ee:01")
    refused = s.receive("web-2", pair, 0.1)
    assert refused.pairings == () and refused.replies == [Reply("web-2", ErrorReply(
        field="type", message="pair: web-1 drives and you are watching; send claim to drive"
    ))]
    assert s.receive("web-1", pair, 0.2) == Outcome([], [], (PairBox("AA:BB:CC:DD:EE:01", True, "web-1"),))
    unpair = UnpairMessage(address="AA-BB-CC-DD-EE-01")
    assert s.receive("web-1", unpair, 0.3).pairings == (PairBox("AA:BB:CC:DD:EE:01", False, "web-1"),)


# --------------------------------------------------------------------------- leaving


def test_a_watcher_leaving_keeps_the_drivers_hold() -> None:
    s = session()
    s.connect("web-1", 0.0)
    box(s, 0.0)
    s.receive("ble", F, 0.05)  # its press claims: nobody drives
    s.receive("web-1", ClaimMessage(), 0.1)  # the page asked last: it drives
    s.receive("web-1", F, 0.2)
    assert s.disconnect("ble", 0.25) == Outcome([], [])
    assert s.driver == "web-1" and s.deadline == pytest.approx(0.5)
    assert s.receive("web-1", F, 0.3).events == [Drive(Command.FORWARD, "web-1")]


def test_the_driver_leaving_releases_and_nobody_drives() -> None:
    s = session()
    s.connect("a", 0.0)
    s.connect("b", 0.0)
    s.receive("a", ClaimMessage(), 0.0)
    s.receive("a", R, 0.1)
    assert s.disconnect("a", 0.2) == Outcome([Release("driver disconnected")], [])
    assert s.driver is None and s.deadline == pytest.approx(60.0) and s.clients == ("b",)  # b watches
    assert s.receive("a", PingMessage(id=1), 0.3) == Outcome([], [])  # gone: nobody to answer


# --------------------------------------------------------------------------- time


def test_the_dead_man_releases_a_late_repeat_once() -> None:
    s = session(hold=0.3)
    s.connect("a", 0.0)
    s.receive("a", ClaimMessage(), 0.0)
    s.receive("a", F, 1.0)
    assert s.deadline == pytest.approx(1.3)
    assert s.tick(1.2) == []
    s.receive("a", F, 1.2)  # a repeat in time moves the deadline
    assert s.tick(1.45) == []
    assert s.tick(1.5) == [Release("hold timeout: drive repeat late")]
    assert s.tick(2.0) == [] and s.deadline == pytest.approx(1.2 + 60.0)  # only supervision's


def test_a_flood_is_refused_with_a_notice_on_the_first_and_every_50th() -> None:
    s = session(rate=10.0)
    s.connect("a", 0.0)
    s.connect("b", 0.0)
    s.receive("a", ClaimMessage(), 0.0)  # one token
    outcomes = [s.receive("a", F, 0.0) for _ in range(200)]
    assert sum(len(o.events) for o in outcomes) == 9  # the burst of 10, less the claim
    notices = [i for i, o in enumerate(outcomes) if o.replies]
    assert notices == [9, 9 + 49, 9 + 99, 9 + 149]  # refusals 1, 50, 100, 150
    assert outcomes[9].replies == [
        Reply("a", ErrorReply(field="(rate)", message="over 10 messages a second; message dropped"))
    ]
    assert s.receive("a", StopMessage(), 0.0).events == [Stop("a")]  # never rate-limited
    assert s.receive("b", PingMessage(id=2), 0.0).replies == [Reply("b", PongMessage(id=2))]  # own bucket
    assert s.receive("a", F, 0.1).events == [Drive(Command.FORWARD, "a")]  # refilled


def test_bad_messages_count_against_the_rate_too() -> None:
    s = session(rate=2.0)
    s.connect("a", 0.0)
    bad = ErrorReply(field="(json)", message="not valid JSON")
    replies = [s.receive("a", bad, 0.0).replies for _ in range(4)]
    assert [r[0].message.field for r in replies if r] == ["(json)", "(json)", "(rate)"]  # type: ignore[union-attr]


# --------------------------------------------------------------------------- the parts


def test_arbiter_only_the_driver_drives() -> None:
    arbiter = DriverArbiter(hold_timeout=0.3)
    assert arbiter.drive("a", Command.FORWARD, 0.0) == []
    _, changes = arbiter.claim("a")
    assert [(c.client, c.role) for c in changes] == [("a", "driver")]
    assert arbiter.drive("a", Command.FORWARD, 0.0) == [Drive(Command.FORWARD, "a")]
    assert arbiter.release("b") == []
    assert arbiter.disconnect("b") == []
    assert arbiter.disconnect("a") == [Release("driver disconnected")]
    assert arbiter.driver is None


def test_rate_limiter_refuses_a_flood_and_refills() -> None:
    limiter = RateLimiter(rate=10.0, burst=10.0)
    allowed = [limiter.allow(0.0) for _ in range(30)]
    assert allowed.count(True) == 10
    assert not limiter.allow(0.05)
    assert limiter.allow(0.11)
    assert sum(limiter.allow(10.0) for _ in range(30)) == 10


# --------------------------------------------------------------------------- supervision


def test_a_page_watches_while_it_is_heard_and_stops_watching_when_silent() -> None:
    s = session(autonomy=1.0)
    assert not s.watched
    assert s.connect("web-1", 0.0).events == [Supervision(True, "web-1 connected")]
    assert s.deadline == pytest.approx(1.0)
    assert s.receive("web-1", PingMessage(id=1), 0.5).events == []  # still watched: no news
    assert s.deadline == pytest.approx(1.5)
    assert s.tick(1.49) == []
    assert s.tick(1.5) == [Supervision(False, "no client heard for 1 s")]
    assert not s.watched and s.deadline is None
    # heard again: watched again at once
    assert s.receive("web-1", PingMessage(id=2), 3.0).events == [Supervision(True, "web-1 is answering")]


def test_the_last_client_leaving_ends_supervision_at_once() -> None:
    s = session(autonomy=1.0)
    s.connect("a", 0.0)
    s.connect("b", 0.0)
    assert s.disconnect("a", 0.1).events == []  # b still watches
    assert s.disconnect("b", 0.2).events == [Supervision(False, "b left; no client is connected")]


def test_a_box_whose_link_supervises_itself_watches_while_connected() -> None:
    s = session(autonomy=1.0)
    assert s.connect("ble", 0.0, keepalive=False).events[0] == Supervision(True, "ble connected")
    assert s.deadline is None and s.tick(100.0) == [] and s.watched
    assert s.disconnect("ble", 100.0).events == [Supervision(False, "ble left; no client is connected")]


def test_any_message_even_a_refused_one_or_a_stop_counts_as_heard() -> None:
    s = session(rate=1.0, autonomy=1.0)
    s.connect("a", 0.0)
    s.receive("a", PingMessage(id=1), 0.0)  # uses the one token
    s.receive("a", PingMessage(id=2), 0.9)  # refused, but heard
    assert s.tick(1.5) == []
    s.receive("a", StopMessage(), 1.8)
    assert s.tick(2.5) == [] and s.tick(2.9) == [Supervision(False, "no client heard for 1 s")]


def published(s: RemoteSession, start: float, end: float, every: float = 0.25) -> int:
    """Statuses published from `start` up to `end`; the last one's seq."""
    seq, t = 0, start
    while t < end - 1e-9:
        seq = s.status_published(t)
        t += every
    return seq


def test_a_page_that_pings_but_stops_showing_the_status_stops_watching() -> None:
    s = session(autonomy=1.0)
    s.connect("web-1", 0.0)
    seq = published(s, 0.0, 2.0)  # 8 statuses, shown as they come: the page keeps up
    assert s.receive("web-1", PingMessage(id=1, seen=seq), 2.0).events == []
    stuck = seq
    first_unseen = 2.0
    s.status_published(first_unseen)  # the page stops reading here, and keeps pinging
    assert s.receive("web-1", PingMessage(id=2, seen=stuck), 2.5).events == []
    assert s.deadline == pytest.approx(first_unseen + 1.0)  # not 3.5, when it was last heard
    assert s.tick(2.99) == []
    s.receive("web-1", PingMessage(id=3, seen=stuck), 2.99)
    assert s.tick(3.0) == [Supervision(False, "no client has shown the status for 1 s")]
    assert s.receive("web-1", PingMessage(id=4, seen=stuck), 3.25).events == []  # heard, not seeing
    assert not s.watched
    # it shows the newest status again: watched again at once
    newest = s.status_published(3.4)
    assert s.receive("web-1", PingMessage(id=5, seen=newest), 3.5).events == [
        Supervision(True, "web-1 is answering")]


def test_a_page_a_status_behind_keeps_watching_and_one_that_never_acknowledges_is_heard_alone() -> None:
    s = session(autonomy=1.0)
    s.connect("new", 0.0)
    s.connect("old", 0.0)  # an older page: pings without `seen`
    for k in range(40):
        t = 0.25 * k
        seq = s.status_published(t)
        s.receive("new", PingMessage(id=k, seen=max(0, seq - 1)), t + 0.1)  # one behind, always
        s.receive("old", PingMessage(id=k), t + 0.1)
        assert s.tick(t + 0.2) == []
    assert s.watched
    s.disconnect("new", 10.0)
    for k in range(4):
        s.status_published(10.0 + 0.25 * k)
        s.receive("old", PingMessage(id=100 + k), 10.0 + 0.25 * k)
    assert s.tick(11.0) == [] and s.watched  # heard is enough for a page that never says `seen`
