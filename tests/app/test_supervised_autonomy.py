"""Supervised autonomy in the daemon: Autonomous needs a person watching, through the real hub
and over the real websocket; and STOP reaches the motors before the event queue."""

from __future__ import annotations

import asyncio
import itertools
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from app_fakes import (
    FakeCamera,
    FakeLink,
    Running,
    feeding,
    make_runtime,
    memory_log,
    small_config,
    wait_until,
)

from roverd.app.daemon.runtime import Runtime
from roverd.core import mode_events as ev
from roverd.core.commands import Command
from roverd.core.controller import Decider
from roverd.core.remote import (
    ClaimMessage,
    ClientMessage,
    DriveMessage,
    ModeMessage,
    PingMessage,
    ReleaseMessage,
    ResetMessage,
    ServerMessage,
    StopMessage,
)
from roverd.ports import RemoteHub

pytestmark = pytest.mark.timeout(60)
TIMEOUT_S = 0.4  # [remote] autonomy_timeout_s under test
CONFIG = small_config(remote={"autonomy_timeout_s": TIMEOUT_S, "frame_rate": 5.0})


class _SteadyController:
    """A controller that always says forward (what is under test is who watches)."""

    fitness = 0.5
    boxes = np.zeros((0, 4), np.int32)

    def outputs(self, image: object) -> object:
        return np.array([0.9, 0.1, 0.1])

    def road_ahead(self, image: object) -> float:
        return 0.95  # the felt straight ahead (the roverd profile's turn_until_road reads it)

    def decider(
        self, hysteresis: float = 0.0, reversal_forward: bool = False, reversal_every: int = 1,
        turn_until_road: float = 0.0, turn_until_road_steps: int = 12,
        turn_until_road_starts: bool = False,
    ) -> Decider:
        return Decider(self, hysteresis, reversal_forward, reversal_every,  # type: ignore[arg-type]
                       turn_until_road, turn_until_road_steps, turn_until_road_starts)


class HubRemote:
    """A remote whose clients the test drives by hand through the runtime's real hub."""

    def __init__(self) -> None:
        self.hub: RemoteHub | None = None
        self.ready = asyncio.Event()
        self.replies: dict[str, list[ServerMessage]] = {}

    async def run(self, hub: RemoteHub) -> None:
        self.hub = hub
        self.ready.set()
        await asyncio.Event().wait()

    def publish_status(self, status: dict[str, object]) -> None:
        pass

    def publish_frame(self, jpeg: bytes, camera: int = -1) -> None:
        pass

    def connect(self, client: str) -> None:
        assert self.hub is not None
        self.hub.connect(client, self.replies.setdefault(client, []).append)

    def send(self, client: str, message: ClientMessage) -> None:
        assert self.hub is not None
        self.hub.receive(client, message)

    async def ping_every(self, client: str, seconds: float) -> None:
        """`client` pings every `seconds`, as the page does while it is shown."""
        for i in itertools.count(1):
            self.send(client, PingMessage(id=i))
            await asyncio.sleep(seconds)

    def drive_autonomously(self, client: str) -> None:
        """`client` connects, takes the wheel and asks for Autonomous."""
        self.connect(client)
        self.send(client, ClaimMessage())
        self.send(client, ModeMessage(mode="autonomous"))


def drives(link: FakeLink, after: float = 0.0) -> int:
    return sum(1 for c in link.calls if c[0] == "drive" and c[3] >= after)


def autonomous_runtime(tmp_path: Path, remote: object) -> tuple[Runtime, FakeCamera, FakeLink]:
    camera, link = FakeCamera(), FakeLink()
    runtime = make_runtime(tmp_path, CONFIG, camera, link, [remote])  # type: ignore[list-item]
    runtime.state.controller = _SteadyController()  # type: ignore[assignment]
    runtime.machine.has_controller = True
    return runtime, camera, link


def mode_changes(runtime: Runtime) -> list[dict[str, str]]:
    return memory_log(runtime).events("mode")


