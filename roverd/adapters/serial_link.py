"""The motor link over USB serial (pyserial-asyncio): the Arduino on /dev/ttyACM0 at 115200 baud."""

from __future__ import annotations

import asyncio
import contextlib

import serial
import serial_asyncio

from roverd.adapters.motor_link import ByteStream, ReconnectingMotorLink
from roverd.adapters.settings import LinkConfig
from roverd.errors import LinkError
from roverd.ports import Clock

READ_CHUNK = 256


class SerialStream:
    """One open serial port as a ByteStream."""

    def __init__(self, port: str, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.port = port
        self._reader = reader
        self._writer = writer

    async def read(self) -> bytes:
        try:
            data = await self._reader.read(READ_CHUNK)
        except (serial.SerialException, OSError) as error:
            raise LinkError(f"serial port {self.port}: read failed ({error}); device unplugged?") from None
        if not data:
            raise LinkError(f"serial port {self.port}: closed by the device")
        return data

    async def write(self, data: bytes) -> None:
        if self._writer.transport.is_closing():
            raise LinkError(f"serial port {self.port}: closed")
        try:
            self._writer.write(data)
            await self._writer.drain()
        except (serial.SerialException, OSError, ConnectionError) as error:
            raise LinkError(f"serial port {self.port}: write failed ({error})") from None

    def write_urgent(self, data: bytes) -> None:
        with contextlib.suppress(serial.SerialException, OSError, RuntimeError):
            if not self._writer.transport.is_closing():
                self._writer.write(data)

    async def close(self) -> None:
        # Buffered bytes (the final stop) are written before the port closes.
        self._writer.close()
        with contextlib.suppress(serial.SerialException, OSError, ConnectionError):
            await self._writer.wait_closed()


async def open_serial_stream(port: str, baud: int) -> SerialStream:
    """Open `port` exclusively in raw 8N1 and drop bytes received before this moment."""
    try:
        reader, writer = await serial_asyncio.open_serial_connection(url=port, baudrate=baud, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as error:
        raise LinkError(
            f"serial port {port}: cannot open ({error}); plug in the board, check link.port "
            "in config.toml, and that your user is in the dialout group"
        ) from None
    transport = writer.transport
    raw = getattr(transport, "serial", None)
    if raw is not None:
        with contextlib.suppress(serial.SerialException, OSError):
            raw.reset_input_buffer()
    return SerialStream(port, reader, writer)


class SerialMotorLink(ReconnectingMotorLink):
    """MotorLink over the serial port of a LinkConfig (kind = "serial")."""

    def __init__(self, config: LinkConfig, *, clock: Clock | None = None) -> None:
        async def opener() -> ByteStream:
            return await open_serial_stream(config.port, config.baud)

        super().__init__(opener, config, name=f"serial {config.port}", clock=clock)
