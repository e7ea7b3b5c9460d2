"""`roverd run --sim` under floods from paired clients, over its real websocket.

Four watchers at their rate limit and a STOP flood must not stall the loop, must not flood the
log, must not delay another client's ping, and the driver's dead-man must still stop the rover
on time. Timing is judged against the loop's own baseline, measured in the same run before
any flood: the daemon's own loop lag (its status's `loop_lag_ms`) and a pinging client's round
trips. A loaded machine widens the allowance; a loop that stalls under the flood fails.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from waiting import PATIENCE, wait_until

from roverd.app.logs import parse_line
from roverd.bench.daemon_process import Pinger, listening_url, socket_uri

pytestmark = pytest.mark.timeout(60 * PATIENCE)  # a hang guard, stretched as every wait
HOLD_TIMEOUT_S = 0.3  # the shipped [remote] hold_timeout_s


class Daemon:
    """`roverd run --sim` with every stdout line kept with the time it was read."""

    def __init__(self, state: Path) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop("NOTIFY_SOCKET", None)
        self.process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "roverd.app.cli",
                "run",
                "--sim",
                "--state-dir",
                str(state),
                "--port",
                "0",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            env=env,
            cwd=state,
        )
        self.state = state
        self.lines: list[tuple[float, dict[str, str]]] = []
        self.url = ""
        self._listening = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()
        assert self._listening.wait(60), "the daemon never listened"

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            fields = parse_line(line) if line.startswith("event=") else {}
            self.lines.append((time.monotonic(), fields))
            if fields.get("event") == "listening":
                self.url = listening_url(fields, self.state)  # the log never carries the token
                self._listening.set()

    def events(self, name: str, after: float = 0.0) -> list[tuple[float, dict[str, str]]]:
        return [(t, f) for t, f in list(self.lines) if f.get("event") == name and t >= after]

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


def repeated_stops(daemon: Daemon) -> int:
    """The STOPs that found the e-stop latched, as the daemon's newest `stop_repeated` line counts
    them (its running `total`: a line the log dropped loses no count)."""
    return max((int(f["total"]) for _, f in daemon.events("stop_repeated")), default=0)


def lines_dropped(daemon: Daemon) -> int:
    """The log lines the daemon dropped because its output stalled (this test's reader was slow)."""
    return sum(int(f["lines"]) for _, f in daemon.events("log_dropped"))


async def _client(url: str):  # type: ignore[no-untyped-def]
    from websockets.asyncio.client import connect

    return await connect(socket_uri(url), max_queue=None)


async def _drain(ws, lags: list[tuple[float, float]] | None = None) -> None:  # type: ignore[no-untyped-def]
    """Read everything the server sends (statuses, frames, refusals) until the socket closes;
    into `lags`, each status's time and the worst loop lag the daemon measured (s, 5 s back)."""
    from websockets.exceptions import ConnectionClosed

    with contextlib.suppress(ConnectionClosed):
        while True:
            raw = await ws.recv()
            if lags is not None and isinstance(raw, str) and raw.startswith('{"v":1,"type":"status"'):
                lag = json.loads(raw)["status"].get("loop_lag_ms") or {}
                lags.append((time.monotonic(), float(lag.get("max", 0.0)) / 1000.0))


async def _watch_and_flood(ws, per_s: float, seconds: float) -> None:  # type: ignore[no-untyped-def]
    """A watcher sending drive presses it may not make, just within its rate limit."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        await ws.send(json.dumps({"v": 1, "type": "drive", "command": "F"}))
        await asyncio.sleep(1.0 / per_s)


async def _scenario(daemon: Daemon) -> dict[str, float]:
    driver = await _client(daemon.url)
    watchers = [await _client(daemon.url) for _ in range(4)]
    flooder = await _client(daemon.url)
    pinger = Pinger(daemon.url)
    lags: list[tuple[float, float]] = []
    drains = [asyncio.create_task(_drain(driver, lags))]
    drains += [asyncio.create_task(_drain(ws)) for ws in (*watchers, flooder)]
    try:
        await driver.send(json.dumps({"v": 1, "type": "claim"}))
        baseline_start = time.monotonic()
        await asyncio.sleep(1.5)  # the baseline: the daemon and this client with no flood
        baseline_end = time.monotonic()
        # the daemon's own worst lag of the 5 s before (its start-up's last seconds, the
        # connections, the claim, the quiet baseline): what this machine does with no flood
        loop_lag = max((lag for t, lag in lags if t <= baseline_end), default=0.0)
        floods = [asyncio.create_task(_watch_and_flood(ws, 35.0, 3.0)) for ws in watchers]
        for _ in range(20):  # hold forward for 2 s while the watchers flood
            await driver.send(json.dumps({"v": 1, "type": "drive", "command": "F"}))
            await asyncio.sleep(0.1)
        last_repeat = time.monotonic()
        await asyncio.sleep(1.0)
        await asyncio.gather(*floods)
        # then one client sends 20,000 STOPs as fast as it can
        stop_flood_start = time.monotonic()
        for _ in range(20_000):
            await flooder.send(json.dumps({"v": 1, "type": "stop"}))
        # every STOP counted before the clients close: a loaded machine counts them later; unless
        # the daemon dropped log lines (a stalled reader), when the newest count may never be said
        await wait_until(lambda: repeated_stops(daemon) >= 19_999 or lines_dropped(daemon) > 0, 10.0,
                         "19,999 repeated STOPs counted")
        await asyncio.sleep(1.0)
        flood_end = time.monotonic()
        await asyncio.sleep(1.5)  # a second baseline, after the flood: the load may have changed
        return {
            "last_repeat": last_repeat,
            "stop_flood_start": stop_flood_start,
            "baseline_ping_s": pinger.worst(baseline_start, baseline_end),
            "baseline_loop_lag_s": loop_lag,
            "flood_ping_s": pinger.worst(stop_flood_start, flood_end),
            "after_ping_s": pinger.worst(flood_end + 0.5, time.monotonic()),
            "baseline_start": baseline_start,
            "baseline_end": baseline_end,
            "flood_end": flood_end,
        }
    finally:
        pinger.stop()
        for ws in (driver, *watchers, flooder):
            await ws.close()
        for task in drains:
            task.cancel()


FLOOD_ALLOWANCE_S = 0.25
"""What a flood may add to the worst lag or ping of the quiet baseline: the watchdog's lag
limit. This test runs the flooding client on the same 2 cores as the daemon, so a loaded
machine stretches every figure; the bound that the loop itself keeps (how many messages it
handles between two turns) is held exactly by tests/web/test_read_budget.py, and `roverd
bench` reports the ping under a flood as a figure."""


def test_floods_from_paired_clients_neither_stall_the_loop_nor_delay_the_dead_man(tmp_path: Path) -> None:
    daemon = Daemon(tmp_path)
    try:
        marks = asyncio.run(_scenario(daemon))
    finally:
        daemon.stop()
    # the dead-man released the driver's hold and the motors stopped on time
    stops = [
        t
        for t, f in daemon.events("motor", after=marks["last_repeat"])
        if f.get("action") == "stop" and "released" in f.get("reason", "")
    ]
    assert stops, "the dead-man never stopped the motors"
    # 20,000 STOPs: the first latched the e-stop; the rest did nothing and cost a few lines
    after_flood = [f for t, f in list(daemon.lines) if t >= marks["stop_flood_start"]]
    assert len(after_flood) < 200
    assert repeated_stops(daemon) <= 19_999
    if not lines_dropped(daemon):  # every line said: the count is exact
        assert repeated_stops(daemon) == 19_999
    # Timing, against the quiet baseline before any flood: the daemon's own worst loop lag
    # and the pinging client's worst round trip (which adds this process's own delays).
    baseline = max(marks["baseline_ping_s"], marks["baseline_loop_lag_s"])
    print(f"baseline: loop lag {marks['baseline_loop_lag_s'] * 1000:.1f} ms, "
          f"ping {marks['baseline_ping_s'] * 1000:.1f} ms; under the STOP flood ping "
          f"{marks['flood_ping_s'] * 1000:.1f} ms, after it {marks['after_ping_s'] * 1000:.1f} ms")
    allowed = baseline + FLOOD_ALLOWANCE_S
    # no watchdog miss under the floods (or after them) beyond what the quiet loop lags
    stalls = [
        (round(t - marks["baseline_end"], 3), float(f["lag_s"]))
        for t, f in daemon.events("watchdog_miss", marks["baseline_end"])
        if float(f["lag_s"]) > allowed
    ]
    assert not stalls, f"the loop stalled under the flood (s after the baseline, lag s): {stalls}; {marks}"
    assert stops[0] - marks["last_repeat"] < HOLD_TIMEOUT_S + 0.05 + allowed, marks
    assert marks["flood_ping_s"] <= allowed, marks
    assert marks["after_ping_s"] <= allowed, marks  # no backlog of STOPs left to work through


async def _record_cases(daemon: Daemon, presses: int) -> None:
    ws = await _client(daemon.url)
    drain = asyncio.create_task(_drain(ws))
    try:
        await ws.send(json.dumps({"v": 1, "type": "claim"}))
        await ws.send(json.dumps({"v": 1, "type": "mode", "mode": "training"}))
        await asyncio.sleep(0.5)
        for i in range(presses):
            recorded = len(daemon.events("case"))
            await ws.send(json.dumps({"v": 1, "type": "drive", "command": "FLR"[i % 3]}))
            await asyncio.sleep(0.05)
            await ws.send(json.dumps({"v": 1, "type": "release"}))
            deadline = time.monotonic() + 3.0 * PATIENCE  # a guard, not a property
            while len(daemon.events("case")) <= recorded and time.monotonic() < deadline:
                await asyncio.sleep(0.02)
            await asyncio.sleep(0.5)  # the next step may start one decision interval later
    finally:
        await ws.close()
        drain.cancel()


def test_sigterm_right_after_recording_keeps_every_case(tmp_path: Path) -> None:
    from roverd.app.logs import MemoryLog
    from roverd.app.state.persistence import StateStore

    daemon = Daemon(tmp_path)
    try:
        asyncio.run(_record_cases(daemon, 12))
        recorded = len(daemon.events("case"))
        daemon.process.terminate()  # SIGTERM at once: the last case is younger than save_delay_s
        assert daemon.process.wait(timeout=20) == 0
    finally:
        daemon.stop()
    assert recorded >= 12
    store = StateStore(tmp_path, MemoryLog())
    cases = store.load_cases(15, 10, "spread", 40)
    assert len(cases) == recorded
