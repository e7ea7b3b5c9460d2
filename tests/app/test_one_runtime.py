"""One runtime: the same scripted presses on the `Runtime` of `roverd run --sim` store the same
road samples and cases under the virtual clock (what `roverd sim` runs) and on the wall clock
(a standard asyncio loop, as `roverd run --sim` does)."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from roverd.app.cli.run_cmd import build_devices
from roverd.app.config import RoverConfig, parse_config
from roverd.app.daemon.runtime import Runtime
from roverd.app.lab.virtual_time import VirtualTimeLoop, run
from roverd.app.learning.evolution_worker import InlineExecutor
from roverd.app.logs import MemoryLog
from roverd.app.state.persistence import StateStore
from roverd.core.remote import (
    ClientMessage,
    DriveMessage,
    ModeMessage,
    PingMessage,
    ReleaseMessage,
    ServerMessage,
)
from roverd.ports import LoopClock, RemoteHub
from roverd.sim.devices import SimBody

REPEAT_S = 0.1  # the page repeats a held button every 100 ms
PING_S = 0.25  # and pings every 250 ms
# Presses: (mode or command, seconds held). A hold of k decision intervals plus a quarter
# gives k + 1 steps with 0.25 s to spare either way, so the wall clock's jitter on a loaded
# machine does not change the count.
Script = tuple[tuple[str, float] | tuple[str, float, float], ...]
SCRIPT: Script = (
    ("train_vision", 0.0), ("F", 1.25), ("L", 0.25), ("F", 0.75),
    ("training", 0.0), ("F", 0.75), ("L", 0.75), ("R", 0.25), ("F", 1.25), ("R", 0.75), ("L", 0.25),
    ("idle", 0.0),
)
GAP_S = 0.6  # between two presses (the step under way ends; the next starts afresh), unless
# a press names its own gap as a third value

pytestmark = pytest.mark.timeout(120)


@dataclass
class Stored:
    """What the runtime stored: road samples, and the cases' commands and kinds in order."""

    road: int
    cases: list[tuple[int, str]]
    drives: list[tuple[int, int]]
    errors: list[ServerMessage]
    runtime: Runtime


class Phone:
    """A phone page in-process: claims the wheel, pings, plays a script through the hub."""

    release = ReleaseMessage(up=True)  # what the page sends when the finger lifts

    def __init__(self, script: Script = SCRIPT) -> None:
        self.script = script
        self.replies: list[ServerMessage] = []
        self.done = asyncio.Event()

    async def run(self, hub: RemoteHub) -> None:
        hub.connect("phone", self.replies.append, claim=True)

        def send(message: ClientMessage) -> None:
            hub.receive("phone", message)

        async def ping() -> None:
            i = 0
            while True:
                i += 1
                send(PingMessage(id=i))
                await asyncio.sleep(PING_S)

        pinger = asyncio.create_task(ping())
        try:
            await asyncio.sleep(0.5)
            for what, seconds, *gap in self.script:
                if what in ("train_vision", "training", "idle"):
                    send(ModeMessage(mode=what))
                    await asyncio.sleep(GAP_S)
                    continue
                repeats = max(1, math.ceil(seconds / REPEAT_S - 1e-9))
                for i in range(repeats):
                    send(DriveMessage(command=what))
                    await asyncio.sleep(min(REPEAT_S, seconds - i * REPEAT_S))
                send(self.release)
                await asyncio.sleep(gap[0] if gap else GAP_S)
            await asyncio.sleep(1.0)  # the last cases are stored beside the control loop
            self.done.set()
            await asyncio.Event().wait()
        finally:
            pinger.cancel()

    def publish_status(self, status: dict[str, object]) -> None:
        """The phone shows it; nothing to check."""

    def publish_frame(self, jpeg: bytes, camera: int = -1) -> None:
        """No video was asked for."""


def phone_runtime(config: RoverConfig, directory: Path, phone: Phone) -> tuple[Runtime, SimBody | None]:
    """The daemon's Runtime with the devices `roverd run --sim` builds and `phone` its one
    remote, restored from `directory` (evolution inline, the loop's clock); and the simulated body."""
    log = MemoryLog()
    devices, body = build_devices(config, log)
    devices.remotes = [phone]
    runtime = Runtime(config, devices, StateStore(directory, log), log=log,
                      executor_factory=InlineExecutor, clock=LoopClock())
    runtime.restore()
    return runtime, body


async def run_until_done(runtime: Runtime, phone: Phone) -> None:
    """Run the daemon's runtime until the phone's script is done (60 s of its clock at most), then stop it."""
    task = asyncio.create_task(runtime.run())
    try:
        async with asyncio.timeout(60.0):
            await phone.done.wait()
    finally:
        runtime.request_stop("end of the script")
        with contextlib.suppress(asyncio.CancelledError):
            await task


def config_of() -> RoverConfig:
    # `roverd run --sim`: the simulated camera and link; the shipped defaults otherwise, but
    # for a press lag of two quarters of an interval, so the script's releases (a quarter
    # interval after a step began) keep their 0.25 s to spare either way on the wall clock
    return parse_config({"camera": {"source": "sim"}, "link": {"kind": "sim"},
                         "learning": {"press_lag_s": 0.5}}, "<one runtime test>")


def story(directory: Path, config: RoverConfig | None = None,
          script: Script = SCRIPT) -> Coroutine[Any, Any, Stored]:
    phone = Phone(script)
    runtime, _body = phone_runtime(config or config_of(), directory, phone)

    async def main() -> Stored:
        await run_until_done(runtime, phone)
        cases = runtime.state.cases
        return Stored(
            road=len(runtime.state.library),
            cases=[(int(label), source) for label, source in zip(cases.labels, cases.sources, strict=True)],
            drives=[(left, right) for action, left, right in runtime.motors.log if action == "drive"],
            errors=[reply for reply in phone.replies if reply.type == "error"],
            runtime=runtime,
        )

    return main()


def test_the_same_presses_store_the_same_cases_under_virtual_and_wall_time(tmp_path: Path) -> None:
    virtual = run(story(tmp_path / "virtual"), VirtualTimeLoop())
    wall = asyncio.run(story(tmp_path / "wall"))

    assert virtual.errors == [] and wall.errors == []
    # Train Vision: 3 + 1 + 2 steps sample the road. Training: 2 + 2 + 1 + 3 + 2 + 1 steps,
    # and a release drops the step its hold repeated a quarter interval before (press lag)
    assert virtual.road == 6
    assert [label for label, _kind in virtual.cases] == [0, 1, 2, 0, 0, 2, 1]
    assert {kind for _label, kind in virtual.cases} == {"demonstration"}
    assert len(virtual.drives) == 6 + 11
    # the wall clock: the same samples, the same cases in the same order, the same drives
    assert wall.road == virtual.road
    assert wall.cases == virtual.cases
    assert wall.drives == virtual.drives
