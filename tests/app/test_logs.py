"""Event logs: adapters' logging records become logfmt event lines."""

from __future__ import annotations

import asyncio
import io
import logging
from pathlib import Path

import pytest
from app_fakes import (
    FakeCamera,
    FakeLink,
    FakeRemote,
    Running,
    feeding,
    make_runtime,
    small_config,
    wait_until,
)

from roverd.app.logs import EventLog, parse_line, route_logging
from roverd.core import remote as rm
from roverd.core.commands import Command


def test_adapter_logging_becomes_one_event_line_each() -> None:
    stream = io.StringIO()
    logger = logging.getLogger("roverd")
    saved = (logger.handlers[:], logger.level, logger.propagate)
    try:
        log = EventLog(stream)
        route_logging(log)
        logging.getLogger("roverd.adapters.motor_link").warning("motor link down: %s", "no port")
        logging.getLogger("roverd.adapters.web_remote").debug("not shown below INFO")
        assert log.flush()  # the writer thread has written what was logged
    finally:
        logger.handlers[:], logger.level, logger.propagate = saved
    lines = stream.getvalue().splitlines()
    assert len(lines) == 1
    fields = parse_line(lines[0])
    assert fields == {
        "event": "log",
        "level": "warning",
        "logger": "roverd.adapters.motor_link",
        "message": "motor link down: no port",
    }


def test_routed_logging_is_rate_limited_per_logger_and_counts_what_it_held_back() -> None:
    import logging

    from roverd.app.logs import ROUTED_LOGGERS, EventLogHandler, MemoryLog

    log = MemoryLog()
    now = [0.0]
    handler = EventLogHandler(log, per_second=5.0, burst=20.0, clock=lambda: now[0])
    flood = logging.getLogger("test.flood")
    flood.handlers[:] = [handler]
    flood.propagate = False
    try:
        for i in range(1000):
            try:
                raise OSError(24, "Too many open files")
            except OSError:
                flood.error("accept failed %d", i, exc_info=True)
        assert len(log.events("log")) == 20  # the burst, then nothing
        now[0] = 1.0
        flood.error("accept failed again")
        last = log.events("log")[-1]
        assert last["suppressed"] == "980" and last["message"] == "accept failed again"
        first = log.events("log")[0]
        assert first["error"] == "OSError: [Errno 24] Too many open files"  # one line, no traceback
        assert all("\n" not in line for line in log.lines)
    finally:
        flood.handlers.clear()
    assert {"asyncio", "websockets", "roverd"} <= set(ROUTED_LOGGERS)


class StalledStream:
    """stdout behind a stalled journald: a write blocks until `release`; a write from the
    thread that logs (the event loop's) is counted instead, so the test fails, not hangs."""

    def __init__(self) -> None:
        import threading

        self.caller = threading.get_ident()
        self.entered = threading.Event()
        self.release = threading.Event()
        self.text = ""
        self.caller_writes = 0

    def write(self, text: str) -> int:
        import threading

        if threading.get_ident() == self.caller:
            self.caller_writes += 1
        else:
            self.entered.set()
            self.release.wait(30.0)
        self.text += text
        return len(text)

    def flush(self) -> None:
        pass


def test_a_stalled_stream_never_blocks_the_caller_and_drops_are_counted() -> None:
    stream = StalledStream()
    log = EventLog(stream, queue_lines=50)  # type: ignore[arg-type]
    log("first", n=0)
    assert stream.caller_writes == 0
    assert stream.entered.wait(10.0)  # the writer thread is stuck in that line's write
    for n in range(1, 81):
        log("line", n=n, text="two words")
    assert stream.caller_writes == 0  # not one line written by the caller
    assert log.dropped == 31  # 50 unwritten lines at most (the stuck one too): 31 dropped, counted
    stream.release.set()
    assert log.flush(10.0)
    fields = [parse_line(line) for line in stream.text.splitlines()]
    assert [f["event"] for f in fields] == ["first"] + ["line"] * 49 + ["log_dropped"]
    assert [f["n"] for f in fields[:50]] == [str(n) for n in range(50)]  # in order, the same format
    assert fields[1]["text"] == "two words"
    assert fields[-1]["lines"] == "31"


def test_debug_lines_reach_the_stream_only_at_the_debug_level() -> None:
    for level, written in (("info", ["kept"]), ("debug", ["step", "kept"])):
        stream, seen = io.StringIO(), list[str]()
        log = EventLog(stream, seen.append, level=level)  # type: ignore[arg-type]
        log("step", level="debug", n=1)
        log("kept", level="warning", n=2)
        assert log.flush(10.0)
        assert [parse_line(x)["event"] for x in stream.getvalue().splitlines()] == written
        assert [parse_line(x)["event"] for x in seen] == ["step", "kept"]  # the sink sees all


@pytest.mark.parametrize("level", ["info", "debug"])
async def test_driving_writes_no_motor_line_per_step_at_the_default_level(tmp_path: Path, level: str) -> None:
    """docs/daemon.md (Logs): a step's drive and its step-end stop are debug lines; a stop
    with another reason (the release) is still written."""
    config = small_config(drive={"step_s": 0.03, "decision_interval_s": 0.05})
    stream, seen = io.StringIO(), list[str]()
    log = EventLog(stream, seen.append, level=level)  # type: ignore[arg-type]
    link, remote, camera = FakeLink(), FakeRemote(), FakeCamera()
    runtime = make_runtime(tmp_path, config, camera=camera, link=link, remotes=[remote], log=log)
    async with feeding(camera), Running(runtime):
        remote.send(rm.Drive(Command.FORWARD, "phone"))
        await wait_until(lambda: sum(c[0] == "drive" for c in link.calls) >= 4, 10.0, "4 steps")
        remote.send(rm.Release("button up"))
        await wait_until(lambda: link.last() == "stop", 10.0, "stopped")
        await asyncio.sleep(0.1)
    assert log.flush(10.0)
    written = [parse_line(x) for x in stream.getvalue().splitlines() if x.startswith("event=motor ")]
    every = [parse_line(x) for x in seen if x.startswith("event=motor ")]
    steps = [f for f in every if f["action"] == "drive" or f.get("reason") == "step end"]
    assert len([f for f in steps if f["action"] == "drive"]) >= 4
    assert all(f["level"] == "debug" for f in steps)
    released = [f for f in written if f["action"] == "stop" and f["reason"].startswith("released")]
    assert released, written
    assert [f for f in written if f in steps] == ([] if level == "info" else steps)
