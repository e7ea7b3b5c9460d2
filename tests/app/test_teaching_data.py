"""Teaching data a person manages in the running daemon: undo and exclusion reaching evolution
at once, the mode rule, the page's case list, and a fresh lineage."""

from __future__ import annotations

import asyncio
import base64
import json
from pathlib import Path

import cv2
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
    road_image,
    small_config,
    wait_until,
)

from roverd.app.daemon.runtime import Runtime
from roverd.app.learning.evolution_worker import InlineExecutor
from roverd.app.state.lineage import Lineage
from roverd.app.state.persistence import (
    CONTROLLER_FILE,
    LINEAGE_FILE,
)
from roverd.bench.evolution import synthetic_training
from roverd.core import mode_events as ev
from roverd.core import remote as rm
from roverd.core.commands import COMMANDS, Command
from roverd.core.mode_events import Mode

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    rng = np.random.default_rng(8)
    return [road_image(rng, shift) for shift in (-150, -60, 0, 60, 150, 90)]


def data_changes(rt: Runtime) -> list[int]:
    """Counts the supervisor's data_changed calls from now on."""
    calls: list[int] = []
    real = rt.supervisor.data_changed

    def counted() -> None:
        calls.append(1)
        real()

    rt.supervisor.data_changed = counted  # type: ignore[method-assign]
    return calls


async def held(remote: FakeRemote, command: Command, done: object, what: str) -> None:
    remote.send(rm.Drive(command, "phone"))
    try:
        await wait_until(done, 5.0, what)  # type: ignore[arg-type]
    finally:
        remote.send(rm.Release("released"))


async def test_undo_takes_back_the_last_seconds_of_teaching_and_evolution_hears_of_it(
    tmp_path: Path,
) -> None:
    camera, remote = FakeCamera(), FakeRemote()
    rt = make_runtime(tmp_path, small_config(), camera, FakeLink(), [remote])
    async with Running(rt), feeding(camera):
        remote.send(rm.SetMode("train_vision", "phone"))
        await wait_until(lambda: rt.machine.mode is Mode.TRAIN_VISION, 2, "train vision")
        await held(remote, Command.FORWARD, lambda: len(rt.state.library) >= 3, "road samples")
        remote.send(rm.SetMode("training", "phone"))
        await wait_until(lambda: rt.machine.mode is Mode.TRAINING, 2, "training")
        await held(remote, Command.LEFT, lambda: rt.state.cases.counts[1] >= 3, "cases")
        # the release's own case, if any, lands (however slowly a loaded machine stores it)
        await wait_until(lambda: rt.machine.waiting_cases == 0 and not [
            t for t in rt._transient if t.get_name() in ("sample", "record")], 5, "the cases on their way")
        stored = rt.state.cases.stored()
        assert all(case.thumbnail[:2] == b"\xff\xd8" for case in stored)  # each case has its picture
        changes = data_changes(rt)
        road_before = len(rt.state.library)
        remote.send(rm.EditData(ev.TeachingEdit("undo", seconds=60), "phone"))
        await wait_until(lambda: bool(memory_log(rt).events("teaching_edit")), 5, "undo carried out")
        edit = memory_log(rt).events("teaching_edit")[0]
        assert edit["request"] == "undo 60 s" and int(edit["cases_removed"]) == len(stored)
        assert int(edit["road_removed"]) == road_before and len(rt.state.library) == 0
        assert len(rt.state.cases) == 0 and changes == [1]
        assert rt.state.notice == (f"undo 60 s: removed {len(stored)} cases and "
                                   f"{road_before} road samples")
        # nothing recorded before the undo comes back after it
        await asyncio.sleep(3 * rt.config.learning.press_lag_s)
        assert len(rt.state.cases) == 0
        await wait_until(lambda: rt.status()["cases"] == {"F": 0, "L": 0, "R": 0}, 2, "status")
        # evolution's snapshot is the store's: nothing left
        assert rt.learning.snapshot(99).cases.serials == ()


async def test_an_undo_older_than_what_was_taught_keeps_it(tmp_path: Path) -> None:
    camera, remote = FakeCamera(), FakeRemote()
    rt = make_runtime(tmp_path, small_config(), camera, FakeLink(), [remote])
    async with Running(rt), feeding(camera):
        remote.send(rm.SetMode("training", "phone"))
        await wait_until(lambda: rt.machine.mode is Mode.TRAINING, 2, "training")
        await held(remote, Command.FORWARD, lambda: rt.state.cases.counts[0] >= 2, "first cases")
        await asyncio.sleep(0.3 + rt.config.learning.press_lag_s)  # every one of them stored
        kept = rt.state.cases.serials
        mark = rt.clock.now()
        await asyncio.sleep(1.0)
        await held(remote, Command.RIGHT, lambda: rt.state.cases.counts[2] >= 2, "later cases")
        # back to the middle of the pause between the two: the first cases stay
        remote.send(rm.EditData(ev.TeachingEdit("undo", seconds=rt.clock.now() - mark - 0.5), "phone"))
        await wait_until(lambda: bool(memory_log(rt).events("teaching_edit")), 5, "undo carried out")
        await asyncio.sleep(0.2 + rt.config.learning.press_lag_s)
        assert rt.state.cases.serials == kept, (rt.state.cases.serials, kept)