def measured_lag(runtime: Runtime) -> float:
    """The worst lag the safety loop saw, plus one of its intervals (a stall between two
    samples is seen only at the next one)."""
    worst = max((lag for _, lag in runtime.safety.lags), default=0.0)
    return worst + CONFIG.runtime.watchdog_interval_s


async def test_autonomous_stops_when_the_last_page_leaves_and_resumes_only_when_asked(tmp_path: Path) -> None:
    remote = HubRemote()
    runtime, camera, link = autonomous_runtime(tmp_path, remote)
    async with Running(runtime), feeding(camera):
        remote.drive_autonomously("web-1")
        # the page pings while it is open (else a loaded machine may find it silent first)
        pinging = asyncio.create_task(remote.ping_every("web-1", TIMEOUT_S / 4))
        await wait_until(lambda: drives(link) >= 3, 5.0, "autonomous drives")
        pinging.cancel()
        left = time.monotonic()
        assert remote.hub is not None
        remote.hub.disconnect("web-1")
        await wait_until(lambda: runtime.machine.mode is ev.Mode.IDLE, 5.0, "idle")
        stopped = time.monotonic()
        change = mode_changes(runtime)[-1]
        assert change["old"] == "autonomous" and "nobody watching" in change["reason"]
        assert "web-1 left" in runtime.state.notice
        assert link.last() == "stop"
        assert stopped - left <= measured_lag(runtime) + CONFIG.drive.decision_interval_s
        # A page coming back watches, but the rover drives itself only when asked again.
        quiet_since = time.monotonic()
        remote.connect("web-2")
        for _ in range(6):
            remote.send("web-2", PingMessage(id=1))
            await asyncio.sleep(CONFIG.drive.decision_interval_s)
        assert drives(link, quiet_since) == 0 and runtime.machine.mode is ev.Mode.IDLE
        remote.send("web-2", ClaimMessage())
        remote.send("web-2", ModeMessage(mode="autonomous"))
        await wait_until(lambda: drives(link, quiet_since) >= 2, 5.0, "driving again when asked")


async def test_a_silent_page_stops_autonomy_after_the_timeout_and_a_pinging_one_does_not(
    tmp_path: Path,
) -> None:
    remote = HubRemote()
    runtime, camera, link = autonomous_runtime(tmp_path, remote)
    async with Running(runtime), feeding(camera):
        remote.drive_autonomously("web-1")
        # pinging every quarter of the timeout for three timeouts: it goes on driving
        last_heard = 0.0
        for _ in range(12):
            remote.send("web-1", PingMessage(id=1))
            last_heard = time.monotonic()
            await asyncio.sleep(TIMEOUT_S / 4)
        assert runtime.machine.mode is ev.Mode.AUTONOMOUS and drives(link) >= 3
        await wait_until(lambda: runtime.machine.mode is ev.Mode.IDLE, 5.0, "idle after silence")
        stopped = time.monotonic()
        assert stopped - last_heard >= TIMEOUT_S - 0.01  # never before the timeout
        assert stopped - last_heard <= TIMEOUT_S + measured_lag(runtime) + CONFIG.drive.decision_interval_s
        assert "no client heard" in mode_changes(runtime)[-1]["reason"]
        after = time.monotonic()
        await asyncio.sleep(3 * CONFIG.drive.decision_interval_s)
        assert drives(link, after) == 0
        # asking for Autonomous while nobody watches is refused with the reason
        remote.send("web-1", ModeMessage(mode="autonomous"))  # heard again: watched again
        await wait_until(lambda: runtime.machine.mode is ev.Mode.AUTONOMOUS, 5.0, "autonomous again")


