"""The daemon's own Runtime under virtual time: a minute of Train Vision, Training and coaching on
the devices of `roverd run --sim`, a phone client in-process, evolution landing at a modeled
rate; two runs with one seed give the same motors, cases and evolution, bit for bit."""

from __future__ import annotations

import asyncio
import concurrent.futures
import io
import itertools
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from roverd.app.config import RoverConfig, parse_config
from roverd.app.daemon.runtime import Runtime
from roverd.app.daemon.shared import Devices
from roverd.app.lab.virtual_time import ModeledExecutor, VirtualTimeLoop, VirtualTimeStats, run
from roverd.app.learning.evolution_supervisor import Lineage
from roverd.app.learning.evolution_worker import InlineExecutor, run_chunk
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
from roverd.sim.devices import sim_devices

STORY_S = 72.0  # virtual seconds the daemon runs
GENERATIONS_PER_S = 20.0  # the modeled evolution rate: a chunk of 5 lands 0.25 s after it was sent
REPEAT_S = 0.1  # the phone page repeats a held button every 100 ms (roverd/web/app.js)
PING_S = 0.25  # and pings every 250 ms while it is shown


@dataclass(frozen=True)
class Action:
    """At virtual time `at`: switch to `mode`, or hold `command` for `seconds`."""

    at: float
    mode: str = ""
    command: str = ""
    seconds: float = 0.0


def story(seed: int) -> list[Action]:
    """The operator's minute: sample the road, record cases for every command, then let the
    controller drive and correct it now and then."""
    rng = np.random.default_rng([seed, 16])
    actions = [Action(0.5, mode="train_vision")]
    t = 1.0
    while t < 16.0:
        command = "F" if rng.random() < 0.7 else str(rng.choice(["L", "R"]))
        seconds = float(rng.uniform(0.6, 2.0))
        actions.append(Action(t, command=command, seconds=seconds))
        t += seconds + float(rng.uniform(0.2, 0.5))
    actions.append(Action(t, mode="training"))
    t += 0.5
    while t < 52.0:  # (a release drops the step its hold repeated last: the press lag)
        for command in rng.permutation(["F", "L", "R"]):
            seconds = float(rng.uniform(0.6, 1.6))
            actions.append(Action(t, command=str(command), seconds=seconds))
            t += seconds + float(rng.uniform(0.2, 0.5))
    actions.append(Action(t, mode="autonomous"))
    t += 1.0
    while t < 67.0:
        t += float(rng.uniform(2.0, 4.0))
        command = str(rng.choice(["F", "L", "R"]))
        actions.append(Action(t, command=command, seconds=float(rng.uniform(0.3, 0.8))))
        t += 1.0
    actions.append(Action(max(t, 69.0), mode="idle"))
    return actions


class ScriptedPhone:
    """A phone client in the same process: it claims the driver and plays its actions through
    the hub as the page does (a held button repeats `drive` every REPEAT_S, then `release`)."""

    def __init__(self, actions: list[Action]) -> None:
        self.actions = actions
        self.replies: list[ServerMessage] = []
        self.tasks: list[asyncio.Task[None]] = []
        self.statuses = 0
        self.status: dict[str, object] = {}

    async def run(self, hub: RemoteHub) -> None:
        loop = asyncio.get_running_loop()
        hub.connect("phone", self.replies.append, claim=True)

        def send(message: ClientMessage) -> None:
            hub.receive("phone", message)

        async def ping() -> None:  # as the page does while it is shown: a person watches
            for i in itertools.count(1):
                send(PingMessage(id=i))
                await asyncio.sleep(PING_S)

        pinger = asyncio.create_task(ping())
        self.tasks.append(pinger)
        for action in self.actions:
            await asyncio.sleep(max(0.0, action.at - loop.time()))
            if action.mode:
                send(ModeMessage(mode=action.mode))
                continue
            end = loop.time() + action.seconds
            while loop.time() < end:
                send(DriveMessage(command=action.command))
                await asyncio.sleep(min(REPEAT_S, end - loop.time()))
            send(ReleaseMessage())
        await asyncio.Event().wait()

    def publish_status(self, status: dict[str, object]) -> None:
        self.statuses += 1
        self.status = status

    def publish_frame(self, jpeg: bytes, camera: int = -1) -> None:
        raise AssertionError("no video was asked for")


