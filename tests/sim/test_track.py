"""Track files: validation messages, built-in tracks, and the centreline geometry helpers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from roverd.errors import TrackError
from roverd.sim.track import Pose, Track, builtin_track


def write(tmp_path: Path, data: object, name: str = "track.json") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data), encoding="utf-8")
    return path


GOOD = {"name": "ell", "width_m": 0.457, "closed": False, "points": [[0, 0], [2, 0], [2, 2]]}


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        ({"points": [[0, 0]]}, "points", "at least 2 points"),
        ({"points": []}, "points", "at least 2 points"),
        ({"width_m": 0}, "width_m", "> 0"),
        ({"width_m": -0.4}, "width_m", "> 0"),
        ({"points": [[0, 0], [1, 0], [1, 1]], "closed": True, "width_m": "wide"}, "width_m", ""),
        ({"points": [[0, 0], [2, 2], [2, 0], [0, 2]], "closed": True}, "points", "crosses itself"),
        ({"points": [[0, 0], [1, 0], [1, 0], [2, 0]]}, "points", "remove one"),
        ({"points": [[0, 0], [1, 0]], "closed": True}, "points", "at least 3 points"),
        ({"colour": "blue"}, "colour", "unknown field"),
    ],
)
def test_bad_track_file_names_file_and_field(
    tmp_path: Path, change: dict[str, object], field: str, words: str
) -> None:
    path = write(tmp_path, {**GOOD, **change}, "bad_track.json")
    with pytest.raises(TrackError) as info:
        Track.load(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {field}")
    assert words in message


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_point_rejected(tmp_path: Path, literal: str) -> None:
    text = f'{{"name": "n", "closed": false, "points": [[0, 0], [1, {literal}]]}}'
    path = write(tmp_path, text, "nan.json")
    with pytest.raises(TrackError, match=r"nan\.json: points: point 1 .* finite"):
        Track.load(path)


def test_non_finite_width_rejected(tmp_path: Path) -> None:
    text = '{"name": "n", "width_m": NaN, "closed": false, "points": [[0, 0], [1, 0]]}'
    with pytest.raises(TrackError, match=r"w\.json: width_m: must be a finite width"):
        Track.load(write(tmp_path, text, "w.json"))


def test_missing_field_and_bad_json_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(TrackError, match=r"m\.json: closed: missing field"):
        Track.load(write(tmp_path, {"name": "x", "points": [[0, 0], [1, 0]]}, "m.json"))
    with pytest.raises(TrackError, match=r"j\.json: not valid JSON"):
        Track.load(write(tmp_path, "{", "j.json"))
    with pytest.raises(TrackError, match="no such track file"):
        Track.load(tmp_path / "absent.json")


def test_open_track_that_crosses_itself_rejected(tmp_path: Path) -> None:
    data = {**GOOD, "points": [[0, 0], [2, 0], [2, 2], [1, -1]]}
    with pytest.raises(TrackError, match="crosses itself"):
        Track.load(write(tmp_path, data))


def test_training_track_is_three_stretches_at_45_degrees() -> None:
    track = builtin_track("training")
    assert not track.closed
    assert track.width_m == pytest.approx(0.457)
    assert len(track.stretches) == 3
    assert [round(abs(c.turn_deg)) for c in track.corners] == [45, 45]


def test_testing_track_is_a_loop_of_twelve_different_stretches() -> None:
    track = builtin_track("testing")
    assert track.closed
    assert [c.number for c in track.corners] == list(range(1, 13))
    lengths = [round(s.length, 2) for s in track.stretches]
    assert len(lengths) == 12
    assert len(set(lengths)) == 12
    assert min(lengths) >= 0.9
    turns = [c.turn_deg for c in track.corners]
    assert sum(turns) == pytest.approx(360.0, abs=0.5)
    assert max(abs(t) for t in turns) <= 90.5
    assert any(t < 0 for t in turns)  # left and right corners in either direction
    assert len({round(abs(t)) for t in turns}) >= 4


def test_testing_track_stretches_keep_apart() -> None:
    # non-adjacent stretches at least 1 m apart: the felt bands never touch
    track = builtin_track("testing")
    a, b = track.segments()
    n = len(a)
    for i in range(n):
        for j in range(i + 2, n):
            if (i, j) == (0, n - 1):
                continue
            for t in (0.0, 0.25, 0.5, 0.75, 1.0):
                x, y = a[i] + (b[i] - a[i]) * t
                assert track.nearest(float(x), float(y)).segment in (i, (i + 1) % n, (i - 1) % n)


def test_nearest_lateral_progress_on_training_track() -> None:
    track = builtin_track("training")
    point = track.nearest(0.75, 0.1)
    assert point.s == pytest.approx(0.75)
    assert point.lateral == pytest.approx(0.1)
    assert track.lateral_offset(0.75, 0.1, direction=-1) == pytest.approx(-0.1)
    assert track.progress(0.75, 0.1, direction=-1) == pytest.approx(track.length - 0.75)
    half = track.half_width
    assert track.on_track(0.75, half - 1e-6)
    assert not track.on_track(0.75, half + 1e-6)
    assert not track.on_track(0.75, -half - 1e-6)


def test_progress_wraps_on_closed_track() -> None:
    track = builtin_track("testing")
    start = track.point_at(track.length - 0.05)
    assert track.progress(start.x, start.y) == pytest.approx(track.length - 0.05)
    after = track.point_at(0.05)
    assert track.progress(after.x, after.y) == pytest.approx(0.05)
    assert track.point_at(track.length + 0.05).x == pytest.approx(after.x)


def test_pose_midway_between_corners_3_and_4_both_ways() -> None:
    track = builtin_track("testing")
    c3, c4 = track.corners[2], track.corners[3]
    forward = track.pose_on_stretch(4, direction=1)
    assert forward.x == pytest.approx((c3.x + c4.x) / 2)
    assert forward.y == pytest.approx((c3.y + c4.y) / 2)
    assert forward.heading == pytest.approx(math.atan2(c4.y - c3.y, c4.x - c3.x))
    back = track.pose_on_stretch(4, direction=-1)
    assert (back.x, back.y) == pytest.approx((forward.x, forward.y))
    assert math.cos(back.heading - forward.heading) == pytest.approx(-1.0)
    quarter = track.pose_on_stretch(4, direction=-1, fraction=0.25)
    assert math.hypot(quarter.x - c4.x, quarter.y - c4.y) == pytest.approx(0.25 * track.stretch(4).length)


def test_stretch_after_corner_in_each_direction() -> None:
    track = builtin_track("testing")
    assert track.stretch_after(3, direction=1) == 4
    assert track.stretch_after(12, direction=1) == 1
    assert track.stretch_after(4, direction=-1) == 4
    with pytest.raises(TrackError, match=r"corners 1\.\.12"):
        track.stretch_after(13)
    with pytest.raises(TrackError, match=r"stretches 1\.\.12"):
        track.pose_on_stretch(0)


def test_clockwise_direction_and_heading_error() -> None:
    track = builtin_track("testing")
    assert track.counter_clockwise
    assert track.direction_for(clockwise=True) == -1
    assert track.direction_for(clockwise=False) == 1
    pose = track.pose_on_stretch(4)
    turned = Pose(pose.x, pose.y, pose.heading + 0.2)
    assert track.heading_error(turned) == pytest.approx(-0.2)
    assert track.heading_error(turned, direction=-1) == pytest.approx(math.pi - 0.2)


def test_builtin_unknown_name() -> None:
    with pytest.raises(TrackError, match="training, testing"):
        builtin_track("oval")


def test_document_that_is_not_an_object(tmp_path: Path) -> None:
    with pytest.raises(TrackError, match=r"list\.json: \(top level\): "):
        Track.load(write(tmp_path, "[[0, 0], [1, 0]]", "list.json"))
