"""One gesture script on the phone page in Chromium and on the person's hands (roverd.sim.hands):
the messages the hub gets are the same, in type and order, each within the repeat interval.

The script (one thumb: hold F, release, travel, tap L, travel, hold F; two thumbs: an
overlap; the arrow keys: press the new before the old lifts) is played by the model under
virtual time; its touches are then replayed on the real page, touch by touch at the same
times, as touch events of a touch screen (CDP Input.dispatchTouchEvent, so the page sees
real pointers, pointer capture included) and keys. The page's messages are taken as the
socket sends them (a listener on WebSocket.send and Playwright's framesent, which must agree),
against the scripted rover's real WebRemote and RemoteHub.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from hand_replay import Recorded, Script, replay, replay_touches, run_starts
from test_browser import browser, phone_page, scripted_rover  # noqa: F401  (the fixture)

from roverd.core.commands import Command
from roverd.sim.hands import REPEAT_S, HandParams, Hands, Touch

F, L, R = Command.FORWARD, Command.LEFT, Command.RIGHT
BUTTONS = {F: "#btn-f", L: "#btn-l", R: "#btn-r"}
GAP_S = 0.6  # between two parts of the script
# Fixed draws, every hold ending 50 ms from a repeat, so a repeat is never a matter of luck.
STEADY = {"tap_s": (0.05, 0.05), "travel_s": (0.25, 0.25)}

# Before the page's own script: what the socket sends, and the touches and keys the page's
# handlers see (capture phase, so before the buttons' listeners), with the page's times.
RECORD_JS = """() => {
  window.__sent = [];
  window.__touches = [];
  const send = WebSocket.prototype.send;
  WebSocket.prototype.send = function (data) {
    window.__sent.push([performance.now(), String(data)]);
    return send.call(this, data);
  };
  const KEYS = { ArrowUp: "F", ArrowLeft: "L", ArrowRight: "R" };
  window.addEventListener("pointerdown", (ev) => {
    const b = ev.target.closest ? ev.target.closest("button.drive") : null;
    if (b) window.__touches.push([performance.now(), true, "p" + ev.pointerId, b.dataset.cmd]);
  }, true);
  window.addEventListener("pointerup", (ev) => {
    window.__touches.push([performance.now(), false, "p" + ev.pointerId, ""]);
  }, true);
  for (const type of ["keydown", "keyup"]) {
    window.addEventListener(type, (ev) => {
      if (KEYS[ev.code] && !ev.repeat) {
        window.__touches.push([performance.now(), type === "keydown", "key:" + ev.code, KEYS[ev.code]]);
      }
    }, true);
  }
}"""


async def one_thumb(hands: Hands) -> None:
    await hands.press(F)
    await asyncio.sleep(0.85)
    await hands.press(L, tap=True)  # release F, travel, tap L
    await asyncio.sleep(0.45)
    await hands.press(F)  # travel back, hold F
    await asyncio.sleep(0.65)


async def overlap(hands: Hands) -> None:
    await hands.press(F)
    await asyncio.sleep(0.85)
    await hands.press(L)  # the second thumb (the next key) before the first lifts
    await asyncio.sleep(0.55)
    await hands.press(R, tap=True)
    await asyncio.sleep(0.35)


SCRIPT: list[tuple[HandParams, Script]] = [
    (HandParams(**STEADY), one_thumb),  # type: ignore[arg-type]
    (HandParams(two_thumb_share=1.0, **STEADY), overlap),  # type: ignore[arg-type]
    (HandParams(hands="keys", **STEADY), overlap),  # type: ignore[arg-type]
]


def modelled() -> tuple[Recorded, list[Touch]]:
    """The whole script on the model, its parts one after another GAP_S apart."""
    sent: Recorded = []
    touches: list[Touch] = []
    offset = 0.0
    for params, script in SCRIPT:
        part_sent, part_touches = replay(params, script)
        sent += [(at + offset, what) for at, what in part_sent]
        touches += [Touch(t.at + offset, t.down, t.by, t.command) for t in part_touches]
        offset = max(t.at for t in touches) + GAP_S
    return sent, touches


class TouchScreen:
    """The phone's touch screen and keyboard through CDP: fingers down and up on the buttons."""

    def __init__(self, page: Any) -> None:
        self.page = page
        self.cdp = page.context.new_cdp_session(page)
        self.points: dict[str, dict[str, float]] = {}
        self.ids = 0
        self.centres = {}
        for command, selector in BUTTONS.items():
            box = page.locator(selector).bounding_box()
            assert box is not None
            self.centres[command] = (box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)

    def play(self, touch: Touch) -> None:
        if touch.by.startswith("key:"):
            key = touch.by.removeprefix("key:")
            self.page.keyboard.down(key) if touch.down else self.page.keyboard.up(key)
            return
        if touch.down:
            x, y = self.centres[touch.command]
            self.ids += 1
            self.points[touch.by] = {"x": x, "y": y, "id": self.ids}  # the points down stay listed
        else:
            lifted = self.points.pop(touch.by)
            self.cdp.send("Input.dispatchTouchEvent", {"type": "touchEnd", "touchPoints": [lifted]})
            return
        points = list(self.points.values())
        self.cdp.send("Input.dispatchTouchEvent", {"type": "touchStart", "touchPoints": points})