class CountingPool(concurrent.futures.ThreadPoolExecutor):
    """The loop's thread pool, counting the jobs still running (seen from outside the loop)."""

    def __init__(self) -> None:
        super().__init__(1, thread_name_prefix="counted")
        self.running: set[concurrent.futures.Future[Any]] = set()

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> concurrent.futures.Future[Any]:
        future = super().submit(fn, *args, **kwargs)
        self.running.add(future)
        future.add_done_callback(self.running.discard)
        return future

    def busy(self) -> int:
        """The jobs not done. A done job's callback may not have run yet: its worker thread sets
        the result, wakes the loop, and only then discards it from `running` (a loaded machine
        once showed 5 such jobs as busy when the clock moved)."""
        return sum(not future.done() for future in list(self.running))


@dataclass
class Outcome:
    """What one run produced, and what its clock did."""

    motors: list[tuple[str, int, int]]
    pose: tuple[float, float, float]
    log: list[str]
    state: dict[str, object]
    chunks_sent: list[tuple[float, int]]
    adopted: int
    generation: int
    swaps: int
    cases: tuple[int, int, int]
    road: int
    stats: VirtualTimeStats
    busy_at_jumps: list[int] = field(default_factory=list)
    wall_s: float = 0.0


def story_config(seed: int) -> RoverConfig:
    return parse_config({
        "camera": {"fps": 10.0},
        "evolution": {"regions": "fixed3", "population": 16, "generations": 40,
                      "chunk_generations": 5, "seed": seed},
        "sim": {"seed": seed},
    }, "<virtual time test>")


def arrays_of(data: bytes) -> dict[str, tuple[str, tuple[int, ...], bytes]]:
    """An npz archive's arrays (the archive's own bytes carry the time it was written)."""
    with np.load(io.BytesIO(data), allow_pickle=False) as archive:
        return {name: (str(archive[name].dtype), archive[name].shape, archive[name].tobytes())
                for name in archive.files}


def saved_state(directory: Path) -> dict[str, object]:
    """The state directory's content, file by file."""
    state: dict[str, object] = {}
    for path in sorted(directory.iterdir()):
        data = path.read_bytes()
        if path.name == "lineage.npz":
            lineage = Lineage.from_npz(data)
            s = lineage.state
            assert s is not None
            state[path.name] = (lineage.name, lineage.seed, lineage.budget, s.generation, s.history,
                                s.rng_state, s.population.tobytes(), s.fitness.tobytes(), s.steps.tobytes())
        elif path.suffix == ".npz":
            state[path.name] = arrays_of(data)
        elif path.name == "history.json":  # one JSON record a line
            records = [json.loads(line) for line in data.decode().splitlines() if line.strip()]
            for record in records:
                for swap in record.get("swaps", []):
                    swap.pop("t", None)  # the wall-clock date of a swap, for people reading the file
                record.pop("t", None)
            state[path.name] = records
        else:
            state[path.name] = data
    return state


def comparable(line: str, directory: Path) -> str:
    """A log line without what differs between runs by design: the state directory's name,
    and the size of history.json, which holds each swap's wall-clock date."""
    line = line.replace(str(directory), "<state>")
    if line.startswith("event=state_saved file=history.json"):
        return line.split(" bytes=")[0]
    return line


