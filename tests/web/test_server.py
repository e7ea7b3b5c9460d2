"""The phone remote's server, driven by real websockets and HTTP clients on 127.0.0.1."""

from __future__ import annotations

import asyncio
import contextlib
import http.client
import json
import socket
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

import pytest
from remote_fakes import FakeClock, Hub, running_hub
from waiting import PATIENCE, wait_until
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.typing import Origin

from roverd.adapters.web_remote import WebRemote, origin_allowed, token_matches
from roverd.app.config import RemoteConfig
from roverd.core.commands import Command
from roverd.core.remote import Drive, Release, RemoteEvent, SetMode, Stop
from roverd.errors import ConfigError
from roverd.ports import Clock

pytestmark = pytest.mark.timeout(30)

TOKEN = "test-token-0123456789abcdef"


@dataclass
class Served:
    remote: WebRemote
    hub: Hub
    port: int

    @property
    def events(self) -> asyncio.Queue[RemoteEvent]:
        return self.hub.events

    @property
    def origin(self) -> Origin:
        return Origin(f"http://127.0.0.1:{self.port}")

    def ws_url(self, token: str | None = TOKEN) -> str:
        query = f"?token={token}" if token is not None else ""
        return f"ws://127.0.0.1:{self.port}/ws{query}"

    async def next_event(self, timeout: float = 5.0) -> RemoteEvent:
        return await asyncio.wait_for(self.events.get(), timeout)


@contextlib.asynccontextmanager
async def start(config: RemoteConfig, clock: Clock | None = None) -> AsyncIterator[Served]:
    """The web remote on a hub with the same clock (the rate limits and frame pacing read it)."""
    async with running_hub(config, clock) as hub:
        remote = WebRemote(config, TOKEN, clock=clock)
        hub.start(remote.run(hub.hub))
        await asyncio.wait_for(remote.ready.wait(), 5)
        assert remote.port
        yield Served(remote, hub, remote.port)


@pytest.fixture
async def served() -> AsyncIterator[Served]:
    # a hold timeout no loaded machine reaches between two sends of one test by accident
    async with start(RemoteConfig(host="127.0.0.1", port=0, hold_timeout_s=1.0)) as s:
        yield s


async def recv_json(
    ws: ClientConnection, kind: str, timeout: float = 5.0, mode: str | None = None
) -> dict[str, object]:
    """The next JSON message of type `kind` (others are skipped; with `mode`, statuses of it).
    `timeout` is a hang guard, stretched by PATIENCE as every wait of the suite is."""

    async def wait() -> dict[str, object]:
        while True:
            raw = await ws.recv()
            if isinstance(raw, str):
                data = json.loads(raw)
                if data["type"] == kind and (mode is None or data["status"].get("mode") == mode):
                    return data  # type: ignore[no-any-return]

    return await asyncio.wait_for(wait(), timeout * PATIENCE)


async def send(ws: ClientConnection, **message: object) -> None:
    await ws.send(json.dumps({"v": 1, **message}))


def http_get(
    port: int, path: str, headers: dict[str, str] | None = None, method: str = "GET"
) -> tuple[int, dict[str, str], bytes]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    try:
        conn.request(method, path, headers=headers or {})
        response = conn.getresponse()
        return response.status, dict(response.getheaders()), response.read()
    finally:
        conn.close()


# --------------------------------------------------------------------------- HTTP and pairing


async def test_page_needs_the_token(served: Served) -> None:
    status, _headers, body = await asyncio.to_thread(http_get, served.port, "/")
    assert status == 401
    assert b'id="pairing"' in body and b"app.js" not in body
    status, _, body = await asyncio.to_thread(http_get, served.port, "/app.js")
    assert status == 401 and b'id="pairing"' in body
    status, _, _ = await asyncio.to_thread(http_get, served.port, "/?token=wrong-token")
    assert status == 401


