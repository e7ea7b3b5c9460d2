"""Renderer geometry and nuisances: projections land where the pinhole model says, felt at the bottom."""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from roverd.app.config import SimConfig
from roverd.bench.render import bench_render
from roverd.sim.render import CameraModel, Renderer
from roverd.sim.track import Pose, Track, builtin_track
from roverd.sim.world import World

QUIET = SimConfig(auto_exposure=False, white_balance_drift=False, motion_blur=False, sensor_noise=False)


@pytest.fixture(scope="module")
def testing_world() -> World:
    return World(builtin_track("testing"), SimConfig(), seed=3)


@pytest.fixture(scope="module")
def training_world() -> World:
    return World(builtin_track("training"), SimConfig(), seed=4)


def felt_mask(image: npt.NDArray[np.uint8]) -> npt.NDArray[np.bool_]:
    """Pixels of sky-blue felt: OpenCV hue 90..115 with clear saturation."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    return (hsv[..., 0] >= 90) & (hsv[..., 0] <= 115) & (hsv[..., 1] >= 80)


def test_centreline_point_ahead_projects_to_expected_pixel() -> None:
    cam = CameraModel(height_m=0.2, tilt_deg=20.0, hfov_deg=60.0, forward_m=0.1)
    track = builtin_track("testing")
    pose = track.pose_on_stretch(4)
    ahead = 0.6  # metres ahead of the rover centre, still on stretch 4
    x = pose.x + ahead * math.cos(pose.heading)
    y = pose.y + ahead * math.sin(pose.heading)
    assert track.nearest(x, y).distance == pytest.approx(0.0, abs=1e-9)
    u, v = cam.project(pose, x, y)  # type: ignore[misc]
    f = 320.0 / math.tan(math.radians(30.0))
    below = math.atan2(0.2, ahead - 0.1) - math.radians(20.0)
    assert u == pytest.approx(319.5, abs=1e-6)
    assert v == pytest.approx(239.5 + f * math.tan(below), abs=1e-6)
    # a point to the left of the centreline appears left of the centre column
    left = cam.project(pose, x - 0.1 * math.sin(pose.heading), y + 0.1 * math.cos(pose.heading))
    assert left is not None and left[0] < u - 50


def test_points_behind_the_lens_do_not_project() -> None:
    cam = CameraModel()
    pose = Pose(0.0, 0.0, 0.0)
    assert cam.project(pose, -1.0, 0.0) is None
    assert cam.ground_distance(0.0) is None  # the top row is above the horizon
    row = cam.row_at_distance(0.5)
    assert cam.ground_distance(row) == pytest.approx(0.5)


def test_rendered_felt_edges_match_projection(testing_world: World) -> None:
    renderer = Renderer(testing_world, QUIET)
    track = testing_world.track
    pose = track.pose_on_stretch(4)
    c, s = math.cos(pose.heading), math.sin(pose.heading)
    ahead = 0.5
    half = track.half_width
    lx, ly = pose.x + ahead * c - half * s, pose.y + ahead * s + half * c
    rx, ry = pose.x + ahead * c + half * s, pose.y + ahead * s - half * c
    u_left, v = renderer.project(pose, lx, ly)  # type: ignore[misc]
    u_right, v_right = renderer.project(pose, rx, ry)  # type: ignore[misc]
    assert v == pytest.approx(v_right)
    row = felt_mask(renderer.render_clean(pose))[round(v)]
    floor = np.flatnonzero(~row)  # the felt run through the centre column ends at floor
    left_end = floor[floor < 320].max() + 1
    right_end = floor[floor > 320].min() - 1
    assert left_end == pytest.approx(u_left, abs=3)
    assert right_end == pytest.approx(u_right, abs=3)


@pytest.mark.parametrize("direction", [1, -1])
def test_bottom_centre_patch_is_road_when_centred(testing_world: World, direction: int) -> None:
    renderer = Renderer(testing_world)
    rng = np.random.default_rng(11)
    track = testing_world.track
    for stretch in track.stretches:
        pose = track.pose_on_stretch(stretch.number, direction)
        frame = renderer.render(pose, rng, yaw_rate=0.8)
        patch = felt_mask(frame[430:480, 295:345])
        assert patch.mean() > 0.98, f"stretch {stretch.number}"


def test_bottom_centre_patch_is_road_on_training_track(training_world: World) -> None:
    renderer = Renderer(training_world)
    rng = np.random.default_rng(5)
    track = training_world.track
    for number in (1, 2, 3):
        for direction in (1, -1):
            frame = renderer.render(track.pose_on_stretch(number, direction), rng)
            assert felt_mask(frame[430:480, 295:345]).mean() > 0.98


def test_off_track_view_shows_floor_at_the_bottom(testing_world: World) -> None:
    renderer = Renderer(testing_world, QUIET)
    track = testing_world.track
    pose = track.pose_on_stretch(4)
    outward = Pose(pose.x, pose.y, pose.heading - math.pi / 2)  # facing off the felt
    away = Pose(pose.x + 0.5 * math.sin(pose.heading), pose.y - 0.5 * math.cos(pose.heading), outward.heading)
    assert not track.on_track(away.x, away.y)
    frame = renderer.render_clean(away)
    assert felt_mask(frame[430:480, 295:345]).mean() < 0.02


def test_frame_format_and_seeded(testing_world: World) -> None:
    track = testing_world.track
    pose = track.pose_on_stretch(2)
    a = Renderer(testing_world).render(pose, np.random.default_rng(1), yaw_rate=0.5)
    b = Renderer(testing_world).render(pose, np.random.default_rng(1), yaw_rate=0.5)
    c = Renderer(testing_world).render(pose, np.random.default_rng(2), yaw_rate=0.5)
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_world_is_seeded() -> None:
    track = Track.from_data({"name": "short", "closed": False, "points": [[0, 0], [1, 0], [1.5, 0.5]]})
    config = SimConfig(raster_m_per_px=0.01, floor_margin_m=0.5)
    assert np.array_equal(World(track, config, 7).raster, World(track, config, 7).raster)
    assert not np.array_equal(World(track, config, 7).raster, World(track, config, 8).raster)


def test_all_nuisances_off_is_the_clean_frame(testing_world: World) -> None:
    renderer = Renderer(testing_world, QUIET)
    pose = testing_world.track.pose_on_stretch(6)
    frame = renderer.render(pose, np.random.default_rng(0), yaw_rate=1.0)
    assert np.array_equal(frame, renderer.render_clean(pose))


def test_sensor_noise_has_configured_sigma(testing_world: World) -> None:
    config = QUIET.model_copy(update={"sensor_noise": True, "noise_sigma": 4.0})
    renderer = Renderer(testing_world, config)
    pose = testing_world.track.pose_on_stretch(6)
    clean = renderer.render_clean(pose).astype(np.float64)
    noisy = renderer.render(pose, np.random.default_rng(0)).astype(np.float64)
    inner = (clean > 10) & (clean < 245)  # away from saturation
    assert np.std((noisy - clean)[inner]) == pytest.approx(4.0, rel=0.1)


def test_motion_blur_only_when_turning(testing_world: World) -> None:
    config = QUIET.model_copy(update={"motion_blur": True})
    renderer = Renderer(testing_world, config)
    pose = testing_world.track.pose_on_stretch(6)

    def sharpness(image: npt.NDArray[np.uint8]) -> float:
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float64)
        return float(np.abs(np.diff(gray, axis=1)).mean())

    rng = np.random.default_rng(0)
    still = renderer.render(pose, rng, yaw_rate=0.0)
    assert np.array_equal(still, renderer.render_clean(pose))
    turning = renderer.render(pose, rng, yaw_rate=0.9)
    assert sharpness(turning) < 0.6 * sharpness(still)


def test_exposure_and_white_balance_vary_between_frames(testing_world: World) -> None:
    pose = testing_world.track.pose_on_stretch(6)
    rng = np.random.default_rng(0)
    means = []
    ratios = []
    renderer = Renderer(testing_world, QUIET.model_copy(update={"auto_exposure": True}))
    for _ in range(30):
        means.append(float(renderer.render(pose, rng).mean()))
    wb = Renderer(testing_world, QUIET.model_copy(update={"white_balance_drift": True}))
    for _ in range(30):
        b, _g, r, _ = cv2.mean(wb.render(pose, rng))
        ratios.append(b / r)
    assert np.std(means) > 0.5
    assert np.std(ratios) > 0.005
    jitter_off = QUIET.model_copy(update={"auto_exposure": True, "exposure_jitter": 0.0})
    steady = Renderer(testing_world, jitter_off)
    frames = [steady.render(pose, rng) for _ in range(3)]
    assert np.array_equal(frames[0], frames[2])


def test_auto_exposure_pulls_dark_scenes_up() -> None:
    track = builtin_track("training")
    dim = World(track, SimConfig(raster_m_per_px=0.01, hotspot_gain=0.0), seed=1)
    dim.raster //= 2  # half the light in the room
    pose = track.pose_on_stretch(1)
    rng = np.random.default_rng(0)
    fixed = Renderer(dim, QUIET).render(pose, rng)
    metered = Renderer(dim, QUIET.model_copy(update={"auto_exposure": True, "exposure_jitter": 0.0})).render(
        pose, rng
    )
    assert metered.mean() > 1.3 * fixed.mean()


def test_bench_render_reports_times() -> None:
    result = bench_render(frames=5)
    assert set(result) == {
        "sim_world_build_s",
        "sim_render_clean_ms",
        "sim_render_ms",
        "sim_render_p95_ms",
    }
    assert all(value > 0 for value in result.values())


def test_fluorescent_hotspots_as_uneven_as_an_office(testing_world: World) -> None:
    assert 0.6 <= testing_world.light_uniformity <= 0.8
    track = builtin_track("training")
    even = World(track, SimConfig(raster_m_per_px=0.01, hotspot_gain=0.0), seed=1)
    assert even.light_uniformity == pytest.approx(1.0)


def test_a_hold_fixes_exposure_and_white_balance_as_a_locked_camera() -> None:
    """Held, the camera neither meters nor jitters nor drifts: a frame is the clean one times the
    held gains, in a brighter room too (an automatic exposure would have pulled it back down);
    a placement's reset keeps the hold, and a release meters again."""
    track = builtin_track("training")
    world = World(track, SimConfig(raster_m_per_px=0.01, hotspot_gain=0.0), seed=1)
    pose = track.pose_on_stretch(1)
    auto = QUIET.model_copy(update={"auto_exposure": True, "white_balance_drift": True, "wb_step": 0.05})
    renderer = Renderer(world, auto)
    rng = np.random.default_rng(0)
    assert renderer.colour_state()[0] is None  # nothing metered yet
    auto_frames = [renderer.render(pose, rng) for _ in range(5)]
    assert not np.array_equal(auto_frames[3], auto_frames[4])  # jitter and drift move it
    gain, colour_gains, still = renderer.colour_state()
    assert gain is not None and not still
    renderer.hold(gain, colour_gains)
    assert renderer.colour_state() == (gain, colour_gains, True)

    def expected(clean: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        gains = np.diag([gain * colour_gains[1], gain, gain * colour_gains[0]])
        return np.asarray(cv2.transform(clean, gains), dtype=np.uint8)

    held = [renderer.render(pose, rng) for _ in range(3)]
    assert all(np.array_equal(frame, expected(renderer.render_clean(pose))) for frame in held)
    world.raster //= 2  # the light halves: a held camera shows it darker
    renderer.reset()  # a placement
    darker = renderer.render(pose, rng)
    assert np.array_equal(darker, expected(renderer.render_clean(pose)))
    assert darker.mean() < 0.7 * held[0].mean()
    renderer.release()
    metered = renderer.render(pose, rng)
    assert metered.mean() > 1.3 * darker.mean() and not renderer.colour_state()[2]