def drive_messages(sent: list[tuple[float, str]], origin_ms: float) -> Recorded:
    """The page's drive and release messages, times in seconds from `origin_ms`."""
    out: Recorded = []
    for at_ms, data in sent:
        message = json.loads(data)
        if message["type"] in ("drive", "release"):
            out.append(((at_ms - origin_ms) / 1000, message.get("command", "release")))
    return out


def page_touches(seen: list[tuple[float, bool, str, str]]) -> list[Touch]:
    """The touches the page's handlers saw, times in seconds from the first; a lift is of the
    button its finger went down on (pointers seen only lifting are dropped)."""
    origin, under, out = seen[0][0], {}, []
    for at_ms, down, by, letter in seen:
        if down:
            under[by] = Command.from_letter(letter)
        if by in under:
            out.append(Touch((at_ms - origin) / 1000, down, by, under[by]))
    return out


def same_fingers(script: list[Touch], page: list[Touch]) -> bool:
    """Whether the page saw the script's touches in order, contact for contact (the page
    names each contact by its own pointer id, a new one every time a finger comes down)."""
    if len(script) != len(page):
        return False
    contact: dict[str, str] = {}
    for s, p in zip(script, page, strict=True):
        if (s.down, s.command) != (p.down, p.command):
            return False
        if s.down:
            contact[s.by] = p.by
        elif contact.get(s.by) != p.by:
            return False
    return True


def runs(sent: Recorded) -> list[str]:
    return [what for _at, what in run_starts(sent)]


def run_lateness(sent: Recorded) -> list[float]:
    """Per run of `run_lengths`, the seconds its repeats came later than every REPEAT_S."""
    late: list[float] = []
    for i, (at, what) in enumerate(sent):
        if i and sent[i - 1][1] == what != "release":
            late[-1] += max(0.0, at - sent[i - 1][0] - REPEAT_S)
        else:
            late.append(0.0)
    return late


def run_lengths(sent: Recorded) -> list[int]:
    """How many messages each run of `run_starts` collapsed (1 for a release)."""
    lengths: list[int] = []
    for i, (_at, what) in enumerate(sent):
        if i and sent[i - 1][1] == what != "release":
            lengths[-1] += 1
        else:
            lengths.append(1)
    return lengths