async def test_token_in_query_serves_the_page_and_sets_a_cookie(served: Served) -> None:
    status, headers, body = await asyncio.to_thread(http_get, served.port, f"/?token={TOKEN}")
    assert status == 200
    assert b'src="app.js"' in body
    assert headers["Content-Type"].startswith("text/html")
    cookie = headers["Set-Cookie"]
    assert cookie.startswith(f"roverd_token={TOKEN};") and "HttpOnly" in cookie
    status, headers, body = await asyncio.to_thread(
        http_get, served.port, "/app.js", {"Cookie": f"roverd_token={TOKEN}"}
    )
    assert status == 200 and headers["Content-Type"].startswith("text/javascript")
    assert b"WebSocket" in body


async def test_methods_other_than_get_and_head_get_405(served: Served) -> None:
    auth = {"Cookie": f"roverd_token={TOKEN}"}
    for method in ("POST", "PUT", "DELETE", "PATCH", "OPTIONS"):
        status, headers, body = await asyncio.to_thread(http_get, served.port, "/", auth, method)
        assert status == 405, method
        assert headers["Allow"] == "GET, HEAD" and b"app.js" not in body


async def test_head_gets_the_headers_of_get_and_no_body(served: Served) -> None:
    auth = {"Cookie": f"roverd_token={TOKEN}"}
    got = await asyncio.to_thread(http_get, served.port, "/app.js", auth)
    head = await asyncio.to_thread(http_get, served.port, "/app.js", auth, "HEAD")
    assert head[0] == got[0] == 200
    assert head[1]["Content-Length"] == got[1]["Content-Length"] == str(len(got[2]))
    assert head[2] == b"" and len(got[2]) > 1000


async def test_only_the_page_files_are_served(served: Served) -> None:
    auth = {"Cookie": f"roverd_token={TOKEN}"}
    for path in ("/../app/config.py", "/pairing.html", "/nothing.js", "/%2e%2e/errors.py"):
        status, _, _ = await asyncio.to_thread(http_get, served.port, path, auth)
        assert status == 404, path


async def test_the_icon_is_served_with_or_without_the_token(served: Served) -> None:
    for headers in ({}, {"Cookie": f"roverd_token={TOKEN}"}):
        status, got, body = await asyncio.to_thread(http_get, served.port, "/favicon.ico", headers)
        assert status == 200 and got["Content-Type"] == "image/x-icon"
        assert body[:4] == b"\x00\x00\x01\x00" and len(body) < 4096  # an ICO, and small
    # the icon opens no other door: the page still needs the token
    status, _, _ = await asyncio.to_thread(http_get, served.port, "/index.html")
    assert status == 401


async def test_actions_the_page_may_post_need_the_token_and_the_origin(served: Served) -> None:
    auth = {"Cookie": f"roverd_token={TOKEN}"}
    own = {**auth, "Origin": served.origin}
    status, headers, body = await asyncio.to_thread(http_get, served.port, "/actions", auth)
    assert status == 200 and headers["Content-Type"] == "application/json"
    assert json.loads(body) == {"actions": []}  # nothing offered: the page shows no button
    done: list[str] = []
    served.remote.actions["put-back"] = lambda: done.append("put-back")
    status, _, body = await asyncio.to_thread(http_get, served.port, "/actions", auth)
    assert json.loads(body) == {"actions": ["put-back"]}
    refused: list[tuple[dict[str, str], int]] = [
        ({"Origin": served.origin}, 401),  # no token
        ({**auth, "Origin": "http://evil.example"}, 403),  # another site
    ]
    for headers_, expected in refused:
        status, _, _ = await asyncio.to_thread(
            http_get, served.port, "/action/put-back", headers_, "POST")
        assert status == expected
    assert done == []
    status, _, _ = await asyncio.to_thread(http_get, served.port, "/action/put-back", own, "POST")
    assert status == 204 and done == ["put-back"]
    status, _, body = await asyncio.to_thread(http_get, served.port, "/action/fly", own, "POST")
    assert status == 404 and b"offered: put-back" in body
    status, _, _ = await asyncio.to_thread(http_get, served.port, "/actions")
    assert status == 401  # the list needs the token too


