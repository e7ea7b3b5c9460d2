"""Simulated camera and motor link: the Protocols, the 500 ms watchdog, newest-frame-only camera."""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace

import numpy as np
import pytest

from roverd.app.config import SimConfig
from roverd.errors import CameraError, InputError
from roverd.ports import Camera, CameraSettings, MotorLink
from roverd.sim.devices import ScaledClock, SimBody, SimCamera, SimMotorLink, sim_devices
from roverd.sim.render import Renderer
from roverd.sim.rover import RoverParams, SimRover
from roverd.sim.track import Pose, builtin_track
from roverd.sim.world import World

EXACT = RoverParams(slip_distance=0.0, slip_heading=0.0, slip_turn=0.0)
FAST = SimConfig(raster_m_per_px=0.01, floor_margin_m=1.0)


class ManualClock:
    """Time that moves only when the test says so."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    async def sleep(self, seconds: float) -> None:
        self.t += max(0.0, seconds)
        await asyncio.sleep(0)


def body_at_origin(clock: ManualClock) -> SimBody:
    return SimBody(SimRover(Pose(0.0, 0.0, 0.0), EXACT, np.random.default_rng(0)), clock)


def test_wheels_integrate_over_clock_time() -> None:
    clock = ManualClock()
    body = body_at_origin(clock)
    body.command(255, 255)
    clock.t = 0.3
    assert body.advance().x == pytest.approx(0.25 * 0.3)
    body.command(-255, 255)  # spin on the spot
    clock.t = 0.4
    pose = body.advance()
    assert pose.x == pytest.approx(0.075)
    assert pose.heading == pytest.approx(0.1 * 0.5 / EXACT.effective_gauge)


def test_watchdog_stops_500_ms_after_the_last_command() -> None:
    clock = ManualClock()
    body = body_at_origin(clock)
    body.command(255, 255)
    clock.t = 2.0
    assert body.advance().x == pytest.approx(0.25 * 0.5)
    assert body.wheels == (0.0, 0.0)
    assert body.watchdog_stops == 1
    assert body.rover.speed == 0.0


def test_refreshed_commands_keep_driving() -> None:
    clock = ManualClock()
    body = body_at_origin(clock)
    for i in range(5):
        clock.t = 0.4 * i
        body.command(255, 255)
    clock.t = 2.0
    assert body.advance().x == pytest.approx(0.25 * 2.0)
    assert body.watchdog_stops == 0


async def test_motor_link_protocol_validation_and_stop_on_exit() -> None:
    clock = ManualClock()
    body = body_at_origin(clock)
    link = SimMotorLink(body, tick_s=0.05)
    assert isinstance(link, MotorLink)
    with pytest.raises(InputError, match="left wheel speed"):
        await link.drive(300, 0)
    with pytest.raises(InputError, match="right wheel speed"):
        await link.drive(0, 1.5)  # type: ignore[arg-type]
    task = asyncio.create_task(link.run())
    await asyncio.sleep(0)
    assert link.health.connected and link.health.firmware == "roverd-motor sim"
    await link.drive(100, 100)
    for _ in range(4):
        await asyncio.sleep(0)
    assert body.wheels == (100.0, 100.0)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert body.wheels == (0.0, 0.0)
    assert not link.health.connected
    await link.drive(50, 50)
    link.emergency_stop()
    assert body.wheels == (0.0, 0.0)


async def test_motor_link_watchdog_in_its_run_loop() -> None:
    clock = ManualClock()
    body = body_at_origin(clock)
    link = SimMotorLink(body, tick_s=0.05)
    task = asyncio.create_task(link.run())
    await link.drive(255, 255)
    while clock.now() < 1.0:
        await asyncio.sleep(0)
    assert body.wheels == (0.0, 0.0)
    assert body.rover.pose.x == pytest.approx(0.125, abs=1e-9)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task


@pytest.fixture(scope="module")
def small_world() -> World:
    return World(builtin_track("training"), FAST, seed=1)


async def test_camera_keeps_the_newest_frame(small_world: World) -> None:
    clock = ScaledClock(rate=4.0)
    track = small_world.track
    rover = SimRover(track.pose_on_stretch(1), EXACT, np.random.default_rng(0))
    body = SimBody(rover, clock)
    camera = SimCamera(body, Renderer(small_world, FAST), fps=10.0, rng=np.random.default_rng(1))
    assert isinstance(camera, Camera)
    assert camera.fps == 10.0
    with pytest.raises(CameraError, match="start"):
        await camera.next_frame(-1)
    await camera.start()
    try:
        first = await asyncio.wait_for(camera.next_frame(-1), 5)
        assert first.image.shape == (480, 640, 3)
        second = await asyncio.wait_for(camera.next_frame(first.seq), 5)
        assert second.seq > first.seq and second.t > first.t
        newest = second
        while newest.seq < second.seq + 3:  # frames keep coming, each newer than the last
            newer = await asyncio.wait_for(camera.next_frame(newest.seq), 5)
            assert newer.seq > newest.seq and newer.t > newest.t
            newest = newer
        latest = camera.latest()
        assert latest is not None and latest.seq >= newest.seq
        assert (await camera.next_frame(latest.seq - 5)).seq >= latest.seq  # newest only, no backlog
    finally:
        await camera.close()
    with pytest.raises(CameraError):
        await camera.next_frame(10**9)


async def test_camera_sees_the_rover_move(small_world: World) -> None:
    clock = ManualClock()
    track = small_world.track
    rover = SimRover(track.pose_on_stretch(1, fraction=0.2), EXACT, np.random.default_rng(0))
    body = SimBody(rover, clock)
    camera = SimCamera(body, Renderer(small_world, FAST), fps=5.0, rng=np.random.default_rng(1))
    before = camera.capture()
    body.command(255, 255)
    clock.t = 0.4
    after = camera.capture()
    assert rover.pose.x == pytest.approx(track.pose_on_stretch(1, fraction=0.2).x + 0.1)
    assert after.seq == before.seq + 1 and after.t == pytest.approx(0.4)
    assert not np.array_equal(before.image, after.image)


def test_sim_devices_factory() -> None:
    camera, link, body = sim_devices(FAST, ScaledClock(), fps=15.0)
    assert camera.body is body and link.body is body
    start = builtin_track("training").pose_on_stretch(1, 1, 0.2)
    assert body.rover.pose == start
    assert math.isclose(camera.fps, 15.0)


def test_scaled_clock_rejects_bad_rate() -> None:
    with pytest.raises(InputError, match="rate"):
        ScaledClock(0.0)


async def test_put_back_returns_the_rover_to_the_start_of_a_loop_and_the_camera_settles() -> None:
    clock = ManualClock()
    loop = builtin_track("testing")
    camera, link, body = sim_devices(FAST, clock, fps=10.0, track=loop)
    start = loop.pose_on_stretch(1, 1, 0.2)
    assert body.start == start == body.rover.pose
    camera.capture()
    await link.drive(200, 120)
    clock.t = 0.4
    moved = body.advance()
    assert math.hypot(moved.x - start.x, moved.y - start.y) > 0.05
    assert body.put_back() == start
    assert body.wheels == (0.0, 0.0) and body.rover.speed == 0.0
    clock.t = 0.8  # no command since: the rover stays where it was put
    assert body.advance() == start
    # the next frame is rendered by a camera settling afresh (as after a test-lap placement)
    resets: list[bool] = []
    real_reset = camera.renderer.reset

    def counted_reset() -> None:
        resets.append(True)
        real_reset()

    camera.renderer.reset = counted_reset  # type: ignore[method-assign]
    camera.capture()
    camera.capture()
    assert resets == [True]


def test_the_camera_reports_its_colours_and_a_hold_goes_along_to_another_room(small_world: World) -> None:
    clock = ManualClock()
    camera, _link, _body = sim_devices(FAST, clock, fps=10.0, world=small_world)
    assert camera.colour_settings() == CameraSettings(exposure_us=33300.0, gain=None, colour_gains=(1.0, 1.0))
    for _ in range(3):
        camera.capture()
    metered = camera.colour_settings()
    assert metered is not None and metered.gain is not None and not metered.held
    camera.hold_colours(metered)
    camera.show(Renderer(small_world, FAST))  # carried to the test room
    camera.capture()
    assert camera.colour_settings() == replace(metered, held=True)
    camera.hold_colours(None)
    camera.capture()
    released = camera.colour_settings()
    assert released is not None and not released.held
