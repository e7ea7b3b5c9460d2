"""The motor link over BLE (bleak): a Nordic UART Service, or an HM-10 module, wired to the Arduino.

The same line protocol as on USB serial. The device is found by address or by name
(LinkConfig.ble_address / ble_name). Writes are cut to the characteristic's largest
write-without-response (MTU - 3, 20 bytes on an HM-10). The bleak client is made by a
factory, so tests give a fake one and the real backend is imported only when used.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable
from typing import Any, Protocol, cast

from roverd.adapters.motor_link import ByteStream, ReconnectingMotorLink
from roverd.adapters.settings import LinkConfig
from roverd.errors import LinkError
from roverd.ports import Clock

# Nordic UART Service: the host writes to RX, the board notifies on TX.
NUS_SERVICE = "6e400001-b5a3-f393-e0a9-e50e24dcca9e"
NUS_RX = "6e400002-b5a3-f393-e0a9-e50e24dcca9e"
NUS_TX = "6e400003-b5a3-f393-e0a9-e50e24dcca9e"
# HM-10 (and its clones): one characteristic both ways.
HM10_SERVICE = "0000ffe0-0000-1000-8000-00805f9b34fb"
HM10_CHAR = "0000ffe1-0000-1000-8000-00805f9b34fb"
MIN_CHUNK = 20  # ATT default MTU 23 minus 3
RECEIVE_QUEUE = 256  # notifications waiting to be read; more means the reader is stuck


class BleCharacteristic(Protocol):
    """The part of bleak's BleakGATTCharacteristic used here."""

    @property
    def uuid(self) -> str: ...

    @property
    def properties(self) -> list[str]: ...

    @property
    def max_write_without_response_size(self) -> int: ...


class BleServices(Protocol):
    def get_characteristic(self, specifier: str) -> BleCharacteristic | None: ...


class BleClient(Protocol):
    """The part of bleak's BleakClient used here."""

    @property
    def is_connected(self) -> bool: ...

    @property
    def services(self) -> BleServices: ...

    async def connect(self) -> Any: ...

    async def disconnect(self) -> Any: ...

    async def start_notify(self, char_specifier: Any, callback: Callable[[Any, bytearray], None]) -> Any: ...

    async def write_gatt_char(self, char_specifier: Any, data: bytes, response: bool) -> Any: ...


# (config, on_disconnect) -> an unconnected client for the configured device
BleClientFactory = Callable[[LinkConfig, Callable[[], None]], Awaitable[BleClient]]


async def bleak_client_factory(config: LinkConfig, on_disconnect: Callable[[], None]) -> BleClient:
    """Scan for the configured device with bleak and wrap it in a BleakClient."""
    try:
        from bleak import BleakClient, BleakScanner
    except ImportError as error:  # pragma: no cover - bleak is a dependency
        raise LinkError(f"BLE needs the bleak package: {error}") from None
    timeout = config.connect_timeout_s / 2
    try:
        if config.ble_address:
            device = await BleakScanner.find_device_by_address(config.ble_address, timeout=timeout)
            wanted = f"address {config.ble_address}"
        else:
            device = await BleakScanner.find_device_by_name(config.ble_name, timeout=timeout)
            wanted = f"name {config.ble_name!r}"
    except Exception as error:  # bleak raises backend-specific errors (no adapter, no D-Bus)
        raise LinkError(f"BLE scan failed: {error}; is Bluetooth on (bluetoothctl power on)?") from None
    if device is None:
        raise LinkError(
            f"no BLE device with {wanted} seen within {timeout:g} s; power the board, or set "
            "link.ble_address / link.ble_name in config.toml"
        )
    client = BleakClient(device, disconnected_callback=lambda _client: on_disconnect())
    # bleak's types are narrower (Literal property names) than this module's Protocol.
    return cast(BleClient, client)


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
            except Exception as error:  # backend errors differ per OS
                raise LinkError(f"BLE write failed: {error}") from None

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
            with contextlib.suppress(Exception):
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
        with contextlib.suppress(Exception):
            await client.disconnect()
        raise
    except Exception as error:  # backend errors differ per OS
        with contextlib.suppress(Exception):
            await client.disconnect()
        raise LinkError(f"BLE connect failed: {error}") from None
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
