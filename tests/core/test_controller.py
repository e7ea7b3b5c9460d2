"""The controller: decisions from evolved regions, JSON round trip, schema errors."""

from __future__ import annotations

import base64
import json
import zlib

import numpy as np
import pytest

from roverd.core.commands import Command
from roverd.core.controller import Controller
from roverd.core.net import n_weights
from roverd.core.regions import RegionLayout
from roverd.core.vision import RoadLibrary
from roverd.errors import StateError


def make_controller() -> Controller:
    library = RoadLibrary()
    library.add_patch(np.full((50, 50, 3), (200, 150, 70), np.uint8))
    weights = np.zeros(n_weights(1))
    # hidden node 0 follows the single region; output left follows hidden 0, right its inverse
    weights[0] = 10.0
    weights[3] = -5.0  # hidden bias 0
    weights[6 + 3 * 1 + 0] = 10.0  # output left <- hidden 0
    weights[6 + 3 * 2 + 0] = -10.0  # output right <- hidden 0
    weights[-3:] = [0.0, -5.0, 5.0]
    return Controller(RegionLayout.parse("fixed1"), np.array([0, 0]), weights, library, 0.25, {"seed": 1})


def test_decides_from_its_region() -> None:
    controller = make_controller()
    road = np.zeros((480, 640, 3), np.uint8)
    road[:80, :120] = (200, 150, 70)
    assert controller.decide(road) == Command.LEFT
    assert controller.decide(np.zeros((480, 640, 3), np.uint8)) == Command.RIGHT
    assert controller.boxes.tolist() == [[0, 0, 120, 80]]


def test_json_round_trip_is_exact() -> None:
    controller = make_controller()
    again = Controller.from_json(controller.to_json())
    np.testing.assert_array_equal(again.weights, controller.weights)
    np.testing.assert_array_equal(again.library.histograms, controller.library.histograms)
    assert again.provenance == {"seed": 1}
    assert again.fitness == 0.25
    frame = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    np.testing.assert_array_equal(again.outputs(frame), controller.outputs(frame))


def test_the_road_models_are_saved_compressed_and_a_version_1_file_still_reads() -> None:
    controller = make_controller()
    text = controller.to_json()
    hists = np.ascontiguousarray(controller.library.histograms, dtype="<f4")
    assert len(text) < len(base64.b64encode(hists.tobytes())) / 4  # mostly zeros
    data = json.loads(text)
    data.pop("histograms_zlib_b64")
    data.update(version=1, histograms_b64=base64.b64encode(hists.tobytes()).decode("ascii"))
    older = Controller.from_json(json.dumps(data))  # as roverd wrote it before
    np.testing.assert_array_equal(older.library.histograms, controller.library.histograms)
    np.testing.assert_array_equal(older.weights, controller.weights)


def test_a_version_1_file_needs_its_uncompressed_field() -> None:
    data = json.loads(make_controller().to_json())
    data.update(version=1)
    with pytest.raises(StateError, match="histograms_b64: missing"):
        Controller.from_json(json.dumps(data), source="controller.json")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(version=3), "version"),
        (lambda d: d.update(weights=[0.0]), "weights"),
        (lambda d: d.update(layout="blob3"), "blob3"),
        (lambda d: d.update(histograms_zlib_b64="***"), "controller.json"),
        (lambda d: d.update(histograms_zlib_b64=base64.b64encode(b"not zlib").decode()), "not zlib data"),
        (lambda d: d.update(histograms_zlib_b64=base64.b64encode(zlib.compress(bytes(10**6))).decode()),
         "not the .* bytes histograms_shape says"),
        (lambda d: d.pop("histograms_zlib_b64"), "histograms_zlib_b64: missing"),
        (lambda d: d.update(surprise=1), "surprise"),
        (lambda d: d.pop("coords"), "coords"),
    ],
)
def test_bad_json_names_the_field(edit: object, message: str) -> None:
    data = json.loads(make_controller().to_json())
    edit(data)  # type: ignore[operator]
    with pytest.raises(StateError, match=message):
        Controller.from_json(json.dumps(data), source="controller.json")


