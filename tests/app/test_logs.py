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
        logging.getLogger("roverd.adapters.link_session").warning("motor link down: %s", "no port")
        logging.getLogger("roverd.adapters.web_remote").debug("not shown below INFO")
    finally:
        logger.handlers[:], logger.level, logger.propagate = saved
    lines = stream.getvalue().splitlines()
    assert len(lines) == 1
    fields = parse_line(lines[0])
    assert fields == {
        "event": "log",
        "level": "warning",
        "logger": "roverd.adapters.link_session",
        "message": "motor link down: no port",
    }
