"""The notice a mode change leaves on the page reads as a person would say it; the log line
keeps the machine's words."""

from __future__ import annotations

from pathlib import Path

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

from roverd.app.daemon.runtime import Runtime
from roverd.core import remote as rm
from roverd.core.commands import Command
from roverd.core.mode_events import Mode

pytestmark = pytest.mark.timeout(30)


async def served(runtime: Runtime, *events: rm.RemoteEvent) -> str:
    for event in events:
        await runtime.control.serve(event)
    return runtime.state.notice


def last_mode_line(runtime: Runtime) -> dict[str, str]:
    return memory_log(runtime).events("mode")[-1]


async def test_a_mode_chosen_says_what_to_do_in_it(tmp_path: Path) -> None:
    runtime = make_runtime(tmp_path)
    assert await served(runtime, rm.SetMode("train_vision", "web-1")) == (
        "Train Vision: drive over the road to sample it")
    assert last_mode_line(runtime)["reason"] == "operator"  # the log as before
    assert await served(runtime, rm.SetMode("training", "web-1")) == (
        "Training: drive along the road as the rover should; every step is a lesson")
    assert await served(runtime, rm.SetMode("idle", "web-1")) == "Idle: drive by hand; nothing is recorded"


async def test_stop_and_reset_say_who(tmp_path: Path) -> None:
    runtime = make_runtime(tmp_path)
    assert await served(runtime, rm.Stop("web-7")) == (
        "STOP pressed by web-7: the rover is stopped; press Reset when it is safe")
    assert last_mode_line(runtime)["reason"] == "stop from web-7"
    assert await served(runtime, rm.Reset("web-7")) == (
        "STOP released by web-7: Idle now; choose a mode to go on")
    assert last_mode_line(runtime)["reason"] == "reset from web-7"


async def test_autonomous_says_how_to_correct_and_why_it_stopped(tmp_path: Path) -> None:
    runtime = make_runtime(tmp_path)
    runtime.machine.has_controller = True
    await served(runtime, rm.Supervision(True, "web-1 connected"))
    assert await served(runtime, rm.SetMode("autonomous", "web-1")) == (
        "Autonomous: the rover drives itself; hold a direction to correct it")
    assert await served(runtime, rm.Supervision(False, "web-1 left")) == (
        "Autonomous stopped: nobody is watching (web-1 left); choose Auto again to go on")
    assert last_mode_line(runtime)["reason"] == "autonomy stopped, nobody watching: web-1 left"


async def test_without_coaching_a_press_takes_over(tmp_path: Path) -> None:
    runtime = make_runtime(tmp_path)
    runtime.machine.coaching = False  # the thesis: a press in Autonomous takes over
    runtime.machine.has_controller = True
    await served(runtime, rm.Supervision(True, "web-1 connected"))
    assert await served(runtime, rm.SetMode("autonomous", "web-1")) == (
        "Autonomous: the rover drives itself; press a direction to take over")
    assert await served(runtime, rm.Drive(Command.LEFT, "web-1")) == (
        "Idle: you took over from Autonomous and drive by hand")
    assert last_mode_line(runtime)["reason"] == "manual takeover"


async def test_train_vision_says_when_the_road_library_is_full(tmp_path: Path) -> None:
    """Once the library holds all it can, "drive over the road" is no longer what to do: the
    notice says so when it fills, and when Train Vision is chosen with it full."""
    camera, remote = FakeCamera(), FakeRemote()
    runtime = make_runtime(tmp_path, small_config(vision={"capacity": 3}), camera, FakeLink(), [remote])
    full = ("Train Vision: the road library is full (3 of 3); more driving replaces its oldest "
            "samples. Choose Training next")
    async with Running(runtime), feeding(camera):
        remote.send(rm.SetMode("train_vision", "web-1"))
        await wait_until(lambda: runtime.machine.mode is Mode.TRAIN_VISION, 2, "train vision")
        assert runtime.state.notice == "Train Vision: drive over the road to sample it"
        remote.send(rm.Drive(Command.FORWARD, "web-1"))
        try:
            await wait_until(lambda: len(runtime.state.library) == 3, 10, "a full library")
        finally:
            remote.send(rm.Release("released"))
        await wait_until(lambda: runtime.state.notice == full, 5, "the notice that it is full")
        told = runtime.state.notice_seq
        remote.send(rm.SetMode("idle", "web-1"))
        remote.send(rm.SetMode("train_vision", "web-1"))
        await wait_until(lambda: runtime.state.notice_seq >= told + 2, 5, "two mode notices")
        assert runtime.state.notice == full