@pytest.mark.parametrize(("width", "height"), [(1280, 720), (320, 240)])
def test_deciding_on_a_frame_of_another_size_names_the_size(width: int, height: int) -> None:
    from roverd.errors import InputError

    with pytest.raises(InputError, match=f"640 x 480 .*got {width} x {height}"):
        make_controller().decide(np.zeros((height, width, 3), np.uint8))


def test_decider_is_argmax_by_default_and_forward_on_a_turn_reversal() -> None:
    from roverd.core.controller import Decider

    controller = make_controller()
    plain = Decider(controller)
    assert [plain.choose(o) for o in ([0, 1, 0], [0, 0, 1], [0, 1, 0])] == [
        Command.LEFT,
        Command.RIGHT,
        Command.LEFT,
    ]
    smooth = controller.decider(reversal_forward=True)
    got = [smooth.choose(o) for o in ([0, 1, 0], [0, 0, 1], [0, 0, 1], [0, 1, 0], [1, 0, 0], [0, 1, 0])]
    # R right after L becomes F; then R is no reversal; L after R becomes F; L after F stands
    assert got == [
        Command.LEFT,
        Command.FORWARD,
        Command.RIGHT,
        Command.FORWARD,
        Command.FORWARD,
        Command.LEFT,
    ]
    smooth.reset()
    assert smooth.choose([0, 0, 1]) == Command.RIGHT  # after a reset nothing is a reversal


def test_decider_hysteresis_keeps_the_command_until_a_clear_lead() -> None:
    controller = make_controller()
    decider = controller.decider(hysteresis=0.2)
    assert decider.choose([0.5, 0.6, 0.1]) == Command.LEFT
    assert decider.choose([0.7, 0.6, 0.1]) == Command.LEFT  # forward leads by 0.1 only
    assert decider.choose([0.9, 0.6, 0.1]) == Command.FORWARD
    from roverd.errors import InputError

    with pytest.raises(InputError, match="hysteresis"):
        controller.decider(hysteresis=2.0)


L, R, F = [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]


def test_unbounded_reversal_forward_turns_a_right_corner_into_a_left_arc() -> None:
    decider = make_controller().decider(reversal_forward=True, reversal_every=1)
    got = "".join(decider.choose(o).letter for o in (L, R, L, R, L, R, R, R))
    assert got == "LFLFLFRR"  # every R of the swing lost: the rover arcs left


@pytest.mark.parametrize(("every", "expected"), [(3, "LFLRFRRR"), (4, "LFLRLFRR"), (8, "LFLRLRRR")])
def test_reversal_forward_is_bounded_to_one_forced_step_per_k_decisions(every: int, expected: str) -> None:
    decider = make_controller().decider(reversal_forward=True, reversal_every=every)
    assert "".join(decider.choose(o).letter for o in (L, R, L, R, L, R, R, R)) == expected


@pytest.mark.parametrize("every", [1, 2, 3, 5, 9])
def test_no_k_decisions_in_a_row_hold_two_forced_steps(every: int) -> None:
    decider = make_controller().decider(reversal_forward=True, reversal_every=every)
    rng = np.random.default_rng(every)
    forced = []
    for i in range(3000):
        outputs = rng.dirichlet([0.3, 1.0, 1.0])  # mostly turns: many reversals
        if decider.choose(outputs) == Command.FORWARD and int(np.argmax(outputs)) != Command.FORWARD:
            forced.append(i)
    gaps = np.diff(forced)
    assert len(forced) > 3000 // (every + 4)  # the rule still acts
    assert gaps.min() >= max(every, 2)


