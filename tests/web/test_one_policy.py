"""One remote policy across the web page and the BLE button box (issue #10 point 3).

Both remotes run on one RemoteHub, as in the daemon with `[remote] enabled = ["web", "ble"]`:
exactly one driver across them at every moment, and a watcher leaving never releases the
driver's hold. (Before the hub, the box had its own arbiter: two drivers at once, and the
box's disconnect released the page's hold.)
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import pytest
from remote_fakes import BOX, BoxFactory, FakeBox, Hub, InstantSleepClock, paired, running_hub
from test_server import recv_json, send
from waiting import wait_until
from websockets.asyncio.client import ClientConnection, connect
from websockets.typing import Origin

from roverd.adapters.ble_remote import BleRemote
from roverd.adapters.web_remote import WebRemote
from roverd.app.config import RemoteConfig
from roverd.app.state.paired_boxes import PairedBoxes
from roverd.core.commands import Command
from roverd.core.remote import Drive, Release

pytestmark = pytest.mark.timeout(30)

TOKEN = "test-token-0123456789abcdef"
CONFIG = RemoteConfig(host="127.0.0.1", port=0, hold_timeout_s=5.0, enabled=("web", "ble"))


@asynccontextmanager
async def web_and_ble(
    box_now: bool, boxes: PairedBoxes | None = None, address: str = BOX
) -> AsyncIterator[tuple[Hub, WebRemote, BleRemote, BoxFactory]]:
    """Both remotes on one hub; the box (`address`, paired unless `boxes` says otherwise) is
    found at once when `box_now`, else when allowed."""
    factory = BoxFactory(address=address)
    if not box_now:
        factory.allowed.clear()
    pairing = boxes if boxes is not None else paired(address)
    async with running_hub(CONFIG, boxes=pairing) as hub:
        web = WebRemote(CONFIG, TOKEN)
        ble = BleRemote(factory, pairing, clock=InstantSleepClock())
        hub.start(web.run(hub.hub))
        hub.start(ble.run(hub.hub))
        await asyncio.wait_for(web.ready.wait(), 5)
        yield hub, web, ble, factory


async def box_connects(factory: BoxFactory) -> FakeBox:
    factory.allowed.set()
    return await factory.connected(0)


async def received(ws: ClientConnection, quiet: float = 0.3) -> list[dict[str, Any]]:
    """Every text message until none came for `quiet` seconds."""
    out: list[dict[str, Any]] = []
    with contextlib.suppress(TimeoutError):
        while True:
            raw = await asyncio.wait_for(ws.recv(), quiet)
            if isinstance(raw, str):
                out.append(json.loads(raw))
    return out


async def test_web_and_ble_have_exactly_one_driver_at_every_moment() -> None:
    async with web_and_ble(box_now=False) as (hub, web, _ble, factory), page_of(web) as page:
        await send(page, type="claim")
        assert (await recv_json(page, "role"))["role"] == "watcher"  # the greeting
        assert (await recv_json(page, "role"))["role"] == "driver"
        await send(page, type="drive", command="F")
        assert await hub.settle() == [Drive(Command.FORWARD, "web-1")]

        # The box connects: a watcher; its press is refused, naming who drives.
        box = await box_connects(factory)
        assert hub.hub.driver == "web-1"
        box.press("L")
        assert await hub.settle() == []
        await wait_until(lambda: bool(box.replies()), 5.0, "err to the box")
        assert box.replies() == [b"err drive: web-1 drives and you are watching; send claim to drive\n"]

        # Its T line takes over (latest asker wins): from now on only the box drives.
        box.press("T")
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
        box.press("F")  # nobody drives: its press claims
        assert await hub.settle() == [Drive(Command.FORWARD, "ble")]
        async with page_of(web) as page:
            await send(page, type="claim")  # the page asked last: it drives
            await wait_until_role(page, "driver")
            await send(page, type="drive", command="F")
            assert await hub.settle() == [Release("driver changed"), Drive(Command.FORWARD, "web-1")]
            box.drop()
            await wait_until(lambda: not ble.connected, 5.0, "the box gone")
            got = await hub.settle()
            assert [e for e in got if isinstance(e, Release)] == [], f"a watcher released the hold: {got}"
            await send(page, type="drive", command="F")
            assert await hub.settle() == [Drive(Command.FORWARD, "web-1")]
        assert await hub.settle() == [Release("driver disconnected")]  # the driver's own leaving


async def test_a_paired_box_connecting_does_not_take_the_wheel_from_a_driving_phone() -> None:
    async with web_and_ble(box_now=False) as (hub, _web, ble, factory), page_of(_web) as page:
        await send(page, type="claim")
        await wait_until_role(page, "driver")
        await send(page, type="drive", command="F")
        assert await hub.settle() == [Drive(Command.FORWARD, "web-1")]
        await box_connects(factory)
        await wait_until(lambda: ble.connected, 5.0, "the box connected")
        assert hub.hub.driver == "web-1" and hub.hub.role("ble") == "watcher"
        await send(page, type="drive", command="F")
        assert await hub.settle() == [Drive(Command.FORWARD, "web-1")]  # no Release: the hold goes on


async def test_a_dropout_mid_drive_keeps_the_phones_role_and_restores_the_boxes() -> None:
    async with web_and_ble(box_now=True) as (hub, web, _ble, factory), page_of(web) as page:
        box = await factory.connected(0)
        await wait_until(lambda: hub.hub.clients == ("ble", "web-1"), 5.0, "both connected")
        assert (await recv_json(page, "role"))["role"] == "watcher"  # the greeting
        box.press("F")  # nobody drives: the box's press claims and drives
        assert await hub.settle() == [Drive(Command.FORWARD, "ble")]
        box.press("F")
        assert await hub.next_event() == Drive(Command.FORWARD, "ble")

        box.drop()  # mid-drive: the rover stops, the wheel waits for the box
        assert await hub.next_event() == Release("driver disconnected")
        again = await factory.connected(1)
        assert hub.hub.driver == "ble" and hub.hub.role("web-1") == "watcher"
        assert await hub.settle() == []  # nothing is driven until the box presses again
        again.press("R")
        assert await hub.next_event() == Drive(Command.RIGHT, "ble")
        web.publish_status({"mode": "training"})
        got = await received(page)
        assert [m for m in got if m["type"] == "role"] == []  # the page's role never moved
        status = [m for m in got if m["type"] == "status"][-1]
        assert status["status"] == {"mode": "training"}
        assert (status["role"], status["has_driver"]) == ("watcher", True)

        # The page claims during the next dropout: the box comes back watching, the page drives on.
        factory.allowed.clear()
        again.drop()
        assert await hub.next_event() == Release("driver disconnected")
        await send(page, type="claim")
        await wait_until_role(page, "driver")
        await send(page, type="drive", command="F")
        assert await hub.settle() == [Drive(Command.FORWARD, "web-1")]
        factory.allowed.set()
        third = await factory.connected(2)
        assert hub.hub.driver == "web-1" and hub.hub.role("ble") == "watcher"
        third.press("L")
        await send(page, type="drive", command="F")
        assert await hub.settle() == [Drive(Command.FORWARD, "web-1")]  # no Release, no box drive


async def test_the_driver_pairs_a_seen_box_from_the_page(tmp_path: Path) -> None:
    boxes = PairedBoxes(tmp_path)
    stranger = "AA:BB:CC:DD:EE:07"
    async with web_and_ble(box_now=True, boxes=boxes, address=stranger) as (hub, web, ble, _factory):
        await wait_until(lambda: bool(boxes.status()["unpaired"]), 5.0, "the box seen")
        assert not ble.connected and hub.hub.clients == ()
        async with page_of(web) as page:
            await send(page, type="pair", address=stranger.lower())  # a watcher may not pair
            refused = await recv_json(page, "error")
            assert refused["message"] == "pair: nobody drives and you are watching; send claim to drive"
            await send(page, type="pair", address="AA:BB")
            assert (await recv_json(page, "error"))["field"] == "address"
            assert boxes.paired() == [] and not (tmp_path / "ble_boxes.json").exists()

            await send(page, type="claim")
            await wait_until_role(page, "driver")
            await send(page, type="pair", address=stranger.lower())
            await wait_until(lambda: ble.connected, 5.0, "the paired box connected")
            assert [b.address for b in PairedBoxes(tmp_path).paired()] == [stranger]  # on disk
            assert hub.hub.driver == "web-1" and hub.hub.role("ble") == "watcher"
            assert boxes.status()["unpaired"] == []

            await send(page, type="unpair", address=stranger)
            await wait_until(lambda: not PairedBoxes(tmp_path).paired(), 5.0, "unpaired on disk")


def page_of(web: WebRemote) -> Any:
    """A websocket client of `web`, as the phone page connects."""
    return connect(f"ws://127.0.0.1:{web.port}/ws?token={TOKEN}", origin=Origin(f"http://127.0.0.1:{web.port}"))


async def wait_until_role(page: ClientConnection, role: str) -> None:
    while (await recv_json(page, "role"))["role"] != role:
        pass
