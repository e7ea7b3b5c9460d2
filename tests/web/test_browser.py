"""The phone page in a real browser (Debian chromium via Playwright) against `roverd run --sim`.

Skipped when /usr/bin/chromium is missing, except under CI=true where that is a failure.
The phone-layout screenshot goes to tests/output/remote-390x844.png.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
OUTPUT = Path(__file__).resolve().parents[1] / "output"
URL_RE = re.compile(r"(http://[^\s/\"]+:\d+)/\?token=")  # the token itself is not logged
STARTUP_S = 90.0
# The camera nuisances change the picture while the rover stands still; off, a still rover
# gives a still picture, so "the view changes" means "the rover moves". Loopback only.
TEST_CONFIG = """
[remote]
host = "127.0.0.1"
[sim]
auto_exposure = false
white_balance_drift = false
motion_blur = false
sensor_noise = false
"""

pytestmark = pytest.mark.timeout(240)


def _require_chromium() -> None:
    if CHROMIUM.exists():
        return
    message = f"{CHROMIUM} is missing; install it with scripts/install-system-deps"
    if os.environ.get("CI") == "true":
        pytest.fail(message)
    pytest.skip(message)


class Daemon:
    """`roverd run --sim` as a subprocess; its output is collected by a thread."""

    def __init__(self, argv: list[str], state_dir: Path) -> None:
        self.state_dir = state_dir
        self.lines: list[str] = []
        self.process = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.append(line.rstrip("\n"))

    def url(self) -> tuple[str, str]:
        """(base, token): the base from the pairing line the daemon prints, the token from
        its state directory (the log carries the URL redacted)."""
        from roverd.app.daemon.pairing import read_token

        deadline = time.monotonic() + STARTUP_S
        while time.monotonic() < deadline:
            for line in list(self.lines):
                match = URL_RE.search(line)
                token = read_token(self.state_dir) if match else None
                if match and token:
                    return match.group(1), token
            if self.process.poll() is not None:
                break
            time.sleep(0.1)
        output = "\n".join(self.lines[-40:])
        raise AssertionError(f"no pairing URL from {self.process.args!r}:\n{output}")

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)


def _daemon_argv(state_dir: Path) -> list[str]:
    if os.environ.get("ROVERD_BROWSER_TARGET") == "scripted":  # page work without the daemon
        script = Path(__file__).with_name("scripted_rover.py")
        return [sys.executable, str(script), "--port", "0", "--state-dir", str(state_dir)]
    if importlib.util.find_spec("roverd.app.cli.run_cmd") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("roverd.app.cli.run_cmd is missing: `roverd run` cannot start")
        pytest.skip("`roverd run` is not available yet (roverd.app.cli.run_cmd missing)")
    config = state_dir.parent / "browser-test.toml"
    config.write_text(TEST_CONFIG, encoding="utf-8")
    return [
        sys.executable, "-m", "roverd.app.cli", "run", "--sim", "--port", "0",
        "--state-dir", str(state_dir), "--config", str(config),
    ]  # fmt: skip


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[Daemon]:
    _require_chromium()
    argv = _daemon_argv(tmp_path / "state")
    process = Daemon(argv, tmp_path / "state")
    try:
        yield process
    finally:
        process.stop()


@pytest.fixture
def browser() -> Iterator[Any]:
    _require_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        instance = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield instance
        finally:
            instance.close()


def phone_page(browser: Any) -> Any:
    context = browser.new_context(
        viewport={"width": 390, "height": 844}, device_scale_factor=2, has_touch=True
    )
    return context.new_page()


SIGNATURE_JS = """() => {
  const src = document.getElementById("view");
  const c = document.createElement("canvas");
  c.width = 64; c.height = 48;
  const g = c.getContext("2d");
  g.drawImage(src, 0, 0, 64, 48);
  const d = g.getImageData(0, 0, 64, 48).data;
  const out = [];
  for (let i = 0; i < d.length; i += 4) out.push((d[i] + d[i + 1] + d[i + 2]) / 3);
  return out;
}"""


def view_changes_by(page: Any, threshold: float, timeout_s: float = 15.0) -> float:
    """Wait until the live view differs from now by more than `threshold` (mean grey levels);
    returns the change seen. Bounded by `timeout_s`, not by how fast frames arrive."""
    before = page.evaluate(SIGNATURE_JS)
    deadline = time.monotonic() + timeout_s
    change = 0.0
    while time.monotonic() < deadline:
        page.wait_for_timeout(200)
        after = page.evaluate(SIGNATURE_JS)
        change = float(sum(abs(a - b) for a, b in zip(before, after, strict=True)) / len(before))
        if change > threshold:
            return change
    return change


def view_change(page: Any, seconds: float) -> float:
    """Mean absolute grey-level change of the live view over `seconds` (0..255)."""
    before = page.evaluate(SIGNATURE_JS)
    page.wait_for_timeout(int(seconds * 1000))
    after = page.evaluate(SIGNATURE_JS)
    return float(sum(abs(a - b) for a, b in zip(before, after, strict=True)) / len(before))


def counter(page: Any, selector: str) -> int:
    text = page.locator(selector).inner_text()
    return int(text.split("/")[0])


def hold(page: Any, selector: str) -> None:
    box = page.locator(selector).bounding_box()
    assert box is not None
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()


def test_drive_from_the_phone_page(daemon: Daemon, browser: Any) -> None:
    base, token = daemon.url()
    page = phone_page(browser)
    response = page.goto(f"{base}/?token={token}")
    assert response is not None and response.status == 200
    page.wait_for_selector('#conn[data-state="open"]', timeout=20_000)
    page.wait_for_selector('#role[data-role="driver"]', timeout=10_000)  # nobody drove: it claims
    assert "token" not in page.url  # the secret leaves the address bar
    page.wait_for_selector("#view", timeout=5000)
    guide = page.locator("#guide")
    page.wait_for_function("() => document.getElementById('guide').textContent.includes('Step 1 of 3')",
                           timeout=10_000)  # what to do first, in plain words

    page.click('button.mode[data-mode="train_vision"]')
    page.wait_for_selector('body[data-mode="train_vision"]', timeout=10_000)
    assert "Drive along the road" in guide.inner_text()
    page.wait_for_timeout(800)  # a few frames arrive
    road_before = counter(page, "#road")
    still = view_change(page, 1.0)

    hold(page, "#btn-f")
    page.wait_for_selector('#btn-f[data-held="true"]', timeout=2000)
    moving = view_changes_by(page, max(2.0, 3 * still))  # the rover drives: the view moves
    page.mouse.up()
    # polled from here: the page's CSP (rightly) forbids the eval a string predicate needs
    deadline = time.monotonic() + 10
    while counter(page, "#road") <= road_before and time.monotonic() < deadline:
        page.wait_for_timeout(100)
    assert counter(page, "#road") > road_before, "no road sample was taken while driving"
    print(f"view change: still {still:.2f}, moving {moving:.2f}")
    assert moving > max(2.0, 3 * still), (moving, still)

    page.click('button.mode[data-mode="training"]')
    page.wait_for_selector('body[data-mode="training"]', timeout=10_000)
    page.click("#btn-stop")
    page.wait_for_selector('body[data-estop="true"]', timeout=10_000)
    assert page.locator("#estop").is_visible()
    assert page.locator("#btn-stop").inner_text() == "STOPPED"
    assert guide.inner_text().startswith("Stopped. When it is safe, press Reset")
    cases_before = page.locator(".cases").inner_text()
    page.wait_for_timeout(500)
    hold(page, "#btn-f")
    stopped = view_change(page, 2.0)
    page.mouse.up()
    page.wait_for_timeout(300)
    assert page.locator(".cases").inner_text() == cases_before  # e-stop: nothing recorded
    print(f"view change after STOP: {stopped:.2f}")
    assert stopped < max(2.0, moving / 3), (stopped, moving)
    assert page.locator('body[data-estop="true"]').count() == 1

    OUTPUT.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(OUTPUT / "remote-390x844.png"))


def test_without_the_token_the_page_cannot_drive(daemon: Daemon, browser: Any) -> None:
    base, _token = daemon.url()
    page = phone_page(browser)
    response = page.goto(f"{base}/")
    assert response is not None and response.status == 401
    assert page.locator("#pairing").is_visible()
    assert page.locator("#btn-f").count() == 0
    outcome = page.evaluate(
        """() => new Promise((resolve) => {
             const ws = new WebSocket("ws://" + location.host + "/ws");
             ws.onopen = () => resolve("open");
             ws.onclose = () => resolve("refused");
           })"""
    )
    assert outcome == "refused"
    wrong = page.goto(f"{base}/?token=not-the-token")
    assert wrong is not None and wrong.status == 401
    OUTPUT.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(OUTPUT / "pairing-390x844.png"))


def test_the_driver_pairs_a_box_from_the_page(tmp_path: Path, browser: Any) -> None:
    """Against the scripted rover with a fake BLE box in range: the page lists it as seen but
    not paired, its Pair button (the driver's) pairs it, and Forget unpairs it."""
    from roverd.app.state.paired_boxes import PairedBoxes

    state = tmp_path / "state"
    script = Path(__file__).with_name("scripted_rover.py")
    address = "AA:BB:CC:DD:EE:07"
    argv = [sys.executable, str(script), "--port", "0", "--state-dir", str(state), "--ble", address]
    process = Daemon(argv, state)
    try:
        base, token = process.url()
        page = phone_page(browser)
        page.goto(f"{base}/?token={token}")
        page.wait_for_selector('#role[data-role="driver"]', timeout=20_000)  # nobody drove: it claims
        pair = page.locator(f'#boxes-list li[data-paired="false"] button[data-address="{address}"]')
        pair.wait_for(timeout=10_000)
        assert pair.inner_text() == "Pair" and pair.is_enabled()
        pair.click()
        forget = page.locator('#boxes-list li[data-paired="true"] button[data-action="unpair"]')
        forget.wait_for(timeout=10_000)
        assert [b.address for b in PairedBoxes(state).paired()] == [address]
        assert page.locator('#boxes-list li[data-paired="false"]').count() == 0  # it connected
        OUTPUT.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(OUTPUT / "remote-boxes-390x844.png"), full_page=True)
        forget.click()
        deadline = time.monotonic() + 10
        while PairedBoxes(state).paired() and time.monotonic() < deadline:
            page.wait_for_timeout(100)
        assert PairedBoxes(state).paired() == []
    finally:
        process.stop()


