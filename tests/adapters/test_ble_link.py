"""The BLE adapter with an injected fake bleak client that plays a BLE UART motor board."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pytest
from waiting import wait_until as until

from roverd.adapters.ble import NUS_RX, NUS_TX, BleClient
from roverd.adapters.ble_link import HM10_CHAR, BleMotorLink, open_ble_stream
from roverd.app.config import LinkConfig
from roverd.errors import LinkError

pytestmark = pytest.mark.timeout(30)


@dataclass
class FakeCharacteristic:
    uuid: str
    properties: list[str]
    max_write_without_response_size: int = 20


@dataclass
class FakeServices:
    chars: dict[str, FakeCharacteristic]

    def get_characteristic(self, specifier: str) -> FakeCharacteristic | None:
        return self.chars.get(specifier)


@dataclass
class FakeBoard:
    """What a roverd-motor board behind a BLE UART module answers (no timing of its own)."""

    version: str = "1.0.0"
    lines: list[str] = field(default_factory=list)
    partial: bytearray = field(default_factory=bytearray)

    def receive(self, data: bytes) -> bytes:
        out = bytearray()
        for byte in data:
            if byte == ord("!"):
                self.partial.clear()
                self.lines.append("!")
                out += b"estop\n"
            elif byte == ord("\n"):
                line = self.partial.decode()
                self.partial.clear()
                if line:
                    self.lines.append(line)
                    out += self.answer(line)
            else:
                self.partial.append(byte)
        return bytes(out)

    def answer(self, line: str) -> bytes:
        if line == "?":
            return f"roverd-motor {self.version}\n".encode()
        if line == "S" or line.startswith("D"):
            return b"ok\n"
        return b"err cmd\n"


class FakeBleClient:
    """Implements the BleClient protocol; notifies replies in MTU-sized pieces."""

    def __init__(
        self,
        board: FakeBoard,
        on_disconnect: Callable[[], None],
        *,
        profile: str = "nus",
        mtu_payload: int = 20,
    ) -> None:
        self.board = board
        self.on_disconnect = on_disconnect
        self.mtu_payload = mtu_payload
        self.connected = False
        self.writes: list[tuple[str, bytes, bool]] = []
        self._notify: Callable[[Any, bytearray], None] | None = None
        if profile == "nus":
            chars = {
                NUS_RX: FakeCharacteristic(NUS_RX, ["write", "write-without-response"], mtu_payload),
                NUS_TX: FakeCharacteristic(NUS_TX, ["notify"], mtu_payload),
            }
        elif profile == "hm10":
            props = ["read", "write-without-response", "notify"]
            chars = {HM10_CHAR: FakeCharacteristic(HM10_CHAR, props, mtu_payload)}
        else:
            chars = {}
        self._services = FakeServices(chars)

    @property
    def is_connected(self) -> bool:
        return self.connected

    @property
    def services(self) -> FakeServices:
        return self._services

    async def connect(self) -> None:
        self.connected = True

    async def disconnect(self) -> None:
        self.connected = False

    async def start_notify(self, char: Any, callback: Callable[[Any, bytearray], None]) -> None:
        self._notify = callback

    async def write_gatt_char(self, char: Any, data: bytes, response: bool) -> None:
        if not self.connected:
            raise OSError("not connected")
        self.writes.append((char.uuid, bytes(data), response))
        reply = self.board.receive(bytes(data))
        loop = asyncio.get_running_loop()
        for start in range(0, len(reply), self.mtu_payload):
            piece = bytearray(reply[start : start + self.mtu_payload])
            loop.call_soon(self._deliver, piece)

    def _deliver(self, piece: bytearray) -> None:
        if self.connected and self._notify is not None:
            self._notify(None, piece)

    def drop(self) -> None:
        """The radio link breaks, as when the rover drives out of range."""
        self.connected = False
        self.on_disconnect()


class Factory:
    """Makes one FakeBleClient per connection attempt; the first `missing` attempts find nothing."""

    def __init__(self, *, profile: str = "nus", missing: int = 0, version: str = "1.0.0") -> None:
        self.profile = profile
        self.missing = missing
        self.version = version
        self.clients: list[FakeBleClient] = []
        self.calls = 0

    async def __call__(self, config: LinkConfig, on_disconnect: Callable[[], None]) -> BleClient:
        self.calls += 1
        if self.calls <= self.missing:
            raise LinkError(f"no BLE device with name {config.ble_name!r} seen")
        client = FakeBleClient(FakeBoard(self.version), on_disconnect, profile=self.profile)
        self.clients.append(client)
        return client


CONFIG = LinkConfig(kind="ble", ble_name="rover", reconnect_initial_s=0.02, reconnect_max_s=0.05)


async def stop_task(task: asyncio.Task[None]) -> None:
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task


@pytest.mark.parametrize("profile,char", [("nus", NUS_RX), ("hm10", HM10_CHAR)])
async def test_handshake_drive_and_heartbeat(profile: str, char: str) -> None:
    factory = Factory(profile=profile)
    link = BleMotorLink(CONFIG, factory=factory)
    runner = asyncio.create_task(link.run())
    try:
        await asyncio.wait_for(link.wait_ready(), 2.0)
        assert link.health.connected and link.health.firmware == "1.0.0"
        await link.drive(120, -40)
        board = factory.clients[0].board
        await until(lambda: board.lines.count("D120,-40") >= 4, what="heartbeats")
        assert {uuid for uuid, _, _ in factory.clients[0].writes} == {char}
        assert all(response is False for _, _, response in factory.clients[0].writes)
        await link.stop()
        await until(lambda: board.lines[-1] == "S", what="the stop line")
    finally:
        await stop_task(runner)


async def test_writes_are_cut_to_the_write_size() -> None:
    factory = Factory()
    stream = await open_ble_stream(CONFIG, factory)
    assert stream.chunk == 20
    await stream.write(b"D-255,-255\nD-255,-255\nD-255,-255\nS\n")
    sizes = [len(data) for _, data, _ in factory.clients[0].writes]
    assert sizes == [20, 15]
    assert factory.clients[0].board.lines == ["D-255,-255"] * 3 + ["S"]
    replies = b""
    while len(replies) < 12:
        replies += await asyncio.wait_for(stream.read(), 1.0)
    assert replies == b"ok\nok\nok\nok\n"
    await stream.close()
    assert not factory.clients[0].connected


async def test_a_device_without_a_uart_service_is_refused() -> None:
    factory = Factory(profile="none")
    with pytest.raises(LinkError, match="Nordic UART Service"):
        await open_ble_stream(CONFIG, factory)
    assert not factory.clients[0].connected


async def test_reconnects_after_a_drop_and_does_not_replay_the_old_command() -> None:
    factory = Factory(missing=2)
    link = BleMotorLink(CONFIG, factory=factory)
    runner = asyncio.create_task(link.run())
    try:
        await until(lambda: factory.calls >= 1 and not link.health.connected, what="a failed scan")
        await asyncio.wait_for(link.wait_ready(), 2.0)
        assert factory.calls == 3  # two scans found nothing, with backoff in between
        await link.drive(80, 80)
        await until(lambda: "D80,80" in factory.clients[0].board.lines, what="driving")
        factory.clients[0].drop()
        await until(lambda: len(factory.clients) == 2 and link.health.connected, what="reconnect")
        await asyncio.sleep(0.25)
        second = factory.clients[1].board
        assert [line for line in second.lines if line.startswith("D")] == []
        await link.drive(30, 30)
        await until(lambda: "D30,30" in second.lines, what="a fresh command")
        link.emergency_stop()
        await until(lambda: "!" in second.lines, what="the stop byte")
    finally:
        await stop_task(runner)
    assert factory.clients[1].board.lines[-1] == "S"  # stopped on exit
    assert not factory.clients[1].connected


async def test_incompatible_firmware_is_reported_and_not_driven() -> None:
    factory = Factory(version="2.0.0")
    link = BleMotorLink(CONFIG, factory=factory)
    runner = asyncio.create_task(link.run())
    try:
        await until(lambda: "does not speak protocol 1.x" in link.health.detail, what="refusal")
        await link.drive(50, 50)
        assert not link.health.connected
        assert all(not line.startswith("D") for c in factory.clients for line in c.board.lines)
    finally:
        await stop_task(runner)
