"""The phone page in Chromium with a rover the test plays: the page is served by the real
WebRemote (the scripted rover's, for its headers and token), but its websocket is answered here
(Playwright's `route_web_socket`), so a test writes every status, case list and frame the page
gets and reads every message the page sends. Pings are answered; nothing else is.

Statuses have the daemon's keys (roverd/app/daemon/loops/status.py; docs/remote.md), the
picture is the simulator's, and the messages are encoded by roverd.core.remote_codec.
"""

from __future__ import annotations

import base64
import copy
import json
import re
from collections.abc import Callable
from functools import cache
from typing import Any

import numpy as np

from roverd.core.remote import CaseEntry, CasesMessage, FrameNotice, PongMessage
from roverd.core.remote_codec import encode, encode_status

PHONES = {"390x844": (390, 844), "320x568": (320, 568)}


def status_of(**changes: Any) -> dict[str, Any]:
    """A status as the daemon publishes it, with `changes` on top (dicts are merged one level)."""
    status: dict[str, Any] = {
        "mode": "training", "estop": False, "road": 30, "road_capacity": 30,
        "cases": {"F": 25, "L": 25, "R": 25}, "cases_capacity": 25, "cases_min": 10,
        "cases_stored": 75, "cases_excluded": 0, "cases_version": 1, "controller": True,
        "coaching": {"enabled": True, "interventions": 0, "kept": 0, "corrections": 0, "approvals": 0,
                     "coached": {"F": 0, "L": 0, "R": 0}, "per_minute": None, "window_s": 120.0,
                     "rate_span_s": None, "coached_s": 0.0, "trend": [], "trend_from": 0},
        "labels": {"presses_untaught": {}, "presses_untaught_total": 0, "latest_untaught": "",
                   "steps_dropped": {}, "steps_relabelled": 0, "cases_refused": 0},
        "evolution": {"running": False, "generation": 300, "best_fitness": 0.153,
                      "history": [0.4 - 0.0008 * i for i in range(300)], "breaks": [], "error": ""},
        "decision": None, "decision_wait_ms": 0.0, "outputs": [0.0, 0.0, 0.0],
        "link": {"connected": True, "detail": "sim"},
        "camera": {"fps": 10.0, "stale": False, "colours": None},
        "road_colours": None, "colour_warning": "",
        "regions": [[40, 200, 160, 280], [480, 200, 600, 280], [260, 100, 380, 180]],
        "sample_box": [295, 430, 345, 480],
        "faults": {}, "loop_lag_ms": 1.0, "notice": "", "notice_seq": 0, "routine": "",
        "restore_warning": "", "step": {"begun": 0, "command": None, "at": None},
    }
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(status.get(key), dict):
            status[key] = {**status[key], **value}
        else:
            status[key] = value
    return status


@cache
def pictures() -> tuple[bytes, tuple[bytes, ...]]:
    """A camera frame of the simulator's training track (JPEG) and thumbnails along it."""
    import cv2

    from roverd.app.lab.rig import world_for
    from roverd.core.case_frames import thumbnail
    from roverd.sim.render import Renderer
    from roverd.sim.settings import SimConfig
    from roverd.sim.track import builtin_track

    sim = SimConfig()
    world = world_for(builtin_track("training"), sim)
    renderer = Renderer(world, sim)
    frames = [renderer.render(world.track.point_at(0.4 * i), np.random.default_rng(i)) for i in range(12)]
    ok, jpeg = cv2.imencode(".jpg", frames[0], [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    return jpeg.tobytes(), tuple(thumbnail(frame) for frame in frames)


def case_list(n: int, version: int = 1) -> str:
    """A case list of `n` cases, oldest first: demonstrations each way, then coached ones."""
    thumbs = pictures()[1]
    letters = "FLR"
    entries = [
        CaseEntry(serial=i + 1, command=letters[i % 3],
                  source="demonstration" if i < 75 else ("correction", "approval")[i % 2],
                  excluded=False, thumb=base64.b64encode(thumbs[i % len(thumbs)]).decode("ascii"))
        for i in range(n)
    ]
    return encode(CasesMessage(version=version, after=0, cases=entries))


class PlayedRover:
    """The page's websocket answered by the test: `status(...)` sends one, `sent` is what the
    page sent (parsed), in order."""

    def __init__(self, page: Any, status: dict[str, Any] | None = None, cases: int = 0) -> None:
        self.page = page
        self.current = status if status is not None else status_of()
        self.cases = cases
        self.sent: list[dict[str, Any]] = []
        self.ws: Any = None
        self.frames = 0
        self.on_message: Callable[[dict[str, Any]], None] | None = None
        page.route_web_socket(re.compile(r"/ws(\?|$)"), self._connected)

    def _connected(self, ws: Any) -> None:
        self.ws = ws
        ws.on_message(self._from_page)
        self.status()
        self.frame()

    def _from_page(self, raw: str | bytes) -> None:
        message = json.loads(raw)
        self.sent.append(message)
        if message.get("type") == "ping":
            self.ws.send(encode(PongMessage(id=message["id"])))
        elif message.get("type") == "cases" and self.cases:
            self.ws.send(case_list(self.cases, int(self.current.get("cases_version", 1))))
        if self.on_message is not None:
            self.on_message(message)

    def status(self, **changes: Any) -> None:
        """Send a status: the last one with `changes` (kept for the next)."""
        status = copy.deepcopy(self.current)
        for key, value in changes.items():
            merge = isinstance(value, dict) and isinstance(status.get(key), dict)
            status[key] = {**status[key], **value} if merge else value
        self.current = status
        if self.ws is not None:
            self.ws.send(encode_status(self.current, "driver", True, 1))

    def frame(self) -> None:
        """Send the camera frame."""
        jpeg = pictures()[0]
        self.frames += 1
        self.ws.send(encode(FrameNotice(seq=self.frames, size=len(jpeg))))
        self.ws.send(jpeg)

    def types(self) -> list[str]:
        """The types of the messages the page sent, pings left out."""
        return [m.get("type", "?") for m in self.sent if m.get("type") != "ping"]
