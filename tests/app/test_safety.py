"""Safety: camera stall, link loss, e-stop, release and a stalled loop each stop the motors."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import cast

import numpy as np
import pytest
from app_fakes import (
    FakeCamera,
    FakeLink,
    FakeRemote,
    Running,
    feeding,
    make_runtime,
    memory_log,
    small_config,
    wait_until,
)

from roverd.app.daemon.loops.motors import Motors
from roverd.app.daemon.loops.safety import LAG_WINDOW_S, SafetyLoop
from roverd.app.daemon.shared import Daemon
from roverd.core import mode_events as ev
from roverd.core import remote as rm
from roverd.core.commands import Command
from roverd.errors import LinkError

pytestmark = pytest.mark.timeout(30)
CONFIG = small_config()
# A held forward whose step fills the interval drives on without a stop between steps, so the
# first stop after a fault's cause is the fault's own.
UNBROKEN: dict[str, object] = {"step_s": CONFIG.drive.decision_interval_s}
STALL_CONFIG = small_config(camera={"stale_after_s": 0.3}, drive=UNBROKEN)  # the staleness under test
LINK_CONFIG = small_config(drive=UNBROKEN)
STALE = STALL_CONFIG.camera.stale_after_s
TICK = CONFIG.runtime.watchdog_interval_s
FORWARD = tuple(CONFIG.drive.forward)
PROBE_S = 0.002  # the lag probe's sleep
# Between a fault's cause and the stop: a timer's wake, the task's resume, the control loop's
# turn (and for the camera the watch's wake on the last frame), each late by at most one of
# the loop's worst late wakes plus the probe's own period.
HOPS = 4
WAIT_S = 10.0  # how long a test waits before it gives up (a hang, not the judged limit)


def drives(link: FakeLink) -> int:
    return sum(1 for c in link.calls if c[0] == "drive")


class LagProbe:
    """How late the event loop wakes a sleeper, at worst, while it runs: the loop's own lag on
    this machine now, which a promised limit is judged against."""

    def __init__(self) -> None:
        self.worst = 0.0

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            due = loop.time() + PROBE_S
            await asyncio.sleep(PROBE_S)
            self.worst = max(self.worst, loop.time() - due)

    def allowance(self) -> float:
        """What the loop's lag may add to a limit."""
        return HOPS * (self.worst + PROBE_S)


@contextlib.asynccontextmanager
async def probing() -> AsyncIterator[LagProbe]:
    probe = LagProbe()
    task = asyncio.create_task(probe.run())
    try:
        yield probe
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def first_stop_after(link: FakeLink, t: float) -> tuple[int, float]:
    """The index and time of the first stop at or after `t` (AssertionError if none)."""
    for i, (action, _left, _right, at) in enumerate(link.calls):
        if action == "stop" and at >= t:
            return i, at
    raise AssertionError(f"no stop after t = {t:.3f}: {[c[0] for c in link.calls]}")


async def test_camera_stall_stops_motors_within_the_staleness_and_blocks_until_frames_return(
    tmp_path: Path,
) -> None:
    camera, link, remote = FakeCamera(), FakeLink(), FakeRemote()
    runtime = make_runtime(tmp_path, STALL_CONFIG, camera, link, [remote])
    async with Running(runtime), feeding(camera):
        await wait_until(lambda: camera.latest() is not None, 2, "first frame")
        remote.send(rm.Drive(Command.FORWARD, "c1"))
        await wait_until(lambda: drives(link) >= 3, 3, "held forward drives steps")
        assert link.calls[0][1:3] == FORWARD
        assert "stop" not in [c[0] for c in link.calls]  # unbroken: no stop between the steps
        async with probing() as probe:  # the loop's lag from the stall to the stop
            camera.paused = True
            stalled_at = camera.pushed_at
            assert stalled_at is not None
            await wait_until(lambda: "camera" in runtime.machine.faults, WAIT_S, "camera fault")
            index, stopped_at = first_stop_after(link, stalled_at)
        # docs/daemon.md: a stale camera stops the motors within stale_after_s of the last frame
        late = stopped_at - stalled_at - STALE
        assert late <= probe.allowance(), (
            f"stopped {stopped_at - stalled_at:.3f} s after the last frame: {late:.3f} s over the "
            f"{STALE} s limit, more than the loop's lag allows ({probe.allowance():.3f} s; worst "
            f"late wake {probe.worst:.4f} s)"
        )
        await asyncio.sleep(3 * CONFIG.drive.decision_interval_s)
        assert "drive" not in [c[0] for c in link.calls[index:]]  # still held, but nothing drives
        fault_seen = stopped_at
        # the page is told in the next status it is sent (published on the loop's own schedule)
        await wait_until(lambda: remote.status["camera"]["stale"] is True  # type: ignore[index]
                         and "camera" in remote.status["faults"],  # type: ignore[operator]
                         2, "a status with the stale camera")
        camera.paused = False
        await wait_until(lambda: "camera" not in runtime.machine.faults, 2, "fault cleared")
        await wait_until(lambda: "drive" in link.after(fault_seen), 2, "held drive resumes")
    assert memory_log(runtime).events("camera_stale")[0]["detail"] == f"no frame for {STALE:g} s"


