"""Fakes injected through the ports: camera, motor link, remote, and a board behind a byte stream."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from waiting import wait_until as wait_until  # re-exported for the app tests

from roverd.app.config import RoverConfig, parse_config
from roverd.core.remote import RemoteEvent
from roverd.errors import LinkError
from roverd.ports import (
    Camera,
    CameraSettings,
    Frame,
    FrameSlot,
    LinkHealth,
    MotorLink,
    RemoteChannel,
    RemoteHub,
)

if TYPE_CHECKING:
    from roverd.app.daemon.runtime import Runtime
    from roverd.app.logs import MemoryLog
    from roverd.app.state.paired_boxes import PairedBoxes


def small_config(**sections: dict[str, object]) -> RoverConfig:
    """Fast settings for tests: short steps, a tiny evolution. The safety limits (camera
    staleness, loop lag) are bounds a loaded machine cannot hit by accident; the tests of
    those faults set tight ones themselves."""
    data: dict[str, dict[str, object]] = {
        "drive": {"step_s": 0.05, "turn_step_s": 0.03, "decision_interval_s": 0.08},
        "camera": {"stale_after_s": 2.0, "fps": 20.0},
        "runtime": {
            "grace_s": 3.0,
            "watchdog_interval_s": 0.05,
            "loop_lag_limit_s": 1.0,
            "status_interval_s": 0.05,
            "save_delay_s": 0.05,
        },
        "evolution": {
            "regions": "fixed3",
            "population": 16,
            "generations": 40,
            "chunk_generations": 5,
            "seed": 3,
        },
        "remote": {"frame_rate": 5.0},
        # the rover asks for help only where a test says so (tests/app/test_asking_daemon.py)
        "learning": {"ask_for_help": False},
    }
    for name, values in sections.items():
        data.setdefault(name, {}).update(values)
    return parse_config(data, "<test>")


def road_image(rng: np.random.Generator, shift: int = 0) -> np.ndarray:
    """A 640 x 480 synthetic view: a blue road band on a grey floor."""
    image = rng.integers(90, 140, size=(480, 640, 3), dtype=np.uint8)
    centre = 320 + shift
    image[200:, max(0, centre - 120) : min(640, centre + 120)] = (200, 150, 60)
    return image


class StepClock:
    """Time that moves only when the test says so (a `sleep` moves it at once)."""

    def __init__(self) -> None:
        self.t = 100.0

    def now(self) -> float:
        return self.t

    async def sleep(self, seconds: float) -> None:
        self.t += max(0.0, seconds)


class FakeCamera:
    """A Camera whose frames come from `push` (or from `run_auto`, a frame every `period`)."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self._slot = FrameSlot("fake camera")
        self._seq = -1
        self.started = False
        self.paused = False
        self.pushed_at: float | None = None
        self.settings: CameraSettings | None = None  # what the camera reports (a test sets it)
        self.held: CameraSettings | None = None
        self.holds: list[CameraSettings | None] = []  # every hold_colours, in order

    async def start(self) -> None:
        self.started = True
        self._slot.open()

    async def close(self) -> None:
        self.started = False
        self._slot.close("not started")

    def push(self, image: np.ndarray | None = None, t: float | None = None) -> Frame:
        """A new frame, captured now (or at `t`, on time.monotonic's clock)."""
        self._seq += 1
        taken = time.monotonic() if t is None else t
        frame = Frame(image if image is not None else road_image(self.rng), taken, self._seq)
        self.pushed_at = asyncio.get_running_loop().time()
        self._slot.publish(frame)
        return frame

    async def run_auto(self, period: float = 0.03) -> None:
        while True:
            if not self.paused:
                self.push()
            await asyncio.sleep(period)

    def latest(self) -> Frame | None:
        return self._slot.latest()

    async def next_frame(self, after_seq: int) -> Frame:
        return await self._slot.next_frame(after_seq)

    @property
    def fps(self) -> float:
        return 0.0 if self.paused else 30.0

    def colour_settings(self) -> CameraSettings | None:
        """`settings`, or while held the values held (as a real camera reports them)."""
        return replace(self.held, held=True) if self.held is not None else self.settings

    def hold_colours(self, settings: CameraSettings | None) -> None:
        self.held = settings
        self.holds.append(settings)


class FakeLink:
    """A MotorLink that records every call with the loop time; `connected` is settable."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, int, int, float]] = []
        self.connected = True
        self.running = False

    def _record(self, action: str, left: int = 0, right: int = 0) -> None:
        self.calls.append((action, left, right, asyncio.get_running_loop().time()))

    async def run(self) -> None:
        self.running = True
        try:
            await asyncio.Event().wait()
        finally:
            self.running = False
            self._record("stop")

    async def drive(self, left: int, right: int) -> None:
        self._record("drive", left, right)

    async def stop(self) -> None:
        self._record("stop")

    def emergency_stop(self) -> None:
        self._record("estop")

    @property
    def health(self) -> LinkHealth:
        return LinkHealth(self.connected, "fake 1.0", 0.0, "fake link" if self.connected else "unplugged")

    def last(self) -> str | None:
        return self.calls[-1][0] if self.calls else None

    def after(self, t: float) -> list[str]:
        return [c[0] for c in self.calls if c[3] >= t]


class FakeRemote:
    """A remote that puts the events given to `send` on the runtime's queue and records status."""

    def __init__(self) -> None:
        self.statuses: list[dict[str, object]] = []
        self.frames = 0
        self.queue: asyncio.Queue[RemoteEvent] | None = None
        self.ready = asyncio.Event()

    async def run(self, hub: RemoteHub) -> None:
        from roverd.app.daemon.remote_hub import RemoteHub as Hub

        assert isinstance(hub, Hub)
        self.queue = hub.events  # events as if they had passed the hub's policy
        # A person watches through this remote while it runs (Autonomous needs one).
        hub.connect("fake", lambda _message: None, keepalive=False)
        self.ready.set()
        await asyncio.Event().wait()

    def publish_status(self, status: dict[str, object]) -> None:
        self.statuses.append(status)

    def publish_frame(self, jpeg: bytes, camera: int = -1) -> None:
        assert jpeg[:2] == b"\xff\xd8"
        self.frames += 1

    def send(self, event: object) -> None:
        assert self.queue is not None, "remote not running yet"
        self.queue.put_nowait(event)  # type: ignore[arg-type]

    @property
    def status(self) -> dict[str, object]:
        return self.statuses[-1]