async def test_a_port_in_use_is_a_config_error_naming_it() -> None:
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        config = RemoteConfig(host="127.0.0.1", port=port)
        async with running_hub(config) as hub:
            remote = WebRemote(config, TOKEN)
            with pytest.raises(ConfigError, match=rf"remote.port {port} on 127.0.0.1 is already in use"):
                await asyncio.wait_for(remote.run(hub.hub), 5)
            assert not remote.ready.is_set()


async def test_websocket_without_token_refused(served: Served) -> None:
    for url in (served.ws_url(None), served.ws_url("wrong")):
        with pytest.raises(InvalidStatus) as info:
            async with connect(url, origin=served.origin):
                pass
        assert info.value.response.status_code in (401, 403)
    assert served.events.empty()


async def test_websocket_with_cookie_token_accepted(served: Served) -> None:
    async with connect(
        served.ws_url(None),
        origin=served.origin,
        additional_headers={"Cookie": f"roverd_token={TOKEN}"},
    ) as ws:
        role = await recv_json(ws, "role")
        assert role["role"] == "watcher"


async def test_wrong_origin_refused(served: Served) -> None:
    with pytest.raises(InvalidStatus) as info:
        async with connect(served.ws_url(), origin=Origin("http://evil.example")):
            pass
    assert info.value.response.status_code == 403
    async with connect(served.ws_url(), origin=served.origin) as ws:
        await recv_json(ws, "status")


def test_origin_rules() -> None:
    assert origin_allowed("http://rover.local:8080", "rover.local:8080", ())
    assert not origin_allowed("http://rover.local:8081", "rover.local:8080", ())
    assert origin_allowed("https://ops.example/", "rover:8080", ("https://ops.example",))
    assert not origin_allowed("null", "rover:8080", ())
    assert origin_allowed(None, "rover:8080", ())  # non-browser clients; the token still guards


def test_token_comparison() -> None:
    assert token_matches(TOKEN, TOKEN)
    assert not token_matches(TOKEN[:-1], TOKEN)
    assert not token_matches("", TOKEN)
    assert not token_matches(None, TOKEN)
    assert not token_matches("é" * 4, TOKEN)


# --------------------------------------------------------------------------- driving


async def test_driver_handover_between_two_clients(served: Served) -> None:
    async with connect(served.ws_url(), origin=served.origin) as a:
        await send(a, type="claim")
        assert (await recv_json(a, "role"))["role"] == "watcher"  # the greeting
        assert (await recv_json(a, "role"))["role"] == "driver"
        await send(a, type="drive", command="F")
        assert await served.next_event() == Drive(Command.FORWARD, "web-1")
        async with connect(served.ws_url(), origin=served.origin) as b:
            await send(b, type="claim")
            lost = await recv_json(a, "role")
            assert lost["role"] == "watcher" and "web-2" in str(lost["reason"])
            assert isinstance(await served.next_event(), Release)  # a's held command ends
            await send(a, type="drive", command="L")
            error = await recv_json(a, "error")
            assert error["field"] == "type" and "claim" in str(error["message"])
            await send(b, type="drive", command="R")
            assert await served.next_event() == Drive(Command.RIGHT, "web-2")
            await send(a, type="stop")  # a watcher may always stop
            assert await served.next_event() == Stop("web-1")
            served.remote.publish_status({"mode": "idle"})
            status_a = await recv_json(a, "status", mode="idle")
            status_b = await recv_json(b, "status", mode="idle")
            assert (status_a["role"], status_b["role"]) == ("watcher", "driver")
            assert status_a["has_driver"] is True and status_a["clients"] == 2


async def test_dead_man_release_when_repeats_stop(served: Served) -> None:
    async with connect(served.ws_url(), origin=served.origin) as ws:
        await send(ws, type="claim")
        await recv_json(ws, "status")
        for _ in range(3):
            await send(ws, type="drive", command="F")
            assert isinstance(await served.next_event(), Drive)
        # no more repeats: the hold times out by itself
        event = await served.next_event(timeout=5)
        assert isinstance(event, Release) and "late" in event.reason
        await send(ws, type="drive", command="L")
        assert await served.next_event() == Drive(Command.LEFT, "web-1")
        await send(ws, type="release", up=True)  # the finger lifted
        assert await served.next_event() == Release("released", let_go=True)
        await send(ws, type="drive", command="L")
        assert await served.next_event() == Drive(Command.LEFT, "web-1")
        await send(ws, type="release")  # a lost touch, window or page: no let-go
        assert await served.next_event() == Release("released", let_go=False)


