"""A BLE remote: a bleak central connected to a Nordic UART button box whose lines become client messages.

The peripheral (a button box, or a phone app in peripheral mode) notifies lines on the NUS TX
characteristic: `F`, `L`, `R` (drive, repeated while held, like the web page), `S` (stop:
latches the e-stop), `C` (clear the e-stop), `T` (take over driving), `M <mode>` (idle,
train_vision, training, autonomous), `G` (go on: answer the rover's question by letting its
own command stand). This adapter only turns them into the protocol's client messages and
hands them to the runtime's RemoteHub, which applies the one policy of every remote; an
ErrorReply of the hub (a bad line, a refusal) is written back as `err <reason>` on the NUS RX
characteristic.

Asking (`[learning] ask_for_help`): the box has a lamp. When the rover stands and asks, the
box is written `ask <command>` (the command the rover would drive: light the lamp); when the
question is answered or dropped, `ask off`; a box that connects is told the current state.
The box answers with a press (`F`/`L`/`R`) or `G`. A box shows no frame, so its `G` is never
recorded as an approval (the page's "go on" is, when the page showed the frame asked about):
it only lets the rover drive on.

Pairing: only a box whose address is paired (`roverd ble pair ADDRESS`, the page, or
`[remote] ble_address`) is connected. The scan looks for paired addresses and for boxes
advertising `[remote] ble_name`; an unpaired one is noted for the page (`BoxPairing.seen`),
logged once with how to pair it, and not connected: a connected box would count as a person
watching Autonomous and would hold the radio link of the box that is meant to connect.

The claim rule: the box connects as a watcher and never takes the wheel by connecting. Its
drive press (`F`/`L`/`R`) claims when nobody drives; when somebody else drives the press is
refused (`err drive: web-1 drives and you are watching; ...`), and the box takes over with
its `T` line (take over: the page's claim). A box that drove and dropped out drives again
when it reconnects before anyone else claimed; otherwise it comes back watching. When the
box disconnects, only its own hold is released. The central reconnects with backoff.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any, Protocol, cast

from roverd.adapters.ble import (
    NUS_RX,
    NUS_TX,
    Backoff,
    BleClient,
    ble_errors,
    connect_with_backoff,
    scan,
)
from roverd.adapters.settings import RemoteConfig
from roverd.core.remote import (
    MODE_NAMES,
    ClaimMessage,
    ClientMessage,
    DriveMessage,
    ErrorReply,
    GoOnMessage,
    ModeMessage,
    ModeName,
    ResetMessage,
    RoleMessage,
    ServerMessage,
    StopMessage,
)
from roverd.core.remote import ble_address as normalised_address
from roverd.errors import LinkError
from roverd.ports import BoxPairing, Clock, MonotonicClock, RemoteHub

log = logging.getLogger(__name__)

CLIENT_ID = "ble"
"""The box's client id at the hub (there is one BLE remote)."""
INBOX = 64  # notifications waiting to be decoded; a flooding box loses lines, not memory
OUTBOX = 8  # `err` replies waiting to be written; more are dropped
REPLY_BYTES = 180  # an `err` line is cut to this (a few ATT writes at most)


class BoxClient(BleClient, Protocol):
    """A bleak client of a button box: the BLE client and the address it is for."""

    @property
    def address(self) -> str:
        """The peripheral's address (a MAC on Linux)."""
        ...


ClientFactory = Callable[[Callable[[], None]], Awaitable[BoxClient]]
"""Given the disconnect callback, find a box and return an unconnected client for it."""

_DRIVES: dict[str, DriveMessage] = {
    "F": DriveMessage(command="F"),
    "L": DriveMessage(command="L"),
    "R": DriveMessage(command="R"),
}