async def test_a_stop_reaches_the_link_before_the_control_loop_serves_it(tmp_path: Path) -> None:
    remote = HubRemote()
    runtime, camera, link = autonomous_runtime(tmp_path, remote)
    async with Running(runtime), feeding(camera):
        remote.connect("web-1")
        await wait_until(lambda: runtime.machine.watched, 2.0, "watched")
        queued = runtime.events.qsize()
        remote.send("web-1", StopMessage())
        # synchronously, before any task ran: the e-stop went out and one StopPressed waits
        assert link.last() == "estop"
        assert runtime.events.qsize() == queued + 1
        for _ in range(1000):  # a flood queues nothing more
            remote.send("web-1", StopMessage())
        assert runtime.events.qsize() == queued + 1
        assert sum(1 for c in link.calls if c[0] == "estop") == 1  # it worked: not resent
        await wait_until(lambda: runtime.machine.estop, 2.0, "latched")
        assert runtime.motors.coalesced_stops == 1000


async def test_no_drive_goes_out_between_an_out_of_band_stop_and_its_latch(tmp_path: Path) -> None:
    remote = HubRemote()
    runtime, camera, link = autonomous_runtime(tmp_path, remote)
    async with Running(runtime), feeding(camera):
        remote.drive_autonomously("web-1")
        await wait_until(lambda: drives(link) >= 2, 5.0, "autonomous drives")
        # a decision already on its way when the STOP arrives must not drive
        runtime.machine.awaiting_decision = True
        remote.send("web-1", StopMessage())
        stop_at = link.calls[-1][3]
        await runtime.control.serve(ev.Decided(Command.FORWARD))
        assert drives(link, stop_at) == 0
        await wait_until(lambda: runtime.machine.estop, 2.0, "latched")
        # Reset lifts the halt: manual driving works again
        remote.send("web-1", ResetMessage())
        await wait_until(lambda: runtime.machine.mode is ev.Mode.IDLE, 2.0, "reset")
        assert not runtime.motors.halted
        remote.send("web-1", DriveMessage(command="F"))
        await wait_until(lambda: drives(link, stop_at) >= 1, 2.0, "driving after the reset")


async def test_a_stop_after_a_queued_reset_latches_again(tmp_path: Path) -> None:
    remote = HubRemote()
    runtime, camera, _link = autonomous_runtime(tmp_path, remote)
    async with Running(runtime), feeding(camera):
        remote.connect("web-1")
        remote.send("web-1", ClaimMessage())
        # STOP, reset, STOP before the control loop serves any of them: latched at the end
        remote.send("web-1", StopMessage())
        remote.send("web-1", ResetMessage())
        remote.send("web-1", StopMessage())
        await wait_until(lambda: len(mode_changes(runtime)) >= 3, 2.0, "estop, idle, estop")
        assert runtime.machine.estop and runtime.motors.halted


# --------------------------------------------------------------------------- the real websocket


async def _page(port: int, token: str) -> object:
    from websockets.asyncio.client import connect

    return await connect(f"ws://127.0.0.1:{port}/ws?token={token}", max_queue=None)


async def _drain(ws: object) -> None:
    from websockets.exceptions import ConnectionClosed

    try:
        while True:
            await ws.recv()  # type: ignore[attr-defined]
    except ConnectionClosed:
        return


async def _until_driving(ws: object, link: FakeLink, keep_alive: Callable[[], object]) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + 5.0
    while drives(link) < 3:
        assert loop.time() < end, "no autonomous drives over the websocket"
        await keep_alive()  # type: ignore[misc]
        await asyncio.sleep(0.05)


@pytest.mark.parametrize("leaving", ["closes the page", "falls silent"])
async def test_over_the_websocket_a_page_that_leaves_stops_autonomy(tmp_path: Path, leaving: str) -> None:
    from roverd.adapters.web_remote import WebRemote

    token = "t" * 24
    config = CONFIG.remote.model_copy(update={"host": "127.0.0.1", "port": 0})
    web = WebRemote(config, token)
    runtime, camera, link = autonomous_runtime(tmp_path, web)
    async with Running(runtime), feeding(camera):
        assert web.port is not None
        ws = await _page(web.port, token)
        reader = asyncio.create_task(_drain(ws))

        async def ping() -> None:
            await ws.send(json.dumps({"v": 1, "type": "ping", "id": 1}))  # type: ignore[attr-defined]

        await ws.send(json.dumps({"v": 1, "type": "claim"}))  # type: ignore[attr-defined]
        await ws.send(json.dumps({"v": 1, "type": "mode", "mode": "autonomous"}))  # type: ignore[attr-defined]
        await _until_driving(ws, link, ping)
        if leaving == "closes the page":
            await ws.close()  # type: ignore[attr-defined]
        await wait_until(lambda: runtime.machine.mode is ev.Mode.IDLE, 5.0, "idle")
        reason = mode_changes(runtime)[-1]["reason"]
        assert ("left" if leaving == "closes the page" else "no client heard") in reason
        after = time.monotonic()
        await asyncio.sleep(3 * CONFIG.drive.decision_interval_s)
        assert drives(link, after) == 0
        await ws.close()  # type: ignore[attr-defined]
        reader.cancel()


