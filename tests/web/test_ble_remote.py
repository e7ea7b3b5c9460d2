"""The BLE remote through an injected fake bleak client and a real hub: lines, stops, reconnects."""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError
from remote_fakes import BoxFactory, FakeClock, InstantSleepClock, paired, running_hub
from waiting import wait_until

from roverd.adapters.ble import NUS_RX
from roverd.adapters.ble_remote import BleRemote, LineDecoder, bleak_factory, parse_line
from roverd.app.config import RemoteConfig
from roverd.app.state.paired_boxes import PairedBoxes
from roverd.core.commands import Command
from roverd.core.remote import (
    ClaimMessage,
    ClientMessage,
    Drive,
    DriveMessage,
    ErrorReply,
    GoOn,
    GoOnMessage,
    ModeMessage,
    Release,
    Reset,
    ResetMessage,
    SetMode,
    Stop,
    StopMessage,
)
from roverd.errors import LinkError

pytestmark = pytest.mark.timeout(20)

CONFIG = RemoteConfig(hold_timeout_s=5.0)  # no hold expires between two lines of a test


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("F", DriveMessage(command="F")),
        ("l", DriveMessage(command="L")),
        (" R ", DriveMessage(command="R")),
        ("S", StopMessage()),
        ("C", ResetMessage()),
        ("t", ClaimMessage()),
        ("M training", ModeMessage(mode="training")),
        ("m Train_Vision", ModeMessage(mode="train_vision")),
        ("g", GoOnMessage(frame=-1)),  # a box shows no frame: never an approval
    ],
)
def test_lines_parse(line: str, expected: ClientMessage) -> None:
    assert parse_line(line) == expected


@pytest.mark.parametrize("line", ["X", "FF", "F 1", "M fly", "M", "S now", "G on", "\x00"])
def test_bad_lines_give_an_error_reply(line: str) -> None:
    result = parse_line(line)
    assert isinstance(result, ErrorReply) and "unknown" in result.message


def test_line_decoder_splits_and_bounds() -> None:
    decoder = LineDecoder(max_bytes=8)
    assert decoder.feed(b"F\nL") == ["F"]
    assert decoder.feed(b"\r\n\nR\n") == ["L", "R"]
    assert decoder.feed(b"M " + b"x" * 20 + b"\nS\n") == ["S"]
    assert decoder.dropped == 1


async def test_lines_become_events_and_the_drivers_disconnect_releases() -> None:
    factory = BoxFactory()
    clock = InstantSleepClock()
    remote = BleRemote(factory, paired(), clock=clock)
    async with running_hub(CONFIG) as hub:
        hub.start(remote.run(hub.hub))
        box = await factory.connected(0)
        assert hub.hub.driver is None  # connecting claims nothing
        box.notify(b"F\nM train_vision\n")  # the first press claims: nobody drives
        assert await hub.next_event() == Drive(Command.FORWARD, "ble")
        assert await hub.next_event() == SetMode("train_vision", "ble")
        box.notify(b"F\nL")  # a line split across notifications
        box.notify(b"\n")
        assert await hub.next_event() == Drive(Command.FORWARD, "ble")
        assert await hub.next_event() == Drive(Command.LEFT, "ble")
        box.notify(b"Q\nC\nS\n")
        assert await hub.next_event() == Reset("ble")
        assert await hub.next_event() == Stop("ble")
        await wait_until(lambda: bool(box.replies()), 5.0, "the err reply")
        assert box.replies()[0].startswith(b"err line 'Q' unknown")
        assert box.written[0][0] == NUS_RX
        box.drop()
        assert await hub.next_event() == Release("driver disconnected")
        second = await factory.connected(1)  # it reconnects by itself, as the driver it was
        assert remote.connections == 2 and remote.connected and hub.hub.driver == "ble"
        second.notify(b"R\n")
        assert await hub.next_event() == Drive(Command.RIGHT, "ble")
    assert clock.delays == [0.5]


