"""One remote policy across the web page and the BLE button box (issue #10 point 3).

Both remotes run on one RemoteHub, as in the daemon with `[remote] enabled = ["web", "ble"]`:
exactly one driver across them at every moment, and a watcher leaving never releases the
driver's hold. (Before the hub, the box had its own arbiter: two drivers at once, and the
box's disconnect released the page's hold.)
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import pytest
from remote_fakes import BoxFactory, FakeBox, Hub, InstantSleepClock, running_hub
from waiting import wait_until
from websockets.asyncio.client import ClientConnection, connect
from websockets.typing import Origin

from roverd.adapters.ble_remote import BleRemote
from roverd.adapters.web_remote import WebRemote
from roverd.app.config import RemoteConfig
from roverd.core.commands import Command
from roverd.core.remote import Drive, Release

pytestmark = pytest.mark.timeout(30)

TOKEN = "test-token-0123456789abcdef"
CONFIG = RemoteConfig(host="127.0.0.1", port=0, hold_timeout_s=5.0, enabled=("web", "ble"))


@asynccontextmanager
async def web_and_ble(box_now: bool) -> AsyncIterator[tuple[Hub, WebRemote, BleRemote, BoxFactory]]:
    """Both remotes on one hub; the box is found at once when `box_now`, else when allowed."""
    factory = BoxFactory()
    if not box_now:
        factory.allowed.clear()
    async with running_hub(CONFIG) as hub:
        web = WebRemote(CONFIG, TOKEN)
        ble = BleRemote(factory, clock=InstantSleepClock())
        hub.start(web.run(hub.hub))
        hub.start(ble.run(hub.hub))
        await asyncio.wait_for(web.ready.wait(), 5)
        yield hub, web, ble, factory


async def box_connects(factory: BoxFactory) -> FakeBox:
    factory.allowed.set()
    return await factory.connected(0)


async def recv_json(ws: ClientConnection, kind: str, timeout: float = 5.0) -> dict[str, object]:
    async def wait() -> dict[str, object]:
        while True:
            raw = await ws.recv()
            if isinstance(raw, str):
                data = json.loads(raw)
                if data["type"] == kind:
                    return data  # type: ignore[no-any-return]

    return await asyncio.wait_for(wait(), timeout)


async def send(ws: ClientConnection, **message: object) -> None:
    await ws.send(json.dumps({"v": 1, **message}))


async def test_web_and_ble_have_exactly_one_driver_at_every_moment() -> None:
    async with web_and_ble(box_now=False) as (hub, web, _ble, factory), page_of(web) as page:
        await send(page, type="claim")
        assert (await recv_json(page, "role"))["role"] == "watcher"  # the greeting
        assert (await recv_json(page, "role"))["role"] == "driver"
        await send(page, type="drive", command="F")
        assert await hub.settle() == [Drive(Command.FORWARD, "web-1")]

        # The box connects and claims: from now on only the box drives.
        box = await box_connects(factory)
        box.press("L")
        await send(page, type="drive", command="F")
        got = await hub.settle()
        assert Drive(Command.FORWARD, "web-1") not in got, f"two drivers at once: {got}"
        assert Drive(Command.LEFT, "ble") in got
        lost = await recv_json(page, "role")
        assert lost["role"] == "watcher" and "ble" in str(lost["reason"])
        assert "watching" in str((await recv_json(page, "error"))["message"])
        web.publish_status({"mode": "idle"})  # role, has_driver and clients come from the hub
        status = await recv_json(page, "status")
        assert (status["role"], status["has_driver"], status["clients"]) == ("watcher", True, 2)

        # The page claims back (latest asker wins): the box's lines no longer drive.
        await send(page, type="claim")
        assert (await recv_json(page, "role"))["role"] == "driver"
        await send(page, type="drive", command="F")
        box.press("R")
        got = await hub.settle()
        assert Drive(Command.FORWARD, "web-1") in got
        assert Drive(Command.RIGHT, "ble") not in got, f"two drivers at once: {got}"
        await wait_until(lambda: any(b"watching" in w for w in box.replies()), 5.0, "err to the box")
        assert hub.hub.clients == ("web-1", "ble") and hub.hub.driver == "web-1"


async def test_a_watching_box_that_disconnects_does_not_release_the_drivers_hold() -> None:
    async with web_and_ble(box_now=True) as (hub, web, ble, factory):
        box = await factory.connected(0)
        factory.allowed.clear()  # once gone, the box stays away
        assert hub.hub.driver == "ble"  # it claimed by connecting
        async with page_of(web) as page:
            await send(page, type="claim")  # the page asked last: it drives
            await wait_until_role(page, "driver")
            await send(page, type="drive", command="F")
            assert Drive(Command.FORWARD, "web-1") in await hub.settle()
            box.drop()
            await wait_until(lambda: not ble.connected, 5.0, "the box gone")
            got = await hub.settle()
            assert [e for e in got if isinstance(e, Release)] == [], f"a watcher released the hold: {got}"
            await send(page, type="drive", command="F")
            assert await hub.settle() == [Drive(Command.FORWARD, "web-1")]
        assert await hub.settle() == [Release("driver disconnected")]  # the driver's own leaving


def page_of(web: WebRemote) -> Any:
    """A websocket client of `web`, as the phone page connects."""
    return connect(f"ws://127.0.0.1:{web.port}/ws?token={TOKEN}", origin=Origin(f"http://127.0.0.1:{web.port}"))


async def wait_until_role(page: ClientConnection, role: str) -> None:
    while (await recv_json(page, "role"))["role"] != role:
        pass
