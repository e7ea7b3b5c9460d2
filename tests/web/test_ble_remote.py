"""The BLE remote through an injected fake bleak client: lines become events, stops, reconnects."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

import pytest

from roverd.adapters.ble_remote import (
    NUS_RX,
    NUS_TX,
    BleClient,
    BleRemote,
    LineDecoder,
    parse_line,
)
from roverd.app.config import RemoteConfig
from roverd.core.commands import Command
from roverd.core.remote import Drive, Release, RemoteEvent, Reset, SetMode, Stop

pytestmark = pytest.mark.timeout(20)


class FakeBleClient:
    """Plays a Nordic UART peripheral: `notify` sends bytes as the TX characteristic would."""

    def __init__(self, on_disconnect: Callable[[], None], fail_connect: bool = False) -> None:
        self._on_disconnect = on_disconnect
        self._fail_connect = fail_connect
        self._callback: Callable[..., Any] | None = None
        self.connected = False
        self.written: list[tuple[str, bytes]] = []
        self.subscribed = asyncio.Event()

    @property
    def is_connected(self) -> bool:
        return self.connected

    async def connect(self) -> bool:
        if self._fail_connect:
            raise OSError("peripheral out of range")
        self.connected = True
        return True

    async def disconnect(self) -> bool:
        self.connected = False
        return True

    async def start_notify(self, char_specifier: str, callback: Callable[..., Any]) -> None:
        assert char_specifier == NUS_TX
        self._callback = callback
        self.subscribed.set()

    async def write_gatt_char(self, char_specifier: str, data: bytes, response: bool | None = None) -> None:
        self.written.append((char_specifier, bytes(data)))

    def notify(self, data: bytes) -> None:
        assert self._callback is not None
        self._callback(object(), bytearray(data))

    def drop(self) -> None:
        """The peripheral goes away, as bleak reports it."""
        self.connected = False
        self._on_disconnect()


class FakeFactory:
    """Hands out fake clients; the first `failures` attempts fail to connect."""

    def __init__(self, failures: int = 0) -> None:
        self.failures = failures
        self.clients: list[FakeBleClient] = []
        self.made = asyncio.Event()

    async def __call__(self, on_disconnect: Callable[[], None]) -> BleClient:
        fail = len(self.clients) < self.failures
        client = FakeBleClient(on_disconnect, fail_connect=fail)
        self.clients.append(client)
        self.made.set()
        return client

    async def connected_client(self, index: int) -> FakeBleClient:
        while len(self.clients) <= index:
            self.made.clear()
            await self.made.wait()
        client = self.clients[index]
        await client.subscribed.wait()
        return client


class RecordingSleep:
    """Backoff sleeps are recorded and take no time."""

    def __init__(self) -> None:
        self.delays: list[float] = []

    async def __call__(self, seconds: float) -> None:
        self.delays.append(seconds)
        await asyncio.sleep(0)


async def next_event(queue: asyncio.Queue[RemoteEvent]) -> RemoteEvent:
    return await asyncio.wait_for(queue.get(), 5)


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("F", Command.FORWARD),
        ("l", Command.LEFT),
        (" R ", Command.RIGHT),
        ("S", Stop("ble")),
        ("C", Reset("ble")),
        ("M training", SetMode("training", "ble")),
        ("m Train_Vision", SetMode("train_vision", "ble")),
    ],
)
def test_lines_parse(line: str, expected: object) -> None:
    assert parse_line(line) == expected


@pytest.mark.parametrize("line", ["X", "FF", "F 1", "M fly", "M", "S now", "\x00"])
def test_bad_lines_give_an_error_text(line: str) -> None:
    result = parse_line(line)
    assert isinstance(result, str) and "unknown" in result


def test_line_decoder_splits_and_bounds() -> None:
    decoder = LineDecoder(max_bytes=8)
    assert decoder.feed(b"F\nL") == ["F"]
    assert decoder.feed(b"\r\n\nR\n") == ["L", "R"]
    assert decoder.feed(b"M " + b"x" * 20 + b"\nS\n") == ["S"]
    assert decoder.dropped == 1


async def test_lines_become_events_and_disconnect_releases() -> None:
    factory = FakeFactory()
    sleep = RecordingSleep()
    remote = BleRemote(factory, hold_timeout=30.0, sleep=sleep)
    events: asyncio.Queue[RemoteEvent] = asyncio.Queue()
    task = asyncio.create_task(remote.run(events))
    try:
        client = await factory.connected_client(0)
        client.notify(b"M train_vision\nF\n")
        assert await next_event(events) == SetMode("train_vision", "ble")
        assert await next_event(events) == Drive(Command.FORWARD, "ble")
        client.notify(b"F\nL")  # a line split across notifications
        client.notify(b"\n")
        assert await next_event(events) == Drive(Command.FORWARD, "ble")
        assert await next_event(events) == Drive(Command.LEFT, "ble")
        client.notify(b"Q\n")
        client.notify(b"S\n")
        assert await next_event(events) == Stop("ble")
        assert client.written and client.written[0][0] == NUS_RX
        assert client.written[0][1].startswith(b"err line 'Q' unknown")
        client.drop()
        assert await next_event(events) == Release("BLE remote disconnected")
        second = await factory.connected_client(1)  # it reconnects by itself
        assert remote.connections == 2 and remote.connected
        second.notify(b"R\n")
        assert await next_event(events) == Drive(Command.RIGHT, "ble")
    finally:
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
    assert sleep.delays == [0.5]


async def test_held_command_expires_without_repeats() -> None:
    factory = FakeFactory()
    remote = BleRemote(factory, hold_timeout=0.05, sleep=RecordingSleep())
    events: asyncio.Queue[RemoteEvent] = asyncio.Queue()
    task = asyncio.create_task(remote.run(events))
    try:
        client = await factory.connected_client(0)
        client.notify(b"F\n")
        assert await next_event(events) == Drive(Command.FORWARD, "ble")
        event = await next_event(events)
        assert isinstance(event, Release) and "late" in event.reason
    finally:
        task.cancel()


async def test_reconnect_backs_off_exponentially_up_to_the_limit() -> None:
    factory = FakeFactory(failures=6)
    sleep = RecordingSleep()
    remote = BleRemote(factory, backoff_initial=0.5, backoff_max=4.0, sleep=sleep)
    events: asyncio.Queue[RemoteEvent] = asyncio.Queue()
    task = asyncio.create_task(remote.run(events))
    try:
        await factory.connected_client(6)
        assert sleep.delays == [0.5, 1.0, 2.0, 4.0, 4.0, 4.0]
        assert remote.failures == 6 and "out of range" in remote.last_error
        assert events.empty()  # failed attempts never drive
    finally:
        task.cancel()


async def test_a_flooding_box_is_rate_limited_but_stop_still_gets_through() -> None:
    factory = FakeFactory()
    remote = BleRemote(
        factory, hold_timeout=30.0, max_lines_per_s=5.0, now=lambda: 7.0, sleep=RecordingSleep()
    )
    events: asyncio.Queue[RemoteEvent] = asyncio.Queue()
    task = asyncio.create_task(remote.run(events))
    try:
        client = await factory.connected_client(0)
        client.notify(b"F\n" * 40 + b"S\n")
        got = [await next_event(events) for _ in range(6)]
        assert got == [Drive(Command.FORWARD, "ble")] * 5 + [Stop("ble")]
        await asyncio.sleep(0.01)
        assert events.empty()
    finally:
        task.cancel()


def test_from_config_uses_the_remote_section() -> None:
    config = RemoteConfig(
        ble_name="rover-remote", hold_timeout_s=0.4, max_messages_per_s=12.0, ble_reconnect_max_s=3.0
    )
    remote = BleRemote.from_config(config)
    assert (remote.hold_timeout, remote.max_lines_per_s, remote.backoff_max) == (0.4, 12.0, 3.0)