def test_a_reset_forgets_the_last_forced_step() -> None:
    decider = make_controller().decider(reversal_forward=True, reversal_every=10)
    assert [decider.choose(o).letter for o in (L, R, L, R)] == ["L", "F", "L", "R"]
    decider.reset()
    assert [decider.choose(o).letter for o in (L, R)] == ["L", "F"]  # allowed again at once


def test_the_learning_section_sets_the_bound() -> None:
    from roverd.core.settings import LearningConfig
    from roverd.errors import InputError

    decider = LearningConfig(reversal_forward_every=3).decider(make_controller())
    assert decider.reversal_forward and decider.reversal_every == 3
    with pytest.raises(InputError, match="reversal_every 0"):
        make_controller().decider(reversal_every=0)


def test_road_ahead_reads_the_centre_of_the_lower_half() -> None:
    controller = make_controller()
    frame = np.zeros((480, 640, 3), np.uint8)
    assert controller.road_ahead(frame) == 0.0
    frame[240:400, 280:360] = (200, 150, 70)  # the floor straight ahead is road
    assert controller.road_ahead(frame) > 0.9
    frame[:] = (200, 150, 70)  # road everywhere else changes nothing
    frame[240:400, 280:360] = 0
    assert controller.road_ahead(frame) == 0.0


def test_turn_until_road_continues_a_turn_while_no_road_is_ahead() -> None:
    decider = make_controller().decider(turn_until_road=0.2)
    roads = [0.5, 0.05, 0.05, 0.5, 0.05]
    got = "".join(decider.choose(o, r).letter for o, r in zip((R, F, F, F, F), roads, strict=True))
    assert got == "RRRFF"  # road ahead again: forward; after a forward step no turn is continued
    plain = make_controller().decider()
    assert "".join(plain.choose(o, r).letter for o, r in zip((R, F, F), roads[:3], strict=True)) == "RFF"
    # without a road value the rule is off
    assert decider.choose(L, None).letter == "L" and decider.choose(F, None).letter == "F"


def test_turn_until_road_starts_a_turn_the_way_of_the_larger_turn_output() -> None:
    decider = make_controller().decider(turn_until_road=0.2, turn_until_road_steps=3,
                                        turn_until_road_starts=True)
    leaning_right = np.array([0.6, 0.1, 0.3])
    leaning_left = np.array([0.6, 0.3, 0.1])
    roads = [0.5, 0.05, 0.05, 0.05, 0.05, 0.05, 0.5]
    got = "".join(decider.choose(leaning_right, r).letter for r in roads)
    assert got == "FRRRFRF"  # started, continued to the bound, a forward step driven, again
    decider.reset()
    assert decider.choose(leaning_left, 0.05).letter == "L"  # after a reset too
    assert decider.choose(leaning_left, None).letter == "F"  # never without a road value
    off = make_controller().decider(turn_until_road=0.2)
    assert "".join(off.choose(leaning_right, r).letter for r in roads) == "FFFFFFF"


def test_turn_until_road_is_bounded_and_leaves_forced_steps_alone() -> None:
    decider = make_controller().decider(turn_until_road=0.2, turn_until_road_steps=3)
    got = "".join(decider.choose(o, 0.0).letter for o in (L, F, F, F, F, F))
    assert got == "LLLLFF"  # three continued, then the net's forward stands
    both = make_controller().decider(reversal_forward=True, turn_until_road=0.2)
    assert "".join(both.choose(o, 0.0).letter for o in (L, R, F)) == "LFF"  # forced F, then no turn
    from roverd.core.settings import LearningConfig
    from roverd.errors import InputError

    configured = LearningConfig(turn_until_road=0.3, turn_until_road_steps=5).decider(make_controller())
    assert (configured.turn_until_road, configured.turn_until_road_steps) == (0.3, 5)
    with pytest.raises(InputError, match=r"turn_until_road 1\.5"):
        make_controller().decider(turn_until_road=1.5)
    with pytest.raises(InputError, match="turn_until_road_steps 0"):
        make_controller().decider(turn_until_road_steps=0)
