"""Cancelling the phone remote ends it, even when a drive repeat arrives in the same instant."""

from __future__ import annotations

import asyncio

import pytest

from roverd.adapters.web_remote import WebRemote
from roverd.app.config import RemoteConfig
from roverd.core.commands import Command
from roverd.core.remote import RemoteEvent

pytestmark = pytest.mark.timeout(30)


async def test_cancel_as_the_hold_deadline_moves_still_ends_the_server() -> None:
    now = 1000.0
    remote = WebRemote(RemoteConfig(host="127.0.0.1", port=0, hold_timeout_s=5.0), "t" * 24, now=lambda: now)
    events: asyncio.Queue[RemoteEvent] = asyncio.Queue()
    task = asyncio.create_task(remote.run(events))
    await asyncio.wait_for(remote.ready.wait(), 5)
    remote.arbiter.claim("web-1")
    remote.arbiter.drive("web-1", Command.FORWARD, now)
    remote._deadline_changed.set()
    for _ in range(5):
        await asyncio.sleep(0)  # the dead-man task now waits for the hold deadline
    assert remote.arbiter.deadline == now + 5.0
    # A repeat moves the deadline (the handler sets the event) as the daemon stops.
    remote._deadline_changed.set()
    task.cancel()
    done, _ = await asyncio.wait([task], timeout=3.0)
    try:
        assert task in done, "the cancel was swallowed: the remote kept serving"
        assert task.cancelled()
    finally:
        task.cancel()
        await asyncio.wait([task], timeout=3.0)
