"""In Chromium at 390 x 844, against `roverd run --sim`: the rover asks for help through the real
page. With a controller restored from the state directory and every decision unsure
(`ask_threshold = 1`), Auto stands the rover still and the page shows "Not sure here: show
me" with the unsure mark; a press answers it and the daemon stores a case of kind `asked`;
"Go on" (naming a camera frame the page showed) stores an approval of the rover's command."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_browser import TEST_CONFIG, Daemon, _require_chromium, browser, hold, phone_page  # noqa: F401

from roverd.core.controller import Controller
from roverd.core.net import n_weights
from roverd.core.regions import RegionLayout
from roverd.core.vision import RoadLibrary

# every decision is less sure than 1 by its margin: the rover asks before each step
ASKING = TEST_CONFIG + """
[learning]
ask_for_help = true
ask_signal = "margin"
ask_threshold = 1.0
"""


def _controller() -> Controller:
    library = RoadLibrary()
    library.add_patch(np.full((50, 50, 3), (200, 150, 70), np.uint8))
    rng = np.random.default_rng(5)
    return Controller(RegionLayout.parse("fixed1"), np.array([10, 15]), rng.normal(0, 0.1, n_weights(1)),
                      library, 0.5)


@pytest.fixture
def asking_daemon(tmp_path: Path) -> Iterator[Daemon]:
    _require_chromium()
    state = tmp_path / "state"
    state.mkdir()
    (state / "controller.json").write_text(_controller().to_json(), encoding="utf-8")
    config = tmp_path / "asking.toml"
    config.write_text(ASKING, encoding="utf-8")
    argv = [sys.executable, "-m", "roverd.app.cli", "run", "--sim", "--port", "0",
            "--state-dir", str(state), "--config", str(config)]
    process = Daemon(argv, state)
    try:
        yield process
    finally:
        process.stop()


def _logged(daemon: Daemon, *parts: str, after: int = 0, timeout: float = 15.0) -> str:
    """The first log line from index `after` on holding every part; AssertionError on timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in daemon.lines[after:]:
            if all(part in line for part in parts):
                return line
        time.sleep(0.1)
    raise AssertionError(f"no log line with {parts}:\n" + "\n".join(daemon.lines[-30:]))


def test_the_rover_asks_and_the_page_answers(asking_daemon: Daemon, browser: Any) -> None:  # noqa: F811
    daemon = asking_daemon
    base, token = daemon.url()
    page = phone_page(browser)
    page.goto(f"{base}/?token={token}")
    page.wait_for_selector('#conn[data-state="open"]', timeout=20_000)
    page.wait_for_selector('#role[data-role="driver"]', timeout=10_000)
    page.click('button.mode[data-mode="autonomous"]')
    page.wait_for_selector('body[data-mode="autonomous"]', timeout=10_000)

    # the rover asks: it stands, the page shows the question and the unsure mark
    asked = _logged(daemon, "event=asked")
    page.wait_for_selector("#question:not(.hidden)", timeout=10_000)
    assert "Not sure here: show me" in page.locator("#question-text").inner_text()
    assert page.locator("#sure").get_attribute("data-sure") == "false"
    assert page.locator("#sure").inner_text() == "unsure"
    frame = asked.split("frame=")[1].split()[0]

    # a press answers it: the frame asked about is stored as an `asked` case
    mark = len(daemon.lines)
    page.locator("#btn-l").scroll_into_view_if_needed()  # the question may push the pad down
    hold(page, "#btn-l")
    page.wait_for_timeout(300)
    page.mouse.up()
    pressed = _logged(daemon, "event=answered", "how=press", after=mark)
    case = _logged(daemon, "event=case", "kind=asked", after=mark)
    assert "command=L" in case and f"frame={frame}" in case, case

    # the next decision asks again; "Go on" names a frame the page showed: an approval
    mark = daemon.lines.index(pressed)
    again = _logged(daemon, "event=asked", after=mark)
    page.wait_for_selector("#question:not(.hidden)", timeout=10_000)
    page.wait_for_timeout(600)  # frames taken after the question reach the page
    page.click("#btn-go-on")  # (scrolled into view by the click)
    answered = _logged(daemon, "event=answered", "go on", after=mark)
    assert "seen=true" in answered, answered
    approval = _logged(daemon, "event=case", "kind=approval", after=mark)
    assert f"frame={again.split('frame=')[1].split()[0]}" in approval, approval
    assert page.locator("#asked").inner_text() != "0"  # the coaching figures count it apart