STOP_IN_REACH_JS = """() => {
  const stop = document.getElementById("btn-stop");
  const r = stop.getBoundingClientRect();
  const x = r.left + r.width / 2, y = r.top + r.height / 2;
  const hit = document.elementFromPoint(x, y);
  return {top: r.top, bottom: r.bottom, height: window.innerHeight,
          uncovered: hit === stop || stop.contains(hit)};
}"""


def assert_stop_in_reach(page: Any, where: str) -> None:
    """STOP lies wholly inside the viewport and nothing covers its middle (a thumb reaches it)."""
    for scroll in ("top", "bottom"):
        page.evaluate("() => window.scrollTo(0, 0)" if scroll == "top"
                      else "() => window.scrollTo(0, document.body.scrollHeight)")
        page.wait_for_timeout(50)
        box = page.evaluate(STOP_IN_REACH_JS)
        assert box["top"] >= 0 and box["bottom"] <= box["height"], (where, scroll, box)
        assert box["uncovered"], (where, scroll, box)


@pytest.mark.parametrize(("width", "height"), [(390, 844), (320, 568)])
def test_stop_is_always_on_screen(daemon: Daemon, browser: Any, width: int, height: int) -> None:
    base, token = daemon.url()
    context = browser.new_context(viewport={"width": width, "height": height}, has_touch=True)
    page = context.new_page()
    page.goto(f"{base}/?token={token}")
    page.wait_for_selector('#conn[data-state="open"]', timeout=20_000)
    page.wait_for_selector('#role[data-role="driver"]', timeout=10_000)
    assert_stop_in_reach(page, "idle")
    for mode in ("train_vision", "training"):
        page.click(f'button.mode[data-mode="{mode}"]')
        page.wait_for_selector(f'body[data-mode="{mode}"]', timeout=10_000)
        assert_stop_in_reach(page, mode)
    page.click('button.mode[data-mode="autonomous"]')  # refused (no controller): a notice shows
    page.wait_for_selector("#notice:not(.hidden)", timeout=10_000)
    assert_stop_in_reach(page, "notice")
    page.click("#btn-stop")
    page.wait_for_selector('body[data-estop="true"]', timeout=10_000)
    assert_stop_in_reach(page, "e-stop")
    OUTPUT.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(OUTPUT / f"remote-estop-{width}x{height}.png"))
    daemon.stop()  # the connection drops: the banner shows, STOP stays in reach
    page.wait_for_selector('#conn[data-state="closed"]', timeout=20_000)
    page.click("#btn-stop")  # cannot be sent: it says so
    page.wait_for_selector('#btn-stop[data-unsent="true"]', timeout=5_000)
    assert page.locator("#btn-stop").inner_text() == "STOP NOT SENT"
    assert page.locator("#link").inner_text() == "link ?"  # no stale "link ok" while cut off
    assert_stop_in_reach(page, "disconnected")
    page.screenshot(path=str(OUTPUT / f"remote-disconnected-{width}x{height}.png"))
    context.close()


