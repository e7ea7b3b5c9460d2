"""The serial adapter over a real pty whose other end the test plays as the board."""

from __future__ import annotations

import asyncio
import os
import pty
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest
from waiting import wait_until as until

from roverd.adapters.serial_link import SerialMotorLink, open_serial_stream
from roverd.app.config import LinkConfig
from roverd.errors import LinkError

pytestmark = pytest.mark.timeout(30)


class PtyBoard:
    """The board end of a pty: collects the host's lines, answers what the test tells it."""

    def __init__(self) -> None:
        self.master, slave = pty.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)
        os.set_blocking(self.master, False)
        self.received = bytearray()

    def lines(self) -> list[str]:
        self.pump()
        return self.received.decode(errors="replace").split("\n")[:-1]

    def pump(self) -> None:
        while True:
            try:
                chunk = os.read(self.master, 4096)
            except (BlockingIOError, OSError):
                return
            if not chunk:
                return
            self.received += chunk

    def send(self, data: bytes) -> None:
        os.write(self.master, data)

    def close(self) -> None:
        os.close(self.master)


@pytest.fixture
def board() -> Iterator[PtyBoard]:
    peer = PtyBoard()
    try:
        yield peer
    finally:
        peer.close()


def config(path: str, reply_timeout_s: float = 2.0) -> LinkConfig:
    # The reply timeout is a bound a loaded machine cannot hit by accident, except in the one
    # test that waits for it to run out.
    return LinkConfig(
        kind="serial",
        port=path,
        reply_timeout_s=reply_timeout_s,
        handshake_timeout_s=1.0,
        reconnect_initial_s=0.02,
        reconnect_max_s=0.05,
    )


async def test_handshake_survives_bootloader_noise_and_drives(board: PtyBoard) -> None:
    link = SerialMotorLink(config(board.path))
    runner = asyncio.create_task(link.run())
    try:
        await until(lambda: board.lines().count("?") >= 1, what="the first `?`")
        board.send(b"\x00\xfe\x1bbootloader noise\n")
        await until(lambda: board.lines().count("?") >= 2, what="a second `?`")
        board.send(b"roverd-motor 1.0.0\n")
        await asyncio.wait_for(link.wait_ready(), 2.0)
        assert link.health.connected and link.health.firmware == "1.0.0"
        await link.drive(-20, 20)
        await until(lambda: "D-20,20" in board.lines(), what="the drive line")
        board.send(b"ok\n")
        await asyncio.sleep(0.05)
        assert link.health.connected
        assert link.health.last_reply_age is not None and link.health.last_reply_age < 1.0
    finally:
        runner.cancel()
        with pytest.raises(asyncio.CancelledError):
            await runner


async def test_a_silent_board_is_declared_lost_and_reconnected(board: PtyBoard) -> None:
    link = SerialMotorLink(config(board.path, reply_timeout_s=0.15))
    runner = asyncio.create_task(link.run())
    try:
        await until(lambda: "?" in board.lines(), what="the first `?`")
        board.send(b"roverd-motor 1.2.0\n")
        await asyncio.wait_for(link.wait_ready(), 2.0)
        await link.drive(90, 90)
        # No `ok` ever comes: after reply_timeout_s the link gives up and reopens the port.
        await until(lambda: "no reply to 'D90,90'" in link.health.detail, what="loss")
        assert not link.health.connected
        seen = len(board.lines())
        await until(lambda: "?" in board.lines()[seen:], what="a new handshake")
        board.send(b"roverd-motor 1.2.0\n")
        await until(lambda: link.connections == 2, what="the second connection")
        assert "S" in board.lines()[:seen]  # the lost session still ended with a stop
        assert all(not line.startswith("D") for line in board.lines()[seen:])
    finally:
        runner.cancel()
        with pytest.raises(asyncio.CancelledError):
            await runner


async def test_opening_a_missing_port_names_the_port_and_the_fix(tmp_path: Path) -> None:
    with pytest.raises(LinkError, match=r"ttyGONE: cannot open .*link\.port"):
        await open_serial_stream(str(tmp_path / "ttyGONE"), 115200)


def test_estop_without_a_connection_raises_instead_of_pretending() -> None:
    from roverd.adapters.motor_link import ReconnectingMotorLink
    from roverd.app.config import LinkConfig
    from roverd.errors import LinkError

    async def never() -> object:
        raise OSError("no port")

    link = ReconnectingMotorLink(never, LinkConfig(), name="test serial")  # type: ignore[arg-type]
    with pytest.raises(LinkError, match="test serial: e-stop not sent, the link is down"):
        link.emergency_stop()