async def test_an_undo_in_a_full_store_brings_back_what_it_replaced_and_saves_it(tmp_path: Path) -> None:
    """Forward cases up to the bound, then more that replace some: the undo of the later ones
    leaves the store as it was before them, on disk too (25 of 25, not 23)."""
    camera, remote = FakeCamera(), FakeRemote()
    config = small_config(cases={"per_command": 3, "min_per_command": 1, "replacement": "oldest"})
    rt = make_runtime(tmp_path, config, camera, FakeLink(), [remote])
    async with Running(rt), feeding(camera):
        remote.send(rm.SetMode("training", "phone"))
        await wait_until(lambda: rt.machine.mode is Mode.TRAINING, 2, "training")
        await held(remote, Command.FORWARD, lambda: rt.state.cases.counts[0] >= 3, "a full library")
        await asyncio.sleep(0.3 + rt.config.learning.press_lag_s)  # every one of them stored
        full = rt.state.cases.serials
        mark = rt.clock.now()
        await asyncio.sleep(0.5)
        await held(remote, Command.FORWARD, lambda: min(rt.state.cases.serials) > min(full), "a replacement")
        await asyncio.sleep(0.3 + rt.config.learning.press_lag_s)
        assert rt.state.cases.counts[0] == 3 and rt.state.cases.serials != full
        remote.send(rm.EditData(ev.TeachingEdit("undo", seconds=rt.clock.now() - mark - 0.25), "phone"))
        await wait_until(lambda: bool(memory_log(rt).events("teaching_edit")), 5, "undo carried out")
        edit = memory_log(rt).events("teaching_edit")[0]
        assert int(edit["cases_back"]) == int(edit["cases_removed"]) > 0, edit
        assert rt.state.cases.serials == full
        assert f"brought back the {edit['cases_back']} case" in rt.state.notice, rt.state.notice
    again = make_runtime(tmp_path, config)
    assert again.state.cases.serials == full  # saved as it is now


async def test_an_excluded_case_leaves_evolution_at_once_and_the_page_lists_it(
    tmp_path: Path, frames: list[np.ndarray]
) -> None:
    remote = FakeRemote()
    rt = make_runtime(tmp_path, small_config(), FakeCamera(), FakeLink(), [remote])
    for i, frame in enumerate(frames):
        rt.state.cases.add(frame, COMMANDS[i % 3])
    serial = rt.state.cases.serials[2]
    replies: list[rm.ServerMessage] = []
    async with Running(rt):
        changes = data_changes(rt)
        remote.send(rm.EditData(ev.TeachingEdit("exclude", serials=(serial,)), "phone"))
        await wait_until(lambda: rt.state.cases.excluded_serials == {serial}, 5, "excluded")
        await wait_until(lambda: changes == [1], 2, "evolution told")
        assert serial not in rt.learning.snapshot(2).cases.serials
        assert len(rt.learning.snapshot(2).cases.serials) == len(frames) - 1
        await wait_until(lambda: rt.status()["cases_excluded"] == 1, 2, "status")
        # the page's list: every case with its label, source and flag, thumbnails above `after`
        rt.remote_hub.connect("page", replies.append)
        rt.remote_hub.receive("page", rm.CasesRequest(after=0))
        rt.remote_hub.receive("page", rm.CasesRequest(after=rt.state.cases.serials[-2]))
        # an unknown serial is refused with its number, and changes nothing
        remote.send(rm.EditData(ev.TeachingEdit("include", serials=(999,)), "phone"))
        await wait_until(lambda: "999" in rt.state.notice, 5, "refusal")
        assert rt.state.cases.excluded_serials == {serial}
    first, second = (r for r in replies if isinstance(r, rm.CasesMessage))
    assert [c.serial for c in first.cases] == rt.state.cases.serials
    assert [c.excluded for c in first.cases] == [c == serial for c in rt.state.cases.serials]
    assert [c.command for c in first.cases] == ["F", "L", "R", "F", "L", "R"]
    picture = cv2.imdecode(np.frombuffer(base64.b64decode(first.cases[0].thumb), np.uint8), cv2.IMREAD_COLOR)
    assert picture is not None and picture.shape == (60, 80, 3)
    assert [bool(c.thumb) for c in second.cases] == [False] * 5 + [True]
    assert first.version == second.version == rt.state.cases.version


