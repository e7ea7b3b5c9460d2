"""The remote protocol: JSON messages (pydantic), the events a remote puts on the runtime's queue.

Client -> server (text frames, JSON, every message carries `"v": 1` and a `"type"`):

    {"v": 1, "type": "drive", "command": "F" | "L" | "R"}   repeated while held (~every 100 ms)
    {"v": 1, "type": "release"}                             the finger left the button
    {"v": 1, "type": "stop"}                                latches the e-stop (anyone may send it)
    {"v": 1, "type": "reset"}                               clears the e-stop
    {"v": 1, "type": "mode", "mode": "idle" | "train_vision" | "training" | "autonomous"}
    {"v": 1, "type": "claim"}                               become the driver (latest asker wins)
    {"v": 1, "type": "ping", "id": 7, "seen": 41}            seen (optional): the newest status seq shown
    {"v": 1, "type": "pair", "address": "AA:BB:CC:DD:EE:FF"}   the driver lets this BLE box connect
    {"v": 1, "type": "unpair", "address": "AA:BB:CC:DD:EE:FF"} the driver forgets a paired box
    {"v": 1, "type": "undo", "seconds": 5}                  drop the cases and samples of the last 5 s
    {"v": 1, "type": "exclude", "serial": 17, "excluded": true}  case 17 not for evolution (false: use it)
    {"v": 1, "type": "clear", "what": "cases" | "road"}     delete every case, or the road library
    {"v": 1, "type": "fresh_lineage"}                       evolution starts over (lineage set aside)
    {"v": 1, "type": "cases", "after": 0}                   the stored cases; thumbnails above `after`
    {"v": 1, "type": "go_on", "frame": 412}                 answer the rover's question: drive on
                                                            (frame: the newest camera frame shown)

Server -> client:

    {"v": 1, "type": "status", "status": {..., "seq": int}, "role": "driver" | "watcher",
     "has_driver": bool, "clients": int}                   seq: what a ping's `seen` acknowledges
    {"v": 1, "type": "frame", "seq": int, "size": int, "camera": int}  then one binary frame (the
                                                            JPEG); camera: its camera frame (-1: unknown)
    {"v": 1, "type": "role", "role": "driver" | "watcher", "reason": str}
    {"v": 1, "type": "error", "field": "command", "message": str}
    {"v": 1, "type": "pong", "id": 7}
    {"v": 1, "type": "cases", "version": int, "after": int, "cases": [{"serial": int, "command": "F",
     "source": "demonstration" | "correction" | "approval" | "asked", "excluded": bool,
     "thumb": base64 JPEG}]}

Everything here is pure and `parse_client_message` never raises. The policy (who drives, rate
limits, the dead-man rule) is roverd.core.remote_session, one for every remote; the adapters
(roverd.adapters.web_remote, ble_remote) only turn their frames and lines into these messages.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Annotated, Literal, TypeAlias

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from roverd.core.commands import Command
from roverd.core.mode_events import TeachingEdit
from roverd.core.replaced import KEPT_S

PROTOCOL_VERSION = 1
"""The `v` field every message carries; a client speaking another version gets an error."""

ModeName = Literal["idle", "train_vision", "training", "autonomous"]
"""The modes an operator can ask for (the e-stop is not a mode one sets; `stop` latches it)."""

MODE_NAMES: tuple[ModeName, ...] = ("idle", "train_vision", "training", "autonomous")

Role = Literal["driver", "watcher"]

_MAC = re.compile(r"^[0-9A-F]{2}([:-][0-9A-F]{2}){5}$")
_UUID = re.compile(r"^[0-9A-F]{8}-[0-9A-F]{4}-[0-9A-F]{4}-[0-9A-F]{4}-[0-9A-F]{12}$")


def ble_address(text: str) -> str:
    """A BLE box's address in one spelling (upper case, `:` between the bytes): a MAC such as
    `AA:BB:CC:DD:EE:FF` (Linux, what the rover uses) or the UUID macOS gives a peripheral.
    ValueError naming the value and the expected form otherwise."""
    value = text.strip().upper()
    if _MAC.match(value):
        return value.replace("-", ":")
    if _UUID.match(value):
        return value
    raise ValueError(
        f"BLE address {text[:60]!r} is not of the form AA:BB:CC:DD:EE:FF (six hex bytes; "
        "`bluetoothctl devices` lists them)"
    )


BleAddress = Annotated[str, Field(max_length=40), AfterValidator(ble_address)]
"""A validated, normalised BLE box address (ble_address)."""

# --------------------------------------------------------------------------- messages


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    v: Literal[1] = 1


class DriveMessage(_Message):
    """Drive this command while held; the client repeats it faster than the hold timeout."""

    type: Literal["drive"] = "drive"
    command: Literal["F", "L", "R"]

    @property
    def drive_command(self) -> Command:
        """The command as the Command enum."""
        return Command.from_letter(self.command)


class ReleaseMessage(_Message):
    """The held drive button was let go: stop now instead of waiting for the hold timeout.
    `up`: the finger or key was lifted (with whole steps a press's first step then runs to its
    end); false for a lost touch, a lost window or a hidden page, which stop at once."""

    type: Literal["release"] = "release"
    up: bool = False


class StopMessage(_Message):
    """Emergency stop: latches until a reset."""

    type: Literal["stop"] = "stop"


class ResetMessage(_Message):
    """Clear a latched emergency stop."""

    type: Literal["reset"] = "reset"


class ModeMessage(_Message):
    """Switch the operating mode."""

    type: Literal["mode"] = "mode"
    mode: ModeName


class ClaimMessage(_Message):
    """Ask to become the driver; the previous driver becomes a watcher."""

    type: Literal["claim"] = "claim"


class PingMessage(_Message):
    """Round-trip probe; answered with a pong carrying the same id. `seen`: the newest status
    `seq` the client has shown (a client that sends it watches only while it keeps up)."""

    type: Literal["ping"] = "ping"
    id: int = Field(0, ge=0, le=2**53)
    seen: int | None = Field(None, ge=0, le=2**53)


class PairMessage(_Message):
    """Let the BLE button box with this address connect (the driver's; the status lists the
    boxes seen but not paired)."""

    type: Literal["pair"] = "pair"
    address: BleAddress


class UnpairMessage(_Message):
    """Forget a paired BLE button box: it is not connected again (the driver's)."""

    type: Literal["unpair"] = "unpair"
    address: BleAddress


MAX_UNDO_S = KEPT_S
"""The longest undo a page may ask for, in seconds: as long as the libraries remember what
their newest entries replaced (roverd.core.replaced), so an undo brings all of it back."""


class UndoMessage(_Message):
    """Drop the cases and road samples recorded in the last `seconds` (the driver's)."""

    type: Literal["undo"] = "undo"
    seconds: float = Field(5.0, gt=0, le=MAX_UNDO_S)


class ExcludeMessage(_Message):
    """Keep the stored case `serial` from evolution (`excluded`), or give it back (the driver's)."""

    type: Literal["exclude"] = "exclude"
    serial: int = Field(ge=1, le=2**53)
    excluded: bool = True


class ClearMessage(_Message):
    """Delete every training case, or the road library (the driver's)."""

    type: Literal["clear"] = "clear"
    what: Literal["cases", "road"]


class FreshLineageMessage(_Message):
    """Start evolution over: the lineage and its controller are set aside (the driver's)."""

    type: Literal["fresh_lineage"] = "fresh_lineage"


class CasesRequest(_Message):
    """Ask for the stored cases (anyone may); thumbnails come for the serials above `after`
    (the page keeps those it has)."""

    type: Literal["cases"] = "cases"
    after: int = Field(0, ge=0, le=2**53)


class GoOnMessage(_Message):
    """The rover asked for help and the person lets its own command stand (the driver's);
    `frame`: the newest camera frame the page showed (-1: none yet)."""

    type: Literal["go_on"] = "go_on"
    frame: int = Field(-1, ge=-1, le=2**53)


ClientMessage: TypeAlias = Annotated[
    DriveMessage
    | ReleaseMessage
    | StopMessage
    | ResetMessage
    | ModeMessage
    | ClaimMessage
    | PingMessage
    | PairMessage
    | UnpairMessage
    | UndoMessage
    | ExcludeMessage
    | ClearMessage
    | FreshLineageMessage
    | CasesRequest
    | GoOnMessage,
    Field(discriminator="type"),
]

CLIENT_TYPES: tuple[str, ...] = (
    "drive", "release", "stop", "reset", "mode", "claim", "ping", "pair", "unpair",
    "undo", "exclude", "clear", "fresh_lineage", "cases", "go_on",
)

EditMessage: TypeAlias = UndoMessage | ExcludeMessage | ClearMessage | FreshLineageMessage
"""The driver's changes of the teaching data."""


def teaching_edit(message: EditMessage) -> TeachingEdit:
    """The mode machine's TeachingEdit of an edit message."""
    if isinstance(message, UndoMessage):
        return TeachingEdit("undo", seconds=message.seconds)
    if isinstance(message, ExcludeMessage):
        return TeachingEdit("exclude" if message.excluded else "include", serials=(message.serial,))
    if isinstance(message, ClearMessage):
        return TeachingEdit("clear_cases" if message.what == "cases" else "clear_road")
    return TeachingEdit("fresh_lineage")


class StatusMessage(_Message):
    """The runtime's status plus what this client is (driver or watcher)."""

    type: Literal["status"] = "status"
    status: dict[str, object]
    role: Role
    has_driver: bool
    clients: int = Field(ge=0)


class FrameNotice(_Message):
    """Announces the binary message that follows: one JPEG of `size` bytes."""

    type: Literal["frame"] = "frame"
    seq: int = Field(ge=0)
    size: int = Field(ge=0)
    camera: int = Field(-1, ge=-1)  # the camera frame it shows (the page's "go on" names it)


class RoleMessage(_Message):
    """Tells a client it became the driver or a watcher, and why."""

    type: Literal["role"] = "role"
    role: Role
    reason: str = ""


class ErrorReply(_Message):
    """A message was refused; `field` names the offending field (or `(json)`, `(message)`)."""

    type: Literal["error"] = "error"
    field: str
    message: str


class PongMessage(_Message):
    """Answer to a ping."""

    type: Literal["pong"] = "pong"
    id: int = Field(0, ge=0, le=2**53)


class CaseEntry(BaseModel):
    """One stored case in a CasesMessage; `thumb` is its JPEG thumbnail in base64, "" when
    the page has it already (serial not above `after`) or none was stored."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    serial: int = Field(ge=1)
    command: Literal["F", "L", "R"]
    source: Literal["demonstration", "correction", "approval", "asked"]
    excluded: bool
    thumb: str = ""


class CasesMessage(_Message):
    """The stored cases, oldest first, for a person to review (the answer to `cases`);
    `version` changes with every change of the store (the status carries it too)."""

    type: Literal["cases"] = "cases"
    version: int = Field(ge=0)
    after: int = Field(0, ge=0)
    cases: list[CaseEntry] = []


ServerMessage: TypeAlias = Annotated[
    StatusMessage | FrameNotice | RoleMessage | ErrorReply | PongMessage | CasesMessage,
    Field(discriminator="type"),
]


# --------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class Drive:
    """Drive `command` now; repeated for every accepted repeat while the driver holds it."""

    command: Command
    client: str


@dataclass(frozen=True, slots=True)
class Release:
    """Nothing is held any more: the driver let go (`let_go`), the repeat was late, or the driver left."""

    reason: str
    let_go: bool = False


@dataclass(frozen=True, slots=True)
class Stop:
    """Latch the emergency stop (any client may send it, driver or not)."""

    client: str


@dataclass(frozen=True, slots=True)
class Reset:
    """Clear the emergency stop."""

    client: str


@dataclass(frozen=True, slots=True)
class SetMode:
    """Switch to `mode`."""

    mode: ModeName
    client: str


@dataclass(frozen=True, slots=True)
class Supervision:
    """Whether a person is watching: some paired client is connected and answering.

    `watched` False means nobody has been heard for the autonomy timeout (or the last client
    left); Autonomous stops then, and resumes only when a person asks for it again.
    """

    watched: bool
    reason: str


@dataclass(frozen=True, slots=True)
class PairBox:
    """The driver `client` asked to pair (`paired` True) or unpair the BLE box `address`.
    Not an event for the runtime's queue: the hub hands it to the paired-box list."""

    address: str
    paired: bool
    client: str


@dataclass(frozen=True, slots=True)
class EditData:
    """The driver `client` asked for a change of the teaching data."""

    edit: TeachingEdit
    client: str


@dataclass(frozen=True, slots=True)
class ListCases:
    """`client` asked for the stored cases (thumbnails above serial `after`). Not an event for
    the runtime's queue: the hub answers it from the case store."""

    client: str
    after: int


@dataclass(frozen=True, slots=True)
class GoOn:
    """The driver `client` answered the rover's question with "go on", having shown `frame`."""

    frame: int
    client: str


RemoteEvent: TypeAlias = Drive | Release | Stop | Reset | SetMode | Supervision | EditData | GoOn
"""What the remote policy (roverd.core.remote_session) puts on the runtime's queue."""
