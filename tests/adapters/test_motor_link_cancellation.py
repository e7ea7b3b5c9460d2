"""Cancelling the motor link ends it, whatever it is doing at that instant."""

from __future__ import annotations

import asyncio

import pytest

from roverd.adapters.motor_link import ByteStream, ReconnectingMotorLink
from roverd.app.config import LinkConfig
from roverd.errors import LinkError

pytestmark = pytest.mark.timeout(30)


class QuietBoard:
    """A ByteStream that answers the version probe, then only `ok`; records what it was sent."""

    def __init__(self) -> None:
        self.written = bytearray()
        self.replies: asyncio.Queue[bytes] = asyncio.Queue()
        self.closed = False

    async def read(self) -> bytes:
        data = await self.replies.get()
        if not data:
            raise LinkError("quiet board: unplugged")
        return data

    async def write(self, data: bytes) -> None:
        if self.closed:
            raise LinkError("quiet board: closed")
        self.written += data
        for line in data.split(b"\n"):
            if line == b"?":
                self.replies.put_nowait(b"roverd-motor 1.0.0\n")
            elif line:
                self.replies.put_nowait(b"ok\n")

    def write_urgent(self, data: bytes) -> None:
        self.written += data

    async def close(self) -> None:
        self.closed = True


def _ending_ticker(task: asyncio.Task[object]) -> bool:
    coro = task.get_coro()
    name = getattr(coro, "__qualname__", "")
    return name.endswith("_tick_loop") and task.cancelling() > 0 and not task.done()


async def _ends_when_cancelled(task: asyncio.Task[None]) -> None:
    done, _ = await asyncio.wait([task], timeout=3.0)
    try:
        assert task in done, "the cancel was swallowed: the link kept running"
        assert task.cancelled()
    finally:
        task.cancel()
        await asyncio.wait([task], timeout=3.0)


async def test_cancel_as_the_connection_opens_ends_the_link() -> None:
    gate = asyncio.Event()
    board = QuietBoard()

    async def opener() -> ByteStream:
        await gate.wait()
        return board

    link = ReconnectingMotorLink(opener, LinkConfig(), name="test")
    task = asyncio.create_task(link.run())
    for _ in range(5):
        await asyncio.sleep(0)
    gate.set()  # the device opens in the same instant as the daemon stops
    task.cancel()
    await _ends_when_cancelled(task)


async def test_cancel_as_a_lost_session_winds_down_ends_the_link() -> None:
    board = QuietBoard()

    async def opener() -> ByteStream:
        return board

    link = ReconnectingMotorLink(opener, LinkConfig(), name="test")
    task = asyncio.create_task(link.run())
    await asyncio.wait_for(link.wait_ready(), 5)
    board.replies.put_nowait(b"")  # unplugged: the reader fails, the session winds down
    for _ in range(100):
        await asyncio.sleep(0)
        if any(_ending_ticker(t) for t in asyncio.all_tasks()):
            break  # the session has cancelled its ticker and waits for it to end
    else:
        pytest.fail("the session never began to wind down its heartbeat ticker")
    task.cancel()
    await _ends_when_cancelled(task)


class StuckBleClient:
    """A BLE client whose writes never complete (a radio gone quiet); counts disconnects."""

    def __init__(self) -> None:
        self.disconnects = 0

    async def write_gatt_char(self, char_specifier: object, data: bytes, response: bool) -> None:
        await asyncio.Event().wait()

    async def disconnect(self) -> bool:
        self.disconnects += 1
        return True


async def test_cancel_while_the_ble_stream_waits_for_its_stop_byte_ends_the_close() -> None:
    from roverd.adapters.ble_link import BleStream

    client = StuckBleClient()
    stream = BleStream(client, object(), 20, False, asyncio.Queue())  # type: ignore[arg-type]
    stream.write_urgent(b"!")
    closer = asyncio.create_task(stream.close())
    for _ in range(5):
        await asyncio.sleep(0)  # close now waits (up to 0.5 s) for the stop byte to go out
    closer.cancel()
    done, _ = await asyncio.wait([closer], timeout=3.0)
    assert closer in done and closer.cancelled(), "close swallowed the cancel"
    assert client.disconnects == 1  # the device is let go even so
