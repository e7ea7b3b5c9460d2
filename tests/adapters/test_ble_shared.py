"""What the BLE adapters share: the error tuple, the backoff and connecting with it on a fake clock."""

from __future__ import annotations

import asyncio

import pytest
from bleak.exc import BleakDBusError, BleakError

from roverd.adapters import ble, ble_link, ble_remote
from roverd.adapters.ble import Backoff, ble_errors, connect_with_backoff
from roverd.errors import LinkError

pytestmark = pytest.mark.timeout(10)


class RecordingClock:
    """A Clock whose sleeps are recorded and take no time."""

    def __init__(self) -> None:
        self.t = 0.0
        self.sleeps: list[float] = []

    def now(self) -> float:
        return self.t

    async def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.t += seconds
        await asyncio.sleep(0)


def test_the_errors_of_a_radio_are_bleaks_oserror_and_timeouts_only() -> None:
    errors = ble_errors()
    assert errors == (BleakError, OSError, TimeoutError)
    assert isinstance(BleakDBusError("org.bluez.Error.Failed", []), errors)
    assert not isinstance(KeyError("bug"), errors)


def test_one_set_of_nordic_uart_uuids() -> None:
    assert ble.NUS_TX == "6e400003-b5a3-f393-e0a9-e50e24dcca9e"
    assert ble.NUS_RX == "6e400002-b5a3-f393-e0a9-e50e24dcca9e"
    for module in (ble_link, ble_remote):  # imported from ble, not defined again
        assert module.NUS_RX is ble.NUS_RX and module.NUS_TX is ble.NUS_TX


def test_backoff_doubles_up_to_the_maximum_and_resets() -> None:
    backoff = Backoff(0.5, 4.0)
    assert [backoff.next() for _ in range(6)] == [0.5, 1.0, 2.0, 4.0, 4.0, 4.0]
    backoff.reset()
    assert backoff.next() == 0.5


async def test_connect_with_backoff_retries_radio_failures_and_resets_on_success() -> None:
    failures: list[BaseException] = [
        BleakError("org.bluez.Error.InProgress"),
        OSError("no adapter"),
        TimeoutError(),
        LinkError("no BLE device seen"),
    ]
    told: list[tuple[str, float]] = []

    async def attempt() -> str:
        if failures:
            raise failures.pop(0)
        return "connected"

    clock = RecordingClock()
    backoff = Backoff(0.5, 10.0)
    result = await connect_with_backoff(
        attempt, backoff, clock, lambda error, delay: told.append((type(error).__name__, delay))
    )
    assert result == "connected"
    assert clock.sleeps == [0.5, 1.0, 2.0, 4.0]
    assert told == [("BleakError", 0.5), ("OSError", 1.0), ("TimeoutError", 2.0), ("LinkError", 4.0)]
    assert backoff.next() == 0.5  # the success reset it


async def test_connect_with_backoff_lets_a_bug_through() -> None:
    async def attempt() -> None:
        raise ValueError("a bug, not a radio")

    clock = RecordingClock()
    with pytest.raises(ValueError):
        await connect_with_backoff(attempt, Backoff(0.5, 1.0), clock, lambda error, delay: None)
    assert clock.sleeps == []