COACHED_MINUTES = 12  # the scripted rover's coaching session before the page connects
# (the cases from the rover's questions, `asked`, are counted apart after the approvals)
COUNTS_RE = re.compile(r"Presses (\d+) · cases kept (\d+) \(corrections (\d+), approvals (\d+), asked \d+\)")
INKED_JS = """(id) => {
  const c = document.getElementById(id);
  const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
  let inked = 0;
  for (let i = 3; i < d.length; i += 4) if (d[i] > 0) inked++;
  return {inked, width: c.width, height: c.height, shown: c.getBoundingClientRect().height};
}"""


def scripted_rover(state: Path, *args: str) -> Daemon:
    script = Path(__file__).with_name("scripted_rover.py")
    return Daemon([sys.executable, str(script), "--port", "0", "--state-dir", str(state), *args], state)


def coaching_counts(page: Any) -> tuple[int, ...]:
    match = COUNTS_RE.search(page.locator(".coach-counts").inner_text().replace("\n", " "))
    assert match is not None, page.locator(".coach-counts").inner_text()
    return tuple(int(g) for g in match.groups())


def press_once(page: Any, selector: str) -> None:
    page.locator(selector).scroll_into_view_if_needed()
    hold(page, selector)
    page.wait_for_selector(f'{selector}[data-held="true"]', timeout=2000)
    page.wait_for_timeout(300)
    page.mouse.up()