async def test_driver_disconnect_releases(served: Served) -> None:
    async with connect(served.ws_url(), origin=served.origin) as ws:
        await send(ws, type="claim")
        await send(ws, type="drive", command="F")
        assert isinstance(await served.next_event(), Drive)
    event = await served.next_event()
    assert event == Release("driver disconnected")


async def test_mode_and_reset_from_the_driver(served: Served) -> None:
    async with connect(served.ws_url(), origin=served.origin) as ws:
        await send(ws, type="mode", mode="training")
        assert (await recv_json(ws, "error"))["field"] == "type"  # not the driver yet
        await send(ws, type="claim")
        await send(ws, type="mode", mode="training")
        assert await served.next_event() == SetMode("training", "web-1")
        await send(ws, type="ping", id=9)
        assert (await recv_json(ws, "pong"))["id"] == 9


async def test_bad_message_gets_error_and_connection_stays_open(served: Served) -> None:
    async with connect(served.ws_url(), origin=served.origin) as ws:
        await send(ws, type="claim")
        for raw, field in (
            ('{"v": 1, "type": "drive", "command": "Q"}', "command"),
            ("{nope", "(json)"),
            ('{"v": 9, "type": "drive", "command": "F"}', "v"),
        ):
            await ws.send(raw)
            assert (await recv_json(ws, "error"))["field"] == field
        await ws.send(b"\x00\x01")
        assert (await recv_json(ws, "error"))["field"] == "(message)"
        await send(ws, type="ping", id=1)
        assert (await recv_json(ws, "pong"))["id"] == 1
    drives = [e for e in drain(served.events) if isinstance(e, Drive)]
    assert drives == []


def drain(queue: asyncio.Queue[RemoteEvent]) -> list[RemoteEvent]:
    out = []
    while not queue.empty():
        out.append(queue.get_nowait())
    return out


async def test_oversized_message_closes_with_1009() -> None:
    config = RemoteConfig(host="127.0.0.1", port=0, max_message_bytes=256)
    async with start(config) as s, connect(s.ws_url(), origin=s.origin) as ws:
        await ws.send(json.dumps({"v": 1, "type": "ping", "pad": "x" * 1000}))
        with pytest.raises(ConnectionClosed) as info:
            while True:
                await asyncio.wait_for(ws.recv(), 5)
        assert info.value.rcvd is not None and info.value.rcvd.code == 1009


async def test_flood_is_refused() -> None:
    clock = FakeClock()  # time stands still: exactly the burst gets through
    config = RemoteConfig(host="127.0.0.1", port=0, max_messages_per_s=10.0)
    async with start(config, clock) as s, connect(s.ws_url(), origin=s.origin) as ws:
        await send(ws, type="claim")  # one token
        for _ in range(100):
            await send(ws, type="drive", command="F")
        error = await recv_json(ws, "error")
        assert error["field"] == "(rate)"
        await send(ws, type="stop")  # a stop is never refused
        events = [await s.next_event() for _ in range(10)]
        assert events[:9] == [Drive(Command.FORWARD, "web-1")] * 9
        assert events[9] == Stop("web-1")
        assert s.events.empty()


# --------------------------------------------------------------------------- frames


async def test_frames_are_paced_to_the_configured_rate() -> None:
    clock = FakeClock()
    config = RemoteConfig(host="127.0.0.1", port=0, frame_rate=10.0)
    async with start(config, clock) as s, connect(s.ws_url(), origin=s.origin) as ws:
        await recv_json(ws, "status")
        for _ in range(5):  # all in the same instant: only the first goes
            s.remote.publish_frame(b"\xff\xd8one")
        first = await recv_json(ws, "frame")
        assert await ws.recv() == b"\xff\xd8one"
        clock.t += 0.05
        s.remote.publish_frame(b"\xff\xd8early")  # 20 per second: too soon, skipped
        clock.t += 0.05
        s.remote.publish_frame(b"\xff\xd8two")
        second = await recv_json(ws, "frame")
        assert await ws.recv() == b"\xff\xd8two"
        assert (first["seq"], second["seq"]) == (1, 2)
        assert second["size"] == 5


