"""Event logs: adapters' logging records become logfmt event lines."""

from __future__ import annotations

import io
import logging

from roverd.app.logs import EventLog, parse_line, route_logging


def test_adapter_logging_becomes_one_event_line_each() -> None:
    stream = io.StringIO()
    logger = logging.getLogger("roverd")
    saved = (logger.handlers[:], logger.level, logger.propagate)
    try:
        route_logging(EventLog(stream))
        logging.getLogger("roverd.adapters.motor_link").warning("motor link down: %s", "no port")
        logging.getLogger("roverd.adapters.web_remote").debug("not shown below INFO")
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