def test_coaching_figures_and_charts_at_390x844(tmp_path: Path, browser: Any) -> None:
    """Against the scripted rover after a coaching session (the daemon's PressTally and
    Progress): presses and cases kept apart, the rate over the last 2 minutes, the trend by
    minute drawn, the fitness curve cut where the cases changed, STOP in reach. A fresh
    session shows no rate until it means something."""
    process = scripted_rover(tmp_path / "coached", "--coached-minutes", str(COACHED_MINUTES))
    try:
        base, token = process.url()
        page = phone_page(browser)
        page.goto(f"{base}/?token={token}")
        page.wait_for_selector('#role[data-role="driver"]', timeout=20_000)
        page.wait_for_selector("#coaching:not(.hidden)", timeout=10_000)  # after the session too
        seeded = sum(max(1, round(10 * 0.8**m)) for m in range(COACHED_MINUTES))
        presses, kept, corrections, approvals = coaching_counts(page)
        assert presses == seeded and kept == corrections + approvals > presses
        assert page.locator("#per-minute").inner_text() == "1.0"  # 2 presses in the last 2 minutes
        assert page.locator("#rate-note").inner_text() == "over the last 2 min of coaching"
        assert page.locator("#press-trend").get_attribute("data-minutes") == str(COACHED_MINUTES)
        assert page.locator("#trend-note").inner_text() == (
            f"presses per minute of coaching, minutes 1–{COACHED_MINUTES}; dashed: the rate")
        trend = page.evaluate(INKED_JS, "press-trend")
        assert trend["shown"] > 20 and trend["inked"] > 0, trend  # the bars are drawn
        fitness = page.locator("#fitness")
        breaks = int(fitness.get_attribute("data-breaks") or 0)
        assert breaks > 0 and int(fitness.get_attribute("data-segments") or 0) == breaks + 1
        assert page.locator("#fitness-note").is_visible()

        page.click('button.mode[data-mode="autonomous"]')
        page.wait_for_selector('body[data-mode="autonomous"]', timeout=10_000)
        press_once(page, "#btn-l")
        press_once(page, "#btn-r")
        deadline = time.monotonic() + 10
        while coaching_counts(page)[0] < seeded + 2 and time.monotonic() < deadline:
            page.wait_for_timeout(100)
        assert coaching_counts(page)[0] == seeded + 2  # two presses, however long each was held
        assert_stop_in_reach(page, "coaching")
        # the counters, the fitness curve and the coaching figures in one view
        page.evaluate("() => window.scrollTo(0, document.querySelector('.counters').offsetTop - 8)")
        page.wait_for_timeout(300)
        OUTPUT.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(OUTPUT / "remote-coaching-390x844.png"))
    finally:
        process.stop()

    fresh = scripted_rover(tmp_path / "fresh")
    try:
        base, token = fresh.url()
        page = phone_page(browser)
        page.goto(f"{base}/?token={token}")
        page.wait_for_selector('#role[data-role="driver"]', timeout=20_000)
        page.click('button.mode[data-mode="autonomous"]')
        page.wait_for_selector("#coaching:not(.hidden)", timeout=10_000)
        press_once(page, "#btn-l")
        deadline = time.monotonic() + 10
        while coaching_counts(page)[0] < 1 and time.monotonic() < deadline:
            page.wait_for_timeout(100)
        assert coaching_counts(page)[0] == 1
        assert page.locator("#per-minute").inner_text() == "–"  # not 60/min after one press
        assert page.locator("#rate-note").inner_text() == "after 30 s of coaching and 3 presses"
        assert page.locator("#press-trend").get_attribute("data-minutes") == "0"
    finally:
        fresh.stop()
