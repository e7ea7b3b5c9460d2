"""What the daemon's loops share: the devices, the daemon's state, the typed event queue."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeAlias

from roverd.app.state.fitness_history import FitnessHistory
from roverd.core import mode_events, modes
from roverd.core import remote as remote_events

if TYPE_CHECKING:
    from roverd.app.config import RoverConfig
    from roverd.app.logs import EventLog
    from roverd.app.state.paired_boxes import PairedBoxes
    from roverd.core.cases import TrainingCases
    from roverd.core.commands import Command
    from roverd.core.confidence import Confidence, Familiar, Voters
    from roverd.core.controller import Controller, Decider
    from roverd.core.vision import RoadLibrary
    from roverd.ports import Camera, CameraSettings, Clock, FrameArray, MotorLink, RemoteChannel

VideoEncoder = Callable[["FrameArray", int], bytes]
"""A frame and a JPEG quality to the bytes the remotes show (an adapter's; chosen by the caller)."""


@dataclass
class Devices:
    """The outside world as the runtime sees it, chosen by configuration."""

    camera: Camera
    link: MotorLink
    remotes: Sequence[RemoteChannel] = ()
    encode_video: VideoEncoder | None = None  # None: no video to the remotes
    boxes: PairedBoxes | None = None  # the paired BLE boxes (None: no BLE remote)


@dataclass(frozen=True, slots=True)
class Beat:
    """Liveness probe the status loop sends through the event queue to the control loop."""

    sent: float


QueueItem: TypeAlias = remote_events.RemoteEvent | mode_events.Event | Beat
"""What the event queue carries: remote events, internal mode-machine events, beats."""


@dataclass
class DaemonState:
    """The mutable state the daemon owns (changed only on the event loop)."""

    library: RoadLibrary
    cases: TrainingCases
    controller: Controller | None = None
    history: FitnessHistory = field(default_factory=FitnessHistory)
    decision: Command | None = None
    outputs: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # the newest notice for a person (`tell`), and how many were told: one told twice is news twice
    notice: str = ""
    notice_seq: int = 0
    # the newest routine line (a controller swapped in): shown apart, never in a notice's place
    routine: str = ""
    decider: Decider | None = None
    # the camera settings the newest road sample was taken under (kept with the library)
    road_camera: CameraSettings | None = None
    # what the restore at start could not read back (training cases lost, and why), shown
    # on every page until the daemon restarts; "" when nothing was lost
    restore_warning: str = ""
    # how sure decisions are judged (roverd.core.confidence): the lineage's best few, who vote,
    # the cases' region values under the controller's regions, and the newest decision's
    voters: Voters | None = None
    familiar: Familiar | None = None
    confidence: Confidence | None = None

    def tell(self, text: str) -> None:
        """A notice for the person (what they did, and what became of it; a refusal, a
        failure): every page shows it at least 5 s, whatever comes after it."""
        self.notice = text
        self.notice_seq += 1


def translate(item: QueueItem) -> mode_events.Event | Beat:
    """A remote event (roverd.core.remote) as a mode-machine event; others pass through."""
    if isinstance(item, remote_events.Drive):
        return mode_events.DriveHeld(item.command)
    if isinstance(item, remote_events.Release):
        return mode_events.Released(item.reason, item.let_go)
    if isinstance(item, remote_events.Stop):
        return mode_events.StopPressed(item.client)
    if isinstance(item, remote_events.Reset):
        return mode_events.ResetPressed(item.client)
    if isinstance(item, remote_events.SetMode):
        return mode_events.ModeRequested(mode_events.Mode(item.mode))
    if isinstance(item, remote_events.Supervision):
        return mode_events.SupervisionChanged(item.watched, item.reason)
    if isinstance(item, remote_events.EditData):
        return mode_events.EditRequested(item.edit)
    if isinstance(item, remote_events.GoOn):
        return mode_events.GoOn(item.frame)
    return item


@dataclass
class Daemon:
    """The parts every loop shares; `spawn` starts a short task in the runtime's group."""

    config: RoverConfig
    devices: Devices
    state: DaemonState
    machine: modes.ModeMachine
    events: asyncio.Queue[QueueItem]
    log: EventLog
    clock: Clock
    spawn: Callable[[str, Coroutine[Any, Any, None]], None]
    beats: dict[str, float] = field(default_factory=dict)  # loop name -> the loop's time

    def beat(self, name: str) -> None:
        """`name` is alive now (the event loop's clock, as `healthy` compares)."""
        self.beats[name] = asyncio.get_running_loop().time()