class FakeBoard:
    """A ByteStream playing the motor firmware: answers lines, records every byte written.

    `on_drive(left, right)` and `on_stop()` let it move a simulated chassis.
    """

    def __init__(
        self,
        on_drive: Callable[[int, int], None] | None = None,
        on_stop: Callable[[], None] | None = None,
    ) -> None:
        self.written = bytearray()
        self._replies: asyncio.Queue[bytes] = asyncio.Queue()
        self._buffer = b""
        self.on_drive = on_drive
        self.on_stop = on_stop
        self.closed = False

    async def read(self) -> bytes:
        data = await self._replies.get()
        if not data:
            raise LinkError("fake board: unplugged")
        return data

    async def write(self, data: bytes) -> None:
        if self.closed:
            raise LinkError("fake board: closed")
        self._take(data)

    def write_urgent(self, data: bytes) -> None:
        if not self.closed:
            self._take(data)

    def _take(self, data: bytes) -> None:
        self.written += data
        if b"!" in data:
            if self.on_stop:
                self.on_stop()
            self._replies.put_nowait(b"estop\n")
            data = data.replace(b"!", b"")
        self._buffer += data
        while b"\n" in self._buffer:
            line, self._buffer = self._buffer.split(b"\n", 1)
            text = line.decode().strip()
            if not text:
                continue
            if text == "?":
                self._replies.put_nowait(b"roverd-motor 1.0.0\n")
            elif text == "S":
                if self.on_stop:
                    self.on_stop()
                self._replies.put_nowait(b"ok\n")
            elif text.startswith("D"):
                left, right = (int(v) for v in text[1:].split(","))
                if self.on_drive:
                    self.on_drive(left, right)
                self._replies.put_nowait(b"ok\n")
            else:
                self._replies.put_nowait(b"err unknown\n")

    def unplug(self) -> None:
        self._replies.put_nowait(b"")

    async def close(self) -> None:
        self.closed = True

    def lines(self) -> list[str]:
        return [line for line in self.written.replace(b"!", b"!\n").decode().split("\n") if line]


def memory_log(runtime: Runtime) -> MemoryLog:
    """The MemoryLog `make_runtime` gave the runtime (so tests can read its events)."""
    from roverd.app.logs import MemoryLog

    assert isinstance(runtime.log, MemoryLog)
    return runtime.log


def make_runtime(
    tmp_path: Path,
    config: RoverConfig | None = None,
    camera: Camera | None = None,
    link: MotorLink | None = None,
    remotes: Sequence[RemoteChannel] | None = None,
    boxes: PairedBoxes | None = None,
    **kw: Any,
) -> Runtime:
    """A Runtime on fakes with its state in `tmp_path` (and `boxes`: the paired BLE boxes)."""
    from roverd.adapters.web_remote import encode_jpeg
    from roverd.app.daemon.runtime import Runtime
    from roverd.app.daemon.shared import Devices
    from roverd.app.logs import MemoryLog
    from roverd.app.state.persistence import StateStore

    log = kw.pop("log", None) or MemoryLog()
    devices = Devices(
        camera=camera or FakeCamera(),
        link=link or FakeLink(),
        remotes=remotes if remotes is not None else [FakeRemote()],
        encode_video=encode_jpeg,
        boxes=boxes,
    )
    runtime = Runtime(config or small_config(), devices, StateStore(tmp_path, log), log=log, **kw)
    runtime.restore()
    return runtime


@contextlib.asynccontextmanager
async def feeding(camera: FakeCamera, period: float = 0.02) -> AsyncIterator[None]:
    """Push a frame every `period` while the block runs; the feeder ends with it, pass or fail."""
    feeder = asyncio.create_task(camera.run_auto(period))
    try:
        yield
    finally:
        feeder.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await feeder


class Running:
    """`async with Running(runtime)`: run it in the background, stop it (bounded) on exit."""

    def __init__(self, runtime) -> None:  # type: ignore[no-untyped-def]
        self.runtime = runtime
        self.code: int | None = None
        self._task: asyncio.Task[int] | None = None

    async def __aenter__(self):  # type: ignore[no-untyped-def]
        self._task = asyncio.create_task(self.runtime.run())
        await wait_until(self.runtime.ready.is_set, 5.0, "runtime ready")
        for remote in self.runtime.devices.remotes:
            await asyncio.wait_for(remote.ready.wait(), 5.0)
        return self.runtime

    async def stop(self) -> int:
        assert self._task is not None
        self.runtime.request_stop("test end")
        self.code = await asyncio.wait_for(self._task, 15.0)
        return self.code

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None and not self._task.done():
            await self.stop()
