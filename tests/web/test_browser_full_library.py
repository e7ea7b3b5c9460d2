"""In Chromium at 390 x 844 against `roverd run --sim` with small libraries: what the page says
when they are full, and after a restart.

Train Vision at a full road library no longer says to drive over the road. Undo in a full case
store brings back what the undone cases replaced: the counter and the stored cases are as
before, and the notice says what came back. A daemon restarted with its saved controller
announces it as restored, and its first scoring on the cases as the restored one's, not as a
new controller.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any

import pytest
from test_browser import OUTPUT, TEST_CONFIG, Daemon, _require_chromium, browser, counter, hold, phone_page  # noqa: F401
from test_browser_teaching import hold_until, poll

from roverd.app.logs import parse_line

pytestmark = pytest.mark.timeout(300)
ROAD, CASES = 4, 4  # the libraries' bounds here
SMALL = TEST_CONFIG + f"""
[vision]
capacity = {ROAD}
[cases]
per_command = {CASES}
min_per_command = 2
replacement = "oldest"
[evolution]
regions = "fixed3"
population = 16
generations = 40
chunk_generations = 5
"""
GAP_S = 10.0  # between the cases that fill the store and those that replace some
UNDO_S = 9  # the undo reaches back this far: over the replacements, not to the filling


def start(state: Path) -> Daemon:
    _require_chromium()
    config = state.parent / "small.toml"
    config.write_text(SMALL, encoding="utf-8")
    return Daemon([sys.executable, "-m", "roverd.app.cli", "run", "--sim", "--port", "0",
                   "--state-dir", str(state), "--config", str(config)], state)


def opened(browser: Any, daemon: Daemon) -> Any:  # noqa: F811
    base, token = daemon.url()
    page = phone_page(browser)
    page.goto(f"{base}/?token={token}")
    page.wait_for_selector('#role[data-role="driver"]', timeout=20_000)
    return page


def choose(page: Any, mode: str) -> None:
    page.click(f'button.mode[data-mode="{mode}"]')
    page.wait_for_selector(f'body[data-mode="{mode}"]', timeout=10_000)


def notice(page: Any) -> str:
    return str(page.locator("#notice").inner_text())


def serials(page: Any) -> list[int]:
    return sorted(int(s) for s in page.eval_on_selector_all(
        "#case-grid button", "(bs) => bs.map((b) => b.dataset.serial)"))


def test_full_libraries_say_so_and_an_undo_brings_back_what_it_replaced(tmp_path: Path, browser: Any) -> None:  # noqa: F811
    daemon = start(tmp_path / "state")
    try:
        page = opened(browser, daemon)
        choose(page, "train_vision")
        poll(page, lambda: "drive over the road" in notice(page), "the Train Vision notice")
        hold_until(page, "#btn-f", lambda: counter(page, "#road") == ROAD, "a full road library")
        poll(page, lambda: f"the road library is full ({ROAD} of {ROAD})" in notice(page), "the full notice")
        newest = page.locator("#notice p").first.inner_text()
        assert newest.startswith("Train Vision: the road library is full"), newest
        # the older line stays its 5 s below the newer one, then only the truth is left
        poll(page, lambda: "drive over the road" not in notice(page), "the old line gone", 20.0)
        assert "Choose Training next" in notice(page)

        choose(page, "training")
        hold_until(page, "#btn-f", lambda: counter(page, "#cases-f") == CASES, "a full case store")
        page.click("#btn-review")
        page.wait_for_selector("#review:not(.hidden)", timeout=5000)
        page.wait_for_timeout(1500)  # the release's case (a press lag later) lands
        poll(page, lambda: len(serials(page)) == CASES, "the full store listed")
        full = serials(page)
        page.wait_for_timeout(int(GAP_S * 1000))
        hold_until(page, "#btn-f", lambda: min(serials(page) or [0]) > min(full), "a case replaced")
        page.wait_for_timeout(1500)
        assert counter(page, "#cases-f") == CASES and serials(page) != full  # still full: some replaced
        page.evaluate(f"""() => {{ const b = document.getElementById('btn-undo');
                          b.dataset.seconds = '{UNDO_S}'; b.textContent = 'Undo last {UNDO_S} s'; }}""")
        page.click("#btn-undo")
        poll(page, lambda: f"undo {UNDO_S} s: removed" in notice(page), "the undo's notice")
        said = re.search(r"removed (\d+) cases? .*brought back the (\d+) cases? (it|they) had replaced",
                         notice(page))
        assert said is not None and said.group(1) == said.group(2), notice(page)
        poll(page, lambda: serials(page) == full, "the store as it was before")
        assert counter(page, "#cases-f") == CASES
        page.locator("#notice").scroll_into_view_if_needed()
        OUTPUT.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(OUTPUT / "remote-undo-390x844.png"))
    finally:
        daemon.stop()


def test_a_restored_controller_is_announced_as_restored(tmp_path: Path, browser: Any) -> None:  # noqa: F811
    state = tmp_path / "state"
    first = start(state)
    try:
        page = opened(browser, first)
        choose(page, "train_vision")
        hold_until(page, "#btn-f", lambda: counter(page, "#road") >= 2, "road samples")
        choose(page, "training")
        for button, selector in (("#btn-f", "#cases-f"), ("#btn-l", "#cases-l"), ("#btn-r", "#cases-r")):
            hold_until(page, button, lambda s=selector: counter(page, s) >= 2, f"cases {button}")
        poll(page, lambda: page.locator("#routine").inner_text().startswith("new controller: generation"),
             "the first controller", 90.0)
        assert "controller" not in notice(page)  # a routine line, not a notice
        choose(page, "idle")
        poll(page, lambda: "· gen " in page.locator("#evo").inner_text() and
             not page.locator("#evo").inner_text().startswith("running"), "evolution done", 60.0)
        generation = int(re.search(r"gen (\d+)", page.locator("#evo").inner_text()).group(1))  # type: ignore[union-attr]
    finally:
        first.stop()
    second = start(state)
    try:
        page = opened(browser, second)
        restored = f"restored the saved controller (lineage s1, generation {generation}, error "
        poll(page, lambda: restored in notice(page), "the restore's notice")
        # every text the routine line shows from now on, in order (a loaded machine may show
        # the next swap before a poll reads the first)
        page.evaluate("""() => {
            const line = document.getElementById("routine");
            window.__routine = [];
            new MutationObserver(() => window.__routine.push(line.innerText))
                .observe(line, {childList: true, characterData: true, subtree: true});
        }""")
        choose(page, "training")  # evolution scores the restored lineage on the cases now
        poll(page, lambda: any(page.evaluate("() => window.__routine")), "the first scoring", 60.0)
        first_line = next(text for text in page.evaluate("() => window.__routine") if text)
        restored_line = f"the restored controller (generation {generation}), scored on"
        # the daemon's first swap after the restart is the restored controller, scored again
        swaps = [parse_line(line)["line"] for line in list(second.lines) if "controller_swapped" in line]
        assert swaps and swaps[0].startswith(restored_line), swaps
        # the page shows the newest routine line: that one, unless a loaded machine swapped
        # again (a chunk of 5 generations takes milliseconds) before a status went out
        assert first_line.startswith(restored_line) or first_line in swaps[1:], (first_line, swaps)
        assert "new controller" not in swaps[0] + notice(page)
    finally:
        second.stop()