def run_story(directory: Path, seed: int) -> Outcome:
    """The daemon's Runtime for STORY_S virtual seconds on the simulated devices."""
    config = story_config(seed)
    loop = VirtualTimeLoop()
    pool = CountingPool()
    loop.set_default_executor(pool)
    busy_at_jumps: list[int] = []
    loop.on_jump = lambda old, new: busy_at_jumps.append(pool.busy())
    clock = LoopClock()
    camera, link, body = sim_devices(config.sim, clock, config.camera.fps, seed=seed)
    phone = ScriptedPhone(story(seed))
    chunks_sent: list[tuple[float, int]] = []

    def chunk_seconds(fn: Callable[..., Any], args: tuple[Any, ...]) -> float:
        assert fn is run_chunk
        chunks_sent.append((loop.time(), args[0].generations))
        return float(args[0].generations) / GENERATIONS_PER_S

    log = MemoryLog()
    runtime = Runtime(
        config, Devices(camera=camera, link=link, remotes=[phone]), StateStore(directory, log),
        log=log, clock=clock, executor_factory=lambda: ModeledExecutor(InlineExecutor(), chunk_seconds),
    )
    runtime.restore()

    async def main() -> int:
        task = asyncio.create_task(runtime.run())
        await asyncio.sleep(STORY_S)
        runtime.request_stop("end of the story")
        return await task

    started = time.perf_counter()
    assert run(main(), loop) == 0
    wall_s = time.perf_counter() - started
    errors = [reply for reply in phone.replies if reply.type == "error"]
    assert not errors, errors
    pose = body.rover.pose
    supervisor = runtime.supervisor
    return Outcome(
        motors=list(runtime.motors.log), pose=(pose.x, pose.y, pose.heading),
        log=[comparable(line, directory) for line in log.lines],
        state=saved_state(directory), chunks_sent=chunks_sent, adopted=supervisor.chunks,
        generation=supervisor.generation, swaps=supervisor.swaps,
        cases=runtime.state.cases.counts, road=len(runtime.state.library),
        stats=loop.stats, busy_at_jumps=busy_at_jumps, wall_s=wall_s,
    )


def test_the_runtime_under_virtual_time_is_deterministic(tmp_path: Path) -> None:
    first = run_story(tmp_path / "first", seed=4)
    second = run_story(tmp_path / "second", seed=4)

    # The story happened: the road sampled, cases for every command, evolution and hot-swaps,
    # the controller driving with corrections stored.
    assert first.road == 30
    assert min(first.cases) >= 10
    assert first.adopted >= 8 and first.swaps >= 1
    assert len(first.chunks_sent) >= first.adopted  # every chunk went through the modeled executor
    assert "evolution_started" in "\n".join(first.log)
    assert any("kind=correction" in line for line in first.log)
    assert any("kind=approval" in line for line in first.log)

    # (b) bit-identical: motors (and where the chassis ended), every event, the state files,
    # and every chunk sent at the same virtual time
    assert first.motors == second.motors
    assert first.pose == second.pose
    assert first.log == second.log
    assert first.state == second.state
    assert set(first.state) == {"cases.base", "cases.journal", "controller.json", "history.json",
                                "lineage.npz", "road_library.npz"}
    assert first.chunks_sent == second.chunks_sent
    assert (first.generation, first.swaps) == (second.generation, second.swaps)

    # (c) the clock moved only while nothing was outstanding, and every result landed on time
    for outcome in (first, second):
        stats = outcome.stats
        assert stats.jumps > 1000 and stats.jobs > 500  # renders, cases, samples, decisions, saves
        assert stats.late_jobs == 0 and stats.outstanding_at_jumps == 0
        assert sum(outcome.busy_at_jumps) == 0 and len(outcome.busy_at_jumps) == stats.jumps
        assert stats.landings == len(outcome.chunks_sent) and stats.off_time_landings == 0
    # (a) a figure, not a verdict: the wall time of a virtual minute
    for name, outcome in (("first", first), ("second", second)):
        s = outcome.stats
        print(f"{name}: {STORY_S:g} virtual s in {outcome.wall_s:.1f} wall s; {s.jumps} jumps, "
              f"{s.jobs} thread jobs ({s.job_waits} waited for, {s.blocked_s:.2f} s blocked), "
              f"{s.landings} chunks landed, generation {outcome.generation}, {outcome.swaps} swaps, "
              f"cases {outcome.cases}, {len(outcome.motors)} motor actions")