async def test_an_unpaired_box_is_never_connected_and_never_drives(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    factory = BoxFactory(address="aa:bb:cc:dd:ee:09")
    boxes = PairedBoxes(tmp_path)
    remote = BleRemote(factory, boxes, backoff_initial=0.01, backoff_max=0.01, clock=FakeClock())
    caplog.set_level(logging.DEBUG, "roverd.adapters.ble_remote")
    async with running_hub(CONFIG) as hub:
        hub.start(remote.run(hub.hub))
        await wait_until(lambda: len(factory.boxes) >= 4, 5.0, "four attempts")
        assert all(box.connect_calls == 0 and not box.subscribed.is_set() for box in factory.boxes)
        assert hub.hub.clients == () and hub.hub.driver is None and hub.drain() == []
        assert not hub.hub.session.watched  # an unpaired box is no person watching either
        hints = [r for r in caplog.records if r.levelno >= logging.WARNING and "roverd ble pair" in r.message]
        assert [r.message for r in hints] == [
            "BLE box AA:BB:CC:DD:EE:09 is not paired, so it is not connected; pair it with "
            "`roverd ble pair AA:BB:CC:DD:EE:09` or from the page (driver)"
        ]  # once, however often it is found again
        assert boxes.status()["unpaired"] == [{"address": "AA:BB:CC:DD:EE:09", "name": ""}]

        index = len(factory.boxes)  # each box made so far was checked as it was made
        assert boxes.pair("AA:BB:CC:DD:EE:09")  # paired (as the page or the CLI does): it connects
        box = await factory.connected(index)
        assert list(hub.hub.clients) == ["ble"] and hub.hub.driver is None  # a watcher, until it presses
        assert boxes.status()["unpaired"] == []
        box.press("F")
        assert await hub.next_event() == Drive(Command.FORWARD, "ble")
        assert hub.hub.driver == "ble"


async def test_the_scan_connects_only_a_paired_box_and_notes_the_unpaired_ones(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import bleak

    @dataclass
    class Device:
        address: str
        name: str | None

    @dataclass
    class Advertisement:
        local_name: str | None

    heard = [
        (Device("AA:BB:CC:DD:EE:09", None), Advertisement("rover-remote")),  # a stranger's box
        (Device("11:22:33:44:55:66", "headphones"), Advertisement(None)),
        (Device("aa:bb:cc:dd:ee:01", "rover-remote"), Advertisement("rover-remote")),  # ours
    ]
    made: list[Device] = []
    ours = heard[2][0]

    async def find_device_by_filter(filterfunc: Any, timeout: float = 10.0) -> Device | None:
        return next((device for device, adv in heard if filterfunc(device, adv)), None)

    def client(device: Device, disconnected_callback: Any = None) -> Device:
        made.append(device)
        return device

    monkeypatch.setattr(bleak.BleakScanner, "find_device_by_filter", staticmethod(find_device_by_filter))
    monkeypatch.setattr(bleak, "BleakClient", client)
    boxes = paired("AA:BB:CC:DD:EE:01")
    make = bleak_factory(RemoteConfig(ble_name="rover-remote"), boxes)
    assert await make(lambda: None) is ours  # type: ignore[comparison-overlap]
    assert made == [ours]
    assert boxes.status()["unpaired"] == [{"address": "AA:BB:CC:DD:EE:09", "name": "rover-remote"}]
    heard.pop()  # our box is off: nothing is connected, and the stranger is still not
    with pytest.raises(LinkError, match="no paired BLE box seen"):
        await make(lambda: None)
    assert made == [ours]


async def test_a_connected_box_watches_autonomy_and_its_dropout_ends_the_watch() -> None:
    from policy_events import PolicyEvents

    from roverd.core.remote import Supervision

    factory = BoxFactory()
    async with running_hub(RemoteConfig(hold_timeout_s=5.0, autonomy_timeout_s=0.05)) as hub:
        hub.start(BleRemote(factory, paired(), clock=InstantSleepClock()).run(hub.hub))
        box = await factory.connected(0)
        events = hub.events
        assert isinstance(events, PolicyEvents)
        assert events.supervision == [Supervision(True, "ble connected")]
        await asyncio.sleep(0.2)  # a silent box still watches: its link supervises itself
        assert hub.hub.session.watched and len(events.supervision) == 1
        box.drop()
        await wait_until(lambda: len(events.supervision) >= 2, 5.0, "the watch ended")
        assert events.supervision[1] == Supervision(False, "ble left; no client is connected")


async def test_held_command_expires_without_repeats() -> None:
    factory = BoxFactory()
    async with running_hub(RemoteConfig(hold_timeout_s=0.05)) as hub:
        hub.start(BleRemote(factory, paired(), clock=InstantSleepClock()).run(hub.hub))
        box = await factory.connected(0)
        box.notify(b"F\n")
        assert await hub.next_event() == Drive(Command.FORWARD, "ble")
        event = await hub.next_event()
        assert isinstance(event, Release) and "late" in event.reason


async def test_reconnect_backs_off_exponentially_up_to_the_limit() -> None:
    factory = BoxFactory(failures=6)
    clock = InstantSleepClock()
    remote = BleRemote(factory, paired(), backoff_initial=0.5, backoff_max=4.0, clock=clock)
    async with running_hub(CONFIG) as hub:
        hub.start(remote.run(hub.hub))
        await factory.connected(6)
        assert clock.delays == [0.5, 1.0, 2.0, 4.0, 4.0, 4.0]
        assert remote.failures == 6 and "out of range" in remote.last_error
        assert hub.drain() == []  # failed attempts never drive
        assert hub.hub.clients == ("ble",)


async def test_a_flooding_box_is_rate_limited_but_stop_still_gets_through() -> None:
    factory = BoxFactory()
    clock = FakeClock(7.0)  # time stands still: exactly the burst gets through
    async with running_hub(RemoteConfig(hold_timeout_s=5.0, max_messages_per_s=5.0), clock) as hub:
        hub.start(BleRemote(factory, paired(), clock=clock).run(hub.hub))
        box = await factory.connected(0)
        box.notify(b"F\n" * 40 + b"S\n")
        got = [await hub.next_event() for _ in range(6)]
        assert got == [Drive(Command.FORWARD, "ble")] * 5 + [Stop("ble")]
        await wait_until(lambda: bool(box.replies()), 5.0, "the rate notice")
        assert box.replies() == [b"err over 5 messages a second; message dropped\n"]
        await asyncio.sleep(0.01)
        assert hub.drain() == []


async def test_a_box_that_cannot_subscribe_is_let_go_and_retried() -> None:
    factory = BoxFactory(notify_failures=1)
    remote = BleRemote(factory, paired(), clock=InstantSleepClock())
    async with running_hub(CONFIG) as hub:
        hub.start(remote.run(hub.hub))
        await factory.connected(1)
        assert not factory.boxes[0].connected  # disconnected after the failed subscription
        assert remote.failures == 1 and "notify timed out" in remote.last_error


async def test_a_programming_error_is_not_taken_for_a_radio_failure() -> None:
    async def broken(on_disconnect: object) -> object:
        raise KeyError("bug")

    remote = BleRemote(broken, paired(), clock=InstantSleepClock())  # type: ignore[arg-type]
    async with running_hub(CONFIG) as hub:
        task = asyncio.create_task(remote.run(hub.hub))
        with pytest.raises(KeyError):
            await asyncio.wait_for(task, 5.0)
        assert remote.failures == 0


def test_from_config_uses_the_remote_section() -> None:
    config = RemoteConfig(ble_name="rover-remote", max_message_bytes=100, ble_reconnect_max_s=3.0)
    remote = BleRemote.from_config(config, paired())
    assert (remote.max_line_bytes, remote.backoff_initial, remote.backoff_max) == (100, 0.5, 3.0)
    assert callable(bleak_factory(config, paired()))  # made without importing or scanning anything


def test_a_configured_address_counts_as_paired_and_is_validated() -> None:
    boxes = PairedBoxes(None, RemoteConfig(ble_address="aa-bb-cc-dd-ee-01").ble_address)
    assert boxes.is_paired("AA:BB:CC:DD:EE:01") and not boxes.is_paired("AA:BB:CC:DD:EE:02")
    with pytest.raises(ValidationError, match="ble_address"):
        RemoteConfig(ble_address="box-1")


def asking(command: str | None) -> dict[str, object]:
    """A status as the daemon publishes it, with or without a question waiting."""
    question = None if command is None else {"command": command, "frame": 7, "waiting_s": 0.0}
    return {"mode": "autonomous", "question": question}


async def test_the_boxs_lamp_follows_the_rovers_question_and_its_g_answers_it() -> None:
    factory = BoxFactory()
    remote = BleRemote(factory, paired(), clock=InstantSleepClock())
    async with running_hub(CONFIG) as hub:
        hub.start(remote.run(hub.hub))
        box = await factory.connected(0)
        remote.publish_status(asking(None))  # no question: the lamp stays as it was (off)
        remote.publish_status(asking("L"))
        remote.publish_status(asking("L"))  # the same question: written once
        await wait_until(lambda: len(box.replies()) >= 1, 5.0, "the lamp lit")
        assert box.replies() == [b"ask L\n"]
        box.press("G")  # nobody drives: the box's "go on" claims, as its presses do
        assert await hub.next_event() == GoOn(-1, "ble")
        remote.publish_status(asking(None))
        await wait_until(lambda: len(box.replies()) >= 2, 5.0, "the lamp put out")
        assert box.replies() == [b"ask L\n", b"ask off\n"]
        remote.publish_status(asking("R"))
        box.drop()  # it drops out while the rover asks, and is told again when it is back
        second = await factory.connected(1)
        await wait_until(lambda: len(second.replies()) >= 1, 5.0, "the lamp lit again")
        assert second.replies() == [b"ask R\n"]