# --------------------------------------------------------------------------- honest coaching labels


async def test_coaching_labels_wait_for_the_person_and_store_the_frame_decided_on(tmp_path: Path) -> None:
    config = small_config(
        remote={"autonomy_timeout_s": 5.0},
        # the shipped step timing, and a press lag a little short of two decision intervals:
        # a press relabels the decision under way and the one before it, however late a
        # loaded machine hands the press over (up to 0.4 s)
        drive={"step_s": 0.3, "turn_step_s": 0.15, "decision_interval_s": 0.5},
        learning={"coaching": True, "approval_window_s": 30.0, "approval_margin_s": 0.3,
                  "press_lag_s": 0.9},
    )
    camera, link, remote = FakeCamera(), FakeLink(), HubRemote()
    runtime = make_runtime(tmp_path, config, camera, link, [remote])
    runtime.state.controller = _SteadyController()  # type: ignore[assignment]
    runtime.machine.has_controller = True
    decided: list[tuple[float, int | None]] = []
    put = runtime.events.put_nowait

    def watching_decisions(item: object) -> None:
        if isinstance(item, ev.Decided):
            decided.append((asyncio.get_running_loop().time(), item.frame_seq))
        put(item)  # type: ignore[arg-type]

    runtime.events.put_nowait = watching_decisions  # type: ignore[method-assign]
    log = memory_log(runtime)

    def cases(kind: str) -> list[dict[str, str]]:
        return [e for e in log.events("case") if e["kind"] == kind]

    async with Running(runtime), feeding(camera):
        remote.drive_autonomously("web-1")
        remote.send("web-1", DriveMessage(command="L"))  # a correction opens the approval window
        remote.send("web-1", ReleaseMessage())
        # (the correction's own case waits the press lag: it may come after the approvals)
        await wait_until(lambda: len(cases("approval")) >= 2 and len(cases("correction")) == 1, 5.0,
                         "approvals and the first correction")
        interval, margin = config.drive.decision_interval_s, 0.3
        for approval in cases("approval"):
            seq = int(approval["frame"])
            at = next(t for t, s in decided if s == seq)  # it is the frame a decision was made on
            assert seq < camera.latest().seq  # type: ignore[union-attr]  # an older frame than the newest
            assert at + interval + margin <= asyncio.get_running_loop().time()
        # A press in the middle of a step objects to its decision: no approval of that frame,
        # and the correction is stored with it.
        await wait_until(lambda: runtime.machine.motion is not None, 5.0, "a controller step")
        objected = decided[-1][1]
        approvals_before = len(cases("approval"))
        corrections_before = len(cases("correction"))
        remote.send("web-1", DriveMessage(command="R"))  # held until its first step is stored
        await wait_until(lambda: str(objected) in [e["frame"] for e in cases("correction")], 5.0,
                         "the correction of the decision under way")
        remote.send("web-1", ReleaseMessage())
        # the decision under way began within the press lag: relabelled with the press, as
        # is the one before it
        relabelled = cases("correction")[corrections_before:]
        assert {e["command"] for e in relabelled} == {"R"}
        await asyncio.sleep(3 * (interval + margin))
        assert str(objected) not in [e["frame"] for e in cases("approval")[approvals_before:]]