async def test_slow_client_gets_dropped_frames_not_memory_growth() -> None:
    clock = FakeClock()
    async with start(RemoteConfig(host="127.0.0.1", port=0, frame_rate=60.0), clock=clock) as s:
        frame = bytes(200_000)
        published = 150  # 30 MB in all: far beyond what the socket buffers hold
        async with (
            connect(
                s.ws_url(),
                origin=s.origin,
                max_queue=1,
                close_timeout=0.5,
            ) as slow,
            connect(s.ws_url(), origin=s.origin, max_size=2**20) as fast,
        ):
            await recv_json(slow, "status")
            await recv_json(fast, "status")
            slow_client, fast_client = s.remote.clients["web-1"], s.remote.clients["web-2"]
            received = 0
            for i in range(published):
                clock.t += 1.0
                s.remote.publish_frame(frame[:-4] + i.to_bytes(4, "big"))
                notice = await recv_json(fast, "frame")
                jpeg = await fast.recv()
                assert isinstance(jpeg, bytes)
                assert int.from_bytes(jpeg[-4:], "big") == int(str(notice["seq"])) - 1
                received += 1
                # the slow client never reads: its server side holds one frame at most
                assert slow_client.frame is None or len(slow_client.frame) == len(frame)
                transport = slow_client.ws.transport
                assert transport.get_write_buffer_size() < 2 * len(frame) + 2**17
            assert received == published  # the fast client is not slowed by the slow one
            assert fast_client.frames_dropped == 0
            assert slow_client.frames_dropped > published // 2
            pending = (slow_client.frame is not None) + slow_client.frame_in_flight
            assert slow_client.frames_sent + slow_client.frames_dropped + pending == published


async def test_connections_over_the_caps_are_refused_and_the_slots_come_back() -> None:
    config = RemoteConfig(host="127.0.0.1", port=0, max_connections=6, max_connections_per_address=3)
    async with start(config) as s, contextlib.AsyncExitStack() as stack:
        for _ in range(3):  # paired pages fill this address's slots: nothing to evict
            ws = await stack.enter_async_context(connect(s.ws_url(), origin=s.origin))
            await recv_json(ws, "status")
        held = [await asyncio.open_connection("127.0.0.1", s.port) for _ in range(2)]
        for reader, _writer in held:
            assert await asyncio.wait_for(reader.read(), 2.0) == b""  # closed at once
        assert s.remote.caps.open == {"127.0.0.1": 3} and s.remote.caps.refused == 2
        await stack.aclose()
        for _reader, writer in held:
            writer.close()
        await wait_until(lambda: s.remote.caps.open == {}, 2.0, "slots released")
        status, _, _ = await asyncio.to_thread(http_get, s.port, "/")
        assert status == 401  # served again


STRANGERS = [f"127.0.0.{n}" for n in range(2, 7)]
"""Five LAN addresses on loopback (Linux routes all of 127.0.0.0/8 to lo): the page's own
connections come from 127.0.0.1."""


async def idle_sockets(port: int, count: int) -> list[asyncio.StreamWriter]:
    """`count` connections spread over STRANGERS that never send a request."""
    writers = []
    for n in range(count):
        source = STRANGERS[n % len(STRANGERS)]
        _reader, writer = await asyncio.open_connection("127.0.0.1", port, local_addr=(source, 0))
        writers.append(writer)
    return writers


async def pairs_and_gets_a_status(s: Served) -> None:
    """A new page: the page with the token in the query, then its websocket with the cookie."""
    status, headers, _ = await asyncio.to_thread(http_get, s.port, f"/?token={TOKEN}")
    assert status == 200, status
    cookie = headers["Set-Cookie"].split(";")[0]
    async with connect(s.ws_url(None), origin=s.origin, additional_headers={"Cookie": cookie}) as ws:
        await recv_json(ws, "status", timeout=2.0)