async def test_edits_are_refused_while_the_rover_drives_itself(
    tmp_path: Path, frames: list[np.ndarray]
) -> None:
    remote = FakeRemote()
    rt = make_runtime(tmp_path, small_config(), FakeCamera(), FakeLink(), [remote])
    rt.state.cases.add(frames[0], Command.FORWARD)
    rt.machine.has_controller = True
    async with Running(rt):
        remote.send(rm.SetMode("autonomous", "phone"))
        await wait_until(lambda: rt.machine.mode is Mode.AUTONOMOUS, 2, "autonomous")
        remote.send(rm.EditData(ev.TeachingEdit("clear_cases"), "phone"))
        await wait_until(lambda: rt.state.notice.startswith("clear cases:"), 5, "refusal")
        assert rt.state.notice == "clear cases: the rover drives itself; choose Idle or Training first"
        assert len(rt.state.cases) == 1


async def test_a_fresh_lineage_sets_aside_the_old_one_and_its_controller(tmp_path: Path) -> None:
    rt = make_runtime(tmp_path, small_config(), executor_factory=InlineExecutor)
    cases, library = synthetic_training(seed=5, n_cases=30, n_samples=3)
    rt.state.cases, rt.state.library = cases, library
    rt.machine.cases_ready = cases.ready
    async with Running(rt):
        rt.supervisor.start()
        await wait_until(lambda: rt.supervisor.generation >= 10 and rt.state.controller is not None,
                         60.0, "a controller")
        await wait_until(lambda: (tmp_path / LINEAGE_FILE).exists() and (tmp_path / CONTROLLER_FILE).exists(),
                         10.0, "the lineage saved")
        first = rt.supervisor.lineage
        assert first is not None and first.name == "s1"
        rt.supervisor.stop("test")  # in Idle nothing evolves: the reset waits for the next start
        await wait_until(lambda: not rt.supervisor.running, 10.0, "evolution ended")
        rt.events.put_nowait(rm.EditData(ev.TeachingEdit("fresh_lineage"), "phone"))
        await wait_until(lambda: rt.state.controller is None, 5, "controller dropped")
        await wait_until(lambda: not rt.machine.has_controller, 2, "Autonomous waits for a controller")
        await wait_until(lambda: any(tmp_path.glob(f"{LINEAGE_FILE}.set-aside-*")), 10, "lineage set aside")
        await wait_until(lambda: any(tmp_path.glob(f"{CONTROLLER_FILE}.set-aside-*")), 10, "controller aside")
        assert not (tmp_path / LINEAGE_FILE).exists() and not (tmp_path / CONTROLLER_FILE).exists()
        assert "fresh lineage: lineage s1 and its controller set aside" in rt.state.notice
        rt.supervisor.start()
        await wait_until(lambda: rt.state.controller is not None, 60.0, "the fresh lineage's controller")
        second = rt.supervisor.lineage
        assert second is not None and second.name == "s2" and second.seed == first.seed + 1
    (aside,) = tmp_path.glob(f"{LINEAGE_FILE}.set-aside-*")
    assert Lineage.from_npz(aside.read_bytes()).name == "s1"  # kept, not deleted
    assert Lineage.from_npz((tmp_path / LINEAGE_FILE).read_bytes()).name == "s2"
    assert json.loads((tmp_path / CONTROLLER_FILE).read_text())["provenance"]["lineage"] == "s2"


async def test_a_lineage_set_aside_is_moved_before_the_next_one_is_written(tmp_path: Path) -> None:
    """The fresh lineage may begin before the saver runs: its save moves the old file aside
    first, never over it."""
    rt = make_runtime(tmp_path, small_config())
    first = rt.supervisor.begin()
    rt.saver.mark(LINEAGE_FILE)
    await rt.saver.save(rt.saver.dirty())
    assert Lineage.from_npz((tmp_path / LINEAGE_FILE).read_bytes()).name == first.name == "s1"
    rt.supervisor.fresh_lineage()
    rt.saver.set_aside(LINEAGE_FILE, "a fresh lineage")
    second = rt.supervisor.begin()  # before the save
    rt.saver.mark(LINEAGE_FILE)
    await rt.saver.save(rt.saver.dirty())
    (aside,) = tmp_path.glob(f"{LINEAGE_FILE}.set-aside-*")
    assert Lineage.from_npz(aside.read_bytes()).name == "s1"
    assert Lineage.from_npz((tmp_path / LINEAGE_FILE).read_bytes()).name == second.name == "s2"
    rt.saver.mark(LINEAGE_FILE)  # done once: a later save only writes
    await rt.saver.save(rt.saver.dirty())
    assert len(list(tmp_path.glob(f"{LINEAGE_FILE}.set-aside-*"))) == 1