async def test_link_loss_stops_motors_within_a_watchdog_tick_and_rejects_drive(tmp_path: Path) -> None:
    camera, link, remote = FakeCamera(), FakeLink(), FakeRemote()
    runtime = make_runtime(tmp_path, LINK_CONFIG, camera, link, [remote])
    async with Running(runtime), feeding(camera):
        remote.send(rm.Drive(Command.FORWARD, "c1"))
        await wait_until(lambda: drives(link) >= 3, 3, "held forward drives steps")
        assert "stop" not in [c[0] for c in link.calls]  # unbroken: no stop between the steps
        async with probing() as probe:  # the loop's lag from the loss to the stop
            link.connected = False
            lost = asyncio.get_running_loop().time()
            await wait_until(lambda: "link" in runtime.machine.faults, WAIT_S, "link fault")
            _index, stopped_at = first_stop_after(link, lost)
        # docs/daemon.md: a link that is down stops the motors within runtime.watchdog_interval_s
        late = stopped_at - lost - TICK
        assert late <= probe.allowance(), (
            f"stopped {stopped_at - lost:.3f} s after the link went down: {late:.3f} s over the "
            f"{TICK} s limit, more than the loop's lag allows ({probe.allowance():.3f} s; worst "
            f"late wake {probe.worst:.4f} s)"
        )
        remote.send(rm.Drive(Command.RIGHT, "c1"))
        await wait_until(lambda: bool(memory_log(runtime).events("rejected")), 2, "drive rejected")
        assert "link" in memory_log(runtime).events("rejected")[-1]["reason"]
        # nothing drove once the loss was seen (a step begun in the moment of the loss, before the
        # watchdog's tick could see it, is a loaded machine's; the stop follows it within the tick)
        assert "drive" not in link.after(stopped_at)
        # the page is told in the next status it is sent (published on the loop's own schedule)
        down = {"connected": False, "detail": "unplugged"}
        await wait_until(lambda: remote.status.get("link") == down, 2, "a status with the link down")
        link.connected = True
        await wait_until(lambda: "link" not in runtime.machine.faults, 2, "link back")


async def test_estop_latches_and_only_reset_clears_it(tmp_path: Path) -> None:
    camera, link, remote = FakeCamera(), FakeLink(), FakeRemote()
    runtime = make_runtime(tmp_path, CONFIG, camera, link, [remote])
    async with Running(runtime), feeding(camera):
        remote.send(rm.Drive(Command.FORWARD, "c1"))
        await wait_until(lambda: drives(link) >= 1, 3, "drive")
        pressed = asyncio.get_running_loop().time()
        remote.send(rm.Stop("c2"))
        await wait_until(lambda: runtime.machine.estop, 1.0, "e-stop latched")
        assert link.after(pressed)[:2] == ["estop", "stop"]
        remote.send(rm.Drive(Command.FORWARD, "c1"))
        remote.send(rm.SetMode("training", "c1"))
        await asyncio.sleep(0.3)
        assert "drive" not in link.after(pressed)
        assert runtime.machine.mode.value == "estop"
        await wait_until(lambda: remote.status["estop"] is True, 2, "a status with the e-stop")
        remote.send(rm.Reset("c1"))
        await wait_until(lambda: not runtime.machine.estop, 1.0, "reset")
        assert runtime.machine.mode.value == "idle"


async def test_release_in_manual_mode_stops_at_once(tmp_path: Path) -> None:
    camera, link, remote = FakeCamera(), FakeLink(), FakeRemote()
    runtime = make_runtime(tmp_path, CONFIG, camera, link, [remote])
    async with Running(runtime), feeding(camera):
        remote.send(rm.Drive(Command.FORWARD, "c1"))
        await wait_until(lambda: drives(link) >= 1, 3, "drive")
        released = asyncio.get_running_loop().time()
        remote.send(rm.Release("driver disconnected"))
        await wait_until(lambda: "stop" in link.after(released), 1.0, "stop on release")
        await asyncio.sleep(0.3)
        assert "drive" not in link.after(released)


async def test_stalled_event_loop_is_a_watchdog_miss_that_stops_motors(tmp_path: Path) -> None:
    camera, link, remote = FakeCamera(), FakeLink(), FakeRemote()
    config = small_config(camera={"stale_after_s": 5.0}, runtime={"loop_lag_limit_s": 0.25})
    runtime = make_runtime(tmp_path, config, camera, link, [remote])
    async with Running(runtime), feeding(camera):
        remote.send(rm.Drive(Command.FORWARD, "c1"))
        await wait_until(lambda: drives(link) >= 1, 3, "drive")
        stalled = asyncio.get_running_loop().time()
        time.sleep(0.6)  # a blocking call on the loop: exactly what the watchdog is for
        await wait_until(lambda: bool(memory_log(runtime).events("watchdog_miss")), 1.0, "watchdog")
        assert "stop" in link.after(stalled)
        await wait_until(lambda: "watchdog" not in runtime.machine.faults, 1.0, "recovered")