def test_the_page_and_the_model_send_the_same_for_one_gesture_script(tmp_path: Path, browser: Any) -> None:  # noqa: F811
    with ThreadPoolExecutor(1) as thread:  # Playwright's sync API runs a loop in this one
        model, touches = thread.submit(modelled).result()
    assert [w for _at, w in model].count("release") == 5  # one thumb: three; each overlap: one
    process = scripted_rover(tmp_path / "state")
    try:
        base, token = process.url()
        page = phone_page(browser)
        frames: list[str] = []
        page.on("websocket", lambda ws: ws.on("framesent", lambda payload: frames.append(str(payload))))
        page.add_init_script(f"({RECORD_JS})()")
        page.goto(f"{base}/?token={token}")
        page.wait_for_selector('#role[data-role="driver"]', timeout=20_000)
        page.locator("#btn-f").scroll_into_view_if_needed()
        screen = TouchScreen(page)
        start = time.monotonic()
        for touch in touches:
            time.sleep(max(0.0, start + touch.at - time.monotonic()))
            screen.play(touch)
        page.wait_for_timeout(500)
        sent = page.evaluate("() => window.__sent")
        seen = page.evaluate("() => window.__touches")
    finally:
        process.stop()
    touched = page_touches(seen)
    assert same_fingers(touches, touched), touched  # the page saw the script
    on_page = drive_messages(sent, seen[0][0])
    # every release of the script is a finger lifted: the page says so (`up`, whole steps)
    releases = [json.loads(data) for _at, data in sent if json.loads(data)["type"] == "release"]
    assert releases and all(r.get("up") is True for r in releases), releases
    # The gesture's messages: the model's and the page's the same, repeats aside (their
    # number depends on when the touches really came)...
    assert runs(on_page) == runs(model), (on_page, model)
    # ...and, for the touches as the page saw them, the model's messages are the page's:
    # each gesture message (a run's first drive, a release) in order and within a repeat
    # interval of the model's; each run repeated as often, give or take the one repeat that
    # a page timer a little late, or a release just after a repeat was due, moves across
    # the release (the page's setInterval is not the model's exact 100 ms)
    with ThreadPoolExecutor(1) as thread:
        expected = thread.submit(replay_touches, HandParams(), touched).result()
    page_starts, model_starts = run_starts(on_page), run_starts(expected)
    assert [w for _at, w in page_starts] == [w for _at, w in model_starts], (on_page, expected)
    for (at_page, what), (at_model, _what) in zip(page_starts, model_starts, strict=True):
        assert abs(at_page - at_model) < REPEAT_S, (what, at_page, at_model)
    # a page timer that ran late (a loaded machine) fits fewer repeats in a hold: each run
    # may lose, beyond that one, the repeats its own measured lateness accounts for
    late = run_lateness(on_page)
    for page_run, model_run, lost in zip(run_lengths(on_page), run_lengths(expected), late, strict=True):
        allowed = 1 + math.ceil(lost / REPEAT_S)
        assert -allowed <= page_run - model_run <= 1, (run_lengths(on_page), run_lengths(expected), late)
    sent_data = [data for _at, data in sent]
    assert [f for f in frames if f in sent_data] == sent_data  # what left the page is what was recorded


def test_only_a_lifted_finger_or_key_is_a_let_go(tmp_path: Path, browser: Any) -> None:  # noqa: F811
    """With whole steps only a lift lets a press's first step end on time: a key let go of
    sends `release` with `up`, the window lost while a key is held sends it without."""
    process = scripted_rover(tmp_path / "state")
    try:
        base, token = process.url()
        page = phone_page(browser)
        page.add_init_script(f"({RECORD_JS})()")
        page.goto(f"{base}/?token={token}")
        page.wait_for_selector('#role[data-role="driver"]', timeout=20_000)
        page.keyboard.down("ArrowUp")
        page.keyboard.up("ArrowUp")
        page.keyboard.down("ArrowLeft")
        page.evaluate("() => window.dispatchEvent(new Event('blur'))")
        page.keyboard.up("ArrowLeft")  # (the page holds nothing any more: no second release)
        page.wait_for_timeout(300)
        sent = page.evaluate("() => window.__sent")
    finally:
        process.stop()
    messages = [json.loads(data) for _at, data in sent]
    drives_and_releases: list[tuple[str, str | None, bool | None]] = []
    for m in messages:  # a hold's repeats (however many the machine's load let in) count once
        entry = (m["type"], m.get("command"), m.get("up"))
        if m["type"] in ("drive", "release") and entry not in drives_and_releases[-1:]:
            drives_and_releases.append(entry)
    assert drives_and_releases == [("drive", "F", None), ("release", None, True),
                                   ("drive", "L", None), ("release", None, None)], drives_and_releases