class LineDecoder:
    """Bytes in, complete lines out; a line longer than `max_bytes` is dropped whole."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._buffer = bytearray()
        self._overflow = False
        self.dropped = 0

    def feed(self, data: bytes) -> list[str]:
        """The lines completed by `data` (without line ends, stripped, non-empty)."""
        lines: list[str] = []
        for byte in data:
            if byte in (0x0A, 0x0D):
                if self._overflow:
                    self.dropped += 1
                elif self._buffer:
                    text = self._buffer.decode("utf-8", "replace").strip()
                    if text:
                        lines.append(text)
                self._buffer.clear()
                self._overflow = False
            elif not self._overflow:
                self._buffer.append(byte)
                if len(self._buffer) > self.max_bytes:
                    self._buffer.clear()
                    self._overflow = True
        return lines


def parse_line(line: str) -> ClientMessage | ErrorReply:
    """The client message a line stands for, or an ErrorReply naming what was wrong. Never raises."""
    text = line.strip()
    word, _, rest = text.partition(" ")
    upper = word.upper()
    if upper in _DRIVES and not rest:
        return _DRIVES[upper]
    if upper == "S" and not rest:
        return StopMessage()
    if upper == "C" and not rest:
        return ResetMessage()
    if upper == "T" and not rest:
        return ClaimMessage()
    if upper == "G" and not rest:
        return GoOnMessage(frame=-1)  # no frame shown: drives on, never an approval
    if upper == "M":
        mode = rest.strip().lower()
        for name in MODE_NAMES:
            if mode == name:
                chosen: ModeName = name
                return ModeMessage(mode=chosen)
        return ErrorReply(field="mode", message=f"mode {mode!r} unknown; one of {', '.join(MODE_NAMES)}")
    return ErrorReply(
        field="(line)", message=f"line {text[:40]!r} unknown; send F, L, R, S, C, T, G or M <mode>"
    )


LAMP_OFF = b"ask off\n"
"""The lamp line while nothing is asked (and what a box that just connected is taken to show)."""


def lamp_line(status: dict[str, object]) -> bytes:
    """What the box's lamp shows for a status: `ask <command>` while the rover asks (its
    `question`), else `ask off`."""
    question = status.get("question")
    if isinstance(question, dict) and isinstance(question.get("command"), str):
        return f"ask {question['command']}\n".encode()
    return LAMP_OFF


def unpaired_hint(address: str, name: str) -> str:
    """The log line for a box seen but not paired: what it is and how to pair it."""
    called = f" ({name!r})" if name else ""
    return (
        f"BLE box {address}{called} is not paired, so it is not connected; pair it with "
        f"`roverd ble pair {address}` or from the page (driver)"
    )


def note_unpaired(pairing: BoxPairing, address: str, name: str) -> None:
    """Tell `pairing` an unpaired box was seen; log it the first time."""
    if pairing.seen(address, name):
        log.warning("%s", unpaired_hint(address, name))


def bleak_factory(config: RemoteConfig, pairing: BoxPairing, scan_timeout: float = 10.0) -> ClientFactory:
    """The real factory: scan for a paired box (by address) while noting the unpaired boxes that
    advertise `remote.ble_name`, then a BleakClient for the paired one."""

    async def make(on_disconnect: Callable[[], None]) -> BoxClient:
        from bleak import BleakClient

        def wanted(device: Any, advertisement: Any) -> bool:
            address = str(device.address)
            if pairing.is_paired(address):
                return True
            name = str(getattr(advertisement, "local_name", None) or device.name or "")
            if config.ble_name and name == config.ble_name:
                note_unpaired(pairing, address, name)
            return False

        async def find(scanner: Any) -> Any:
            return await scanner.find_device_by_filter(wanted, timeout=scan_timeout)

        device = await scan(find, "the remote")
        if device is None:
            raise LinkError(
                f"no paired BLE box seen within {scan_timeout:g} s; is it on? (roverd ble list shows "
                "the paired ones; an unpaired box advertising remote.ble_name is listed on the page)"
            )
        try:
            client = BleakClient(device, disconnected_callback=lambda _client: on_disconnect())
        except ble_errors() as error:  # no usable backend on this machine
            raise LinkError(f"BLE unavailable: {error or type(error).__name__}") from None
        # bleak's types are narrower (Literal property names) than this module's Protocol.
        return cast(BoxClient, client)

    return make


@dataclass(eq=False)
class _Connection:
    """One connected box and the notifications it sent (None: it disconnected)."""

    client: BoxClient
    address: str
    inbox: asyncio.Queue[bytes | None]


class BleRemote:
    """Keep a BLE button box connected, its lines going to the hub; see roverd.ports.RemoteChannel."""

    def __init__(
        self,
        factory: ClientFactory,
        pairing: BoxPairing,
        *,
        max_line_bytes: int = 64,
        backoff_initial: float = 0.5,
        backoff_max: float = 10.0,
        clock: Clock | None = None,
    ) -> None:
        self._factory = factory
        self.pairing = pairing
        self.max_line_bytes = max_line_bytes
        self.backoff_initial = backoff_initial
        self.backoff_max = backoff_max
        self._clock = clock or MonotonicClock()
        self.connected = False
        self.connections = 0
        self.failures = 0
        self.last_error = ""
        self.address = ""  # the connected box's ("" while none is)
        self.lamp = LAMP_OFF  # what the newest status says the box's lamp shows
        self._lamp_sent = b""  # what the connected box was last written of it
        self._outbox: asyncio.Queue[bytes] | None = None  # the connected box's replies

    @classmethod
    def from_config(cls, config: RemoteConfig, pairing: BoxPairing, clock: Clock | None = None) -> BleRemote:
        """A BLE remote for the boxes `pairing` lets in (found by address, or by `ble_name`
        for the page to pair), with the real bleak client."""
        return cls(
            bleak_factory(config, pairing),
            pairing,
            max_line_bytes=min(config.max_message_bytes, 256),
            backoff_max=config.ble_reconnect_max_s,
            clock=clock,
        )

    def publish_status(self, status: dict[str, object]) -> None:
        """A button box has no screen, only its lamp: written when the question comes or goes."""
        self.lamp = lamp_line(status)
        self._send_lamp()

    def _send_lamp(self) -> None:
        """Write the lamp's state to the connected box if it changed (a full outbox: the next
        status tries again)."""
        if self._outbox is None or self.lamp == self._lamp_sent:
            return
        with contextlib.suppress(asyncio.QueueFull):
            self._outbox.put_nowait(self.lamp)
            self._lamp_sent = self.lamp

    def publish_frame(self, jpeg: bytes, camera: int = -1) -> None:
        """A button box has no screen: frames are not sent over BLE."""

    async def run(self, hub: RemoteHub) -> None:
        """Connect, serve the box as a client of `hub`, reconnect with backoff; until cancelled."""
        backoff = Backoff(self.backoff_initial, self.backoff_max)
        while True:
            connection = await connect_with_backoff(self._open, backoff, self._clock, self._failed)
            await self._serve(connection, hub)
            await self._clock.sleep(backoff.next())

    async def _open(self) -> _Connection:
        inbox: asyncio.Queue[bytes | None] = asyncio.Queue(INBOX)
        loop = asyncio.get_running_loop()

        def on_data(_sender: object, data: bytearray) -> None:
            with contextlib.suppress(asyncio.QueueFull):
                inbox.put_nowait(bytes(data))

        def ended() -> None:
            if inbox.full():  # the end must get through: it costs the oldest line
                inbox.get_nowait()
            inbox.put_nowait(None)

        def on_disconnect() -> None:  # bleak may call it from another thread
            loop.call_soon_threadsafe(ended)

        client = await self._factory(on_disconnect)
        try:
            address = normalised_address(client.address)
        except ValueError as error:
            raise LinkError(f"BLE box address unusable: {error}") from None
        if not self.pairing.is_paired(address):  # never connected: it cannot drive or watch
            note_unpaired(self.pairing, address, "")  # the hint, once
            raise LinkError(f"BLE box {address} is not paired")
        try:
            await client.connect()
            await client.start_notify(NUS_TX, on_data)
        except BaseException:
            with contextlib.suppress(*ble_errors()):
                await client.disconnect()
            raise
        return _Connection(client, address, inbox)

    async def _serve(self, connection: _Connection, hub: RemoteHub) -> None:
        """One connection, from connect to disconnect: the box is a client of `hub` meanwhile."""
        client = connection.client
        outbox: asyncio.Queue[bytes] = asyncio.Queue(OUTBOX)

        def deliver(message: ServerMessage) -> None:
            if isinstance(message, ErrorReply):
                # a watching box's refused presses are routine; a bad line means a wrong box
                level = logging.DEBUG if message.field == "type" else logging.WARNING
                log.log(level, "BLE remote: %s", message.message)
                with contextlib.suppress(asyncio.QueueFull):
                    outbox.put_nowait(f"err {message.message}\n".encode()[:REPLY_BYTES])
            elif isinstance(message, RoleMessage):
                log.info("BLE remote is the %s: %s", message.role, message.reason)

        self.connected = True
        self.address = connection.address
        self.connections += 1
        log.info("BLE remote connected: box %s", connection.address)
        # A watcher until its press or T claims (or it drove when it dropped out): never the wheel
        # just for connecting.
        hub.connect(CLIENT_ID, deliver, keepalive=False, press_claims=True)
        writer = asyncio.create_task(self._write_replies(client, outbox), name="ble-remote-replies")
        self._outbox, self._lamp_sent = outbox, LAMP_OFF
        self._send_lamp()  # a box that connects while the rover asks lights its lamp
        decoder = LineDecoder(self.max_line_bytes)
        try:
            while client.is_connected:
                data = await connection.inbox.get()
                if data is None:
                    break
                for line in decoder.feed(data):
                    hub.receive(CLIENT_ID, parse_line(line))
        finally:
            self.connected = False
            self.address = ""
            self._outbox = None
            hub.disconnect(CLIENT_ID)
            writer.cancel()
            await asyncio.wait([writer])  # neither swallows nor ignores a cancel of this task
            with contextlib.suppress(*ble_errors()):
                await client.disconnect()
            log.info("BLE remote disconnected")

    async def _write_replies(self, client: BleClient, outbox: asyncio.Queue[bytes]) -> None:
        while True:
            data = await outbox.get()
            try:
                await client.write_gatt_char(NUS_RX, data, False)
            except ble_errors() as error:
                log.warning("BLE remote: reply not sent: %s", error or type(error).__name__)

    def _failed(self, error: Exception, delay: float) -> None:
        self.failures += 1
        text = str(error) or type(error).__name__
        # the same failure again (no box, an unpaired box) is logged once, not every retry
        level = logging.DEBUG if text == self.last_error else logging.WARNING
        self.last_error = text
        log.log(level, "BLE remote: connection failed: %s; retrying in %.1f s", text, delay)