async def test_clean_stop_writes_stop_last_and_exits_zero(tmp_path: Path) -> None:
    camera, link, remote = FakeCamera(), FakeLink(), FakeRemote()
    runtime = make_runtime(tmp_path, CONFIG, camera, link, [remote])
    running = Running(runtime)
    async with running, feeding(camera):
        remote.send(rm.Drive(Command.FORWARD, "c1"))
        await wait_until(lambda: drives(link) >= 2, 3, "driving")
        code = await running.stop()
    assert code == 0
    assert link.last() == "stop" and not link.running
    assert memory_log(runtime).events("stopped")[0]["code"] == "0"


class _BrokenController:
    """A controller whose decision raises something no one planned for."""

    fitness = 0.5
    boxes = np.zeros((0, 4), np.int32)

    def outputs(self, image: object) -> object:
        raise RuntimeError("OpenCV(5.0) error: unexpected frame layout")


async def test_a_decision_that_raises_skips_the_drive_and_the_daemon_goes_on(tmp_path: Path) -> None:
    camera, link, remote = FakeCamera(), FakeLink(), FakeRemote()
    runtime = make_runtime(tmp_path, CONFIG, camera, link, [remote])
    runtime.state.controller = _BrokenController()  # type: ignore[assignment]
    async with Running(runtime), feeding(camera):
        await wait_until(lambda: camera.latest() is not None, 2, "first frame")
        runtime.events.put_nowait(ev.ControllerChanged(True))
        remote.send(rm.SetMode("autonomous", "c1"))
        await wait_until(
            lambda: len(memory_log(runtime).events("decision_failed")) >= 2, 5, "decisions failing"
        )
        assert "RuntimeError: OpenCV(5.0) error" in memory_log(runtime).events("decision_failed")[0]["reason"]
        assert drives(link) == 0
        remote.send(rm.SetMode("idle", "c1"))
        await wait_until(lambda: runtime.machine.mode.value == "idle", 2, "still answering")


class _UnpluggedEstopLink(FakeLink):
    """A link whose out-of-band stop cannot be sent."""

    def emergency_stop(self) -> None:
        self._record("estop_attempt")
        raise LinkError("fake serial: e-stop not sent, the link is down")


async def test_a_failed_estop_is_a_link_fault_never_reported_as_done(tmp_path: Path) -> None:
    camera, link, remote = FakeCamera(), _UnpluggedEstopLink(), FakeRemote()
    runtime = make_runtime(tmp_path, CONFIG, camera, link, [remote])
    async with Running(runtime), feeding(camera):
        remote.send(rm.Stop("c1"))
        await wait_until(lambda: bool(memory_log(runtime).events("estop_failed")), 2.0, "estop_failed")
        failed = memory_log(runtime).events("estop_failed")[0]
        assert "e-stop not sent" in failed["error"] and failed["reason"] == "stop from c1"
        assert not [e for e in memory_log(runtime).events("motor") if e.get("action") == "estop"]
        assert ("estop_failed", 0, 0) in runtime.motors.log and ("estop", 0, 0) not in runtime.motors.log
        await wait_until(lambda: "link" in runtime.machine.faults, 2.0, "link fault")
        assert "e-stop failed" in runtime.machine.faults["link"]
        assert runtime.machine.estop  # the latch holds all the same
        assert runtime.emergency("by hand") is False


async def test_the_status_reports_the_loops_own_lag(tmp_path: Path) -> None:
    camera, link, remote = FakeCamera(), FakeLink(), FakeRemote()
    runtime = make_runtime(tmp_path, CONFIG, camera, link, [remote])
    async with Running(runtime), feeding(camera):

        def lag() -> dict[str, float]:
            value = remote.status.get("loop_lag_ms", {})
            return value if isinstance(value, dict) else {}

        await wait_until(lambda: lag().get("samples", 0) >= 3, 3, "lag samples")
        time.sleep(0.2)  # stall the loop on purpose
        await wait_until(lambda: lag().get("max", 0) >= 150, 3, "the stall in the status")
        assert lag()["p99"] <= lag()["max"]


async def test_the_lag_figures_cover_only_their_window() -> None:
    """Samples older than the window are not read (the status reads the newest ones only)."""
    safety = SafetyLoop(cast(Daemon, None), cast(Motors, None))
    now = asyncio.get_running_loop().time()
    safety.lags.extend([(now - 3 * LAG_WINDOW_S, 0.5), (now - 2 * LAG_WINDOW_S, 0.4)])
    safety.lags.extend([(now - LAG_WINDOW_S / 2, 0.010), (now, 0.020)])
    assert safety.loop_lag_ms() == {"p99": 20.0, "max": 20.0, "samples": 2.0}
    safety.lags.clear()
    assert safety.loop_lag_ms()["samples"] == 0.0