@pytest.mark.parametrize("unpaired_per_address", [6, 8], ids=["per-address-cap", "eviction"])
async def test_forty_idle_strangers_do_not_keep_a_new_page_out(unpaired_per_address: int) -> None:
    # 6: the default cap on unpaired connections leaves slots free; 8 (= the per-address cap)
    # lets the 40 fill all 32, and the page's connections must evict the oldest idle ones
    config = RemoteConfig(host="127.0.0.1", port=0, max_unpaired_per_address=unpaired_per_address)
    async with start(config) as s:
        writers = await idle_sockets(s.port, 40)
        await wait_until(
            lambda: sum(s.remote.caps.open.values()) + s.remote.caps.refused + s.remote.caps.evicted >= 40,
            5.0, "40 connections counted",
        )
        expected = min(32, 5 * unpaired_per_address)
        assert sum(s.remote.caps.unpaired.values()) == expected
        evicted = s.remote.caps.evicted  # over 32, strangers took each other's places
        await asyncio.wait_for(pairs_and_gets_a_status(s), 2.0)
        assert (s.remote.caps.evicted > evicted) == (expected == 32)  # the page took a stranger's
        for writer in writers:
            writer.close()


async def test_a_connection_without_the_token_is_dropped_at_its_deadline() -> None:
    config = RemoteConfig(host="127.0.0.1", port=0, unpaired_deadline_s=0.3)
    async with start(config) as s, connect(s.ws_url(), origin=s.origin) as ws:
        reader, writer = await asyncio.open_connection("127.0.0.1", s.port)
        assert await asyncio.wait_for(reader.read(), 5.0) == b""  # dropped by the server
        assert s.remote.caps.expired == 1
        await ws.send(json.dumps({"type": "ping"}))
        await recv_json(ws, "status")  # the paired websocket outlives the deadline
        writer.close()


def test_caps_count_per_address_and_in_all() -> None:
    from roverd.adapters.web_remote import ConnectionCaps

    dropped: list[str] = []
    caps = ConnectionCaps(total=3, per_address=2, clock=FakeClock(0.0))

    def admit(address: str) -> bool:
        slot = caps.admit(address, lambda: dropped.append(address))
        if slot is not None:
            caps.pair(slot)  # paired: never evicted, so the caps refuse
        return slot is not None

    a1 = caps.admit("a", lambda: dropped.append("a1"))
    assert a1 is not None
    caps.pair(a1)
    assert admit("a") and not admit("a")
    assert admit("b") and not admit("c")  # three in all
    caps.release(a1)
    assert admit("c") and caps.refused == 2 and dropped == []


def test_unpaired_connections_give_way_to_newcomers_and_have_a_cap_per_address() -> None:
    from roverd.adapters.web_remote import ConnectionCaps

    dropped: list[str] = []
    caps = ConnectionCaps(total=4, per_address=3, unpaired_per_address=2, clock=FakeClock(0.0))

    def dropper(name: str) -> Callable[[], None]:
        return lambda: dropped.append(name)

    idle = [caps.admit(address, dropper(str(n))) for n, address in enumerate("aabb")]
    assert all(idle) and caps.admit("a", lambda: None) is None  # two unpaired per address
    page = caps.admit("p", lambda: dropped.append("page"))  # full: the oldest unpaired goes
    assert page is not None and dropped == ["0"] and caps.evicted == 1
    assert caps.open == {"a": 1, "b": 2, "p": 1}
    caps.pair(page)
    for n in range(2):  # newcomers churn through the unpaired slots, never the paired page's
        assert caps.admit("c", dropper(f"c{n}")) is not None
    assert caps.admit("c", lambda: None) is None  # c's own unpaired cap
    assert dropped == ["0", "1", "2"] and caps.unpaired == {"c": 2, "b": 1}
    oldest = idle[3]
    assert oldest is not None
    caps.expire(oldest)
    assert caps.expired == 1 and dropped[-1] == "3" and caps.open == {"p": 1, "c": 2}
    caps.expire(page)  # a paired connection outlives the deadline
    assert caps.open.get("p") == 1
