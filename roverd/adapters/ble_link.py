"""The motor link over BLE (bleak): a Nordic UART Service, or an HM-10 module, wired to the Arduino.

The same line protocol as on USB serial. The device is found by address or by name
(LinkConfig.ble_address / ble_name) with the scanning, UUIDs and client Protocol that
roverd.adapters.ble shares with the BLE remote; reconnecting with backoff is the
ReconnectingMotorLink's, as for the serial link. Writes are cut to the characteristic's largest
write-without-response (MTU - 3, 20 bytes on an HM-10). The bleak client is made by a
factory, so tests give a fake one and the real backend is imported only when used.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable
from typing import Any

from roverd.adapters.ble import (
    NUS_RX,
    NUS_SERVICE,
    NUS_TX,
    BleCharacteristic,
    BleClient,
    BleServices,
    ble_errors,
    bleak_client,
)
from roverd.adapters.motor_link import ByteStream, ReconnectingMotorLink
from roverd.adapters.settings import LinkConfig
from roverd.errors import LinkError
from roverd.ports import Clock

# HM-10 (and its clones): one characteristic both ways.
HM10_SERVICE = "0000ffe0-0000-1000-8000-00805f9b34fb"
HM10_CHAR = "0000ffe1-0000-1000-8000-00805f9b34fb"
MIN_CHUNK = 20  # ATT default MTU 23 minus 3
RECEIVE_QUEUE = 256  # notifications waiting to be read; more means the reader is stuck

# (config, on_disconnect) -> an unconnected client for the configured device
BleClientFactory = Callable[[LinkConfig, Callable[[], None]], Awaitable[BleClient]]


async def bleak_client_factory(config: LinkConfig, on_disconnect: Callable[[], None]) -> BleClient:
    """Scan for the configured device with bleak and wrap it in a BleakClient."""
    return await bleak_client(
        config.ble_address, config.ble_name, config.connect_timeout_s / 2,
        "link.ble_address / link.ble_name", on_disconnect,
    )


class BleStream:
    """One connected BLE UART as a ByteStream."""

    def __init__(
        self,
        client: BleClient,
        write_char: BleCharacteristic,
        chunk: int,
        response: bool,
        received: asyncio.Queue[bytes | None],
    ) -> None:
        self._client = client
        self._write_char = write_char
        self.chunk = chunk
        self._response = response
        self._received = received
        self._urgent: set[asyncio.Task[None]] = set()

    async def read(self) -> bytes:
        data = await self._received.get()
        if data is None:
            raise LinkError("BLE device disconnected")
        return data

    async def write(self, data: bytes) -> None:
        for start in range(0, len(data), self.chunk):
            piece = data[start : start + self.chunk]
            try:
                await self._client.write_gatt_char(self._write_char, piece, self._response)
            except ble_errors() as error:
                raise LinkError(f"BLE write failed: {error or type(error).__name__}") from None

    def write_urgent(self, data: bytes) -> None:
        task = asyncio.get_running_loop().create_task(self._write_quietly(data))
        self._urgent.add(task)
        task.add_done_callback(self._urgent.discard)

    async def _write_quietly(self, data: bytes) -> None:
        with contextlib.suppress(LinkError):
            await self.write(data)

    async def close(self) -> None:
        try:
            if self._urgent:
                # Let the stop byte go out first. asyncio.wait neither cancels it nor swallows a
                # cancel of close itself (wait_for in a suppress(CancelledError) did both).
                await asyncio.wait(set(self._urgent), timeout=0.5)
        finally:
            with contextlib.suppress(*ble_errors()):
                await self._client.disconnect()


def _find_uart(services: BleServices) -> tuple[BleCharacteristic, BleCharacteristic]:
    rx = services.get_characteristic(NUS_RX)
    tx = services.get_characteristic(NUS_TX)
    if rx is not None and tx is not None:
        return rx, tx
    both = services.get_characteristic(HM10_CHAR)
    if both is not None:
        return both, both
    raise LinkError(
        f"the BLE device has neither the Nordic UART Service ({NUS_SERVICE}) nor an HM-10 "
        f"serial characteristic ({HM10_CHAR}); is it the motor board's BLE module?"
    )


async def open_ble_stream(config: LinkConfig, factory: BleClientFactory) -> BleStream:
    """Find, connect and subscribe; the stream ends (read raises) when the device disconnects."""
    received: asyncio.Queue[bytes | None] = asyncio.Queue(RECEIVE_QUEUE)
    loop = asyncio.get_running_loop()

    def push(item: bytes | None) -> None:
        with contextlib.suppress(asyncio.QueueFull):
            received.put_nowait(item)

    def on_disconnect() -> None:
        loop.call_soon_threadsafe(push, None)

    def on_notify(_sender: Any, data: bytearray) -> None:
        push(bytes(data))

    client = await factory(config, on_disconnect)
    try:
        await client.connect()
        write_char, notify_char = _find_uart(client.services)
        await client.start_notify(notify_char, on_notify)
    except LinkError:
        with contextlib.suppress(*ble_errors()):
            await client.disconnect()
        raise
    except ble_errors() as error:
        with contextlib.suppress(*ble_errors()):
            await client.disconnect()
        raise LinkError(f"BLE connect failed: {error or type(error).__name__}") from None
    chunk = max(MIN_CHUNK, int(write_char.max_write_without_response_size))
    response = "write-without-response" not in write_char.properties
    return BleStream(client, write_char, chunk, response, received)


class BleMotorLink(ReconnectingMotorLink):
    """MotorLink over BLE for a LinkConfig (kind = "ble")."""

    def __init__(
        self,
        config: LinkConfig,
        *,
        factory: BleClientFactory = bleak_client_factory,
        clock: Clock | None = None,
    ) -> None:
        async def opener() -> ByteStream:
            return await open_ble_stream(config, factory)

        target = config.ble_address or config.ble_name
        super().__init__(opener, config, name=f"BLE {target}", clock=clock)
