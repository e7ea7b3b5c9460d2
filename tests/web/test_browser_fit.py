"""In Chromium at 390 x 844 and 320 x 568: the page fits a phone. STOP stays in reach with 120
cases in the review and a tap on it sends the stop; in Training and Autonomous the camera view
and the drive pad are on screen together, neither behind the header nor the dock; the header
keeps one line on the narrowest phone; the view's tags leave the road-sample box clear.

Against a rover the test plays (tests/web/played_rover.py): the statuses and the case list are
the test's, so 120 cases need no two hours of driving. The screenshots go to tests/output/
(docs/remote.md, "Screenshots").
"""

from __future__ import annotations

from typing import Any

import pytest
from played_rover import PHONES, PlayedRover, status_of
from test_browser import OUTPUT, Daemon, browser, scripted_rover  # noqa: F401  (the fixture)

from roverd.adapters.web_remote import TOKEN_REPLACED_CODE, TOKEN_REPLACED_REASON

pytestmark = pytest.mark.timeout(240)

# What lies under each point of an element: hidden behind the header or the dock, a point hits
# them instead. The centre, and points near the corners (inside the rounded ones: 16 px in).
UNCOVERED_JS = """(id) => {
  const node = document.getElementById(id);
  const r = node.getBoundingClientRect();
  const d = Math.min(16, r.width / 4, r.height / 4);
  const points = [[r.left + r.width / 2, r.top + r.height / 2], [r.left + d, r.top + d],
                  [r.right - d, r.top + d], [r.left + d, r.bottom - d], [r.right - d, r.bottom - d]];
  const covered = points.filter(([x, y]) => {
    const hit = document.elementFromPoint(x, y);
    return !(hit === node || node.contains(hit));
  });
  return {top: r.top, bottom: r.bottom, left: r.left, right: r.right, height: innerHeight,
          width: innerWidth, covered: covered.length};
}"""


def in_view(page: Any, element_id: str) -> dict[str, float]:
    """`element_id` wholly inside the viewport, nothing over its centre and corners."""
    box: dict[str, float] = page.evaluate(UNCOVERED_JS, element_id)
    assert box["top"] >= 0 and box["bottom"] <= box["height"], (element_id, box)
    assert box["left"] >= 0 and box["right"] <= box["width"], (element_id, box)
    assert box["covered"] == 0, (element_id, box)
    return box


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The page's files from the real WebRemote (the scripted rover's), its URL with the token."""
    process = scripted_rover(tmp_path_factory.mktemp("served") / "state")
    try:
        base, token = process.url()
        yield f"{base}/?token={token}"
    finally:
        process.stop()


def open_page(
    browser: Any, url: str, phone: str, status: dict[str, Any], cases: int = 0,  # noqa: F811
) -> tuple[Any, PlayedRover]:
    width, height = PHONES[phone]
    context = browser.new_context(viewport={"width": width, "height": height}, device_scale_factor=2,
                                  has_touch=True)
    page = context.new_page()
    rover = PlayedRover(page, status, cases)
    page.goto(url)
    page.wait_for_selector('#role[data-role="driver"]', timeout=20_000)
    page.wait_for_selector(f'body[data-mode="{status["mode"]}"]', timeout=10_000)
    return page, rover


def frames(page: Any, rover: PlayedRover) -> None:
    """Frames for over a second, until the view's tag reads "view N fps"."""
    for _ in range(14):
        rover.frame()
        page.wait_for_timeout(100)
    page.wait_for_function("() => /^view \\d+ fps$/.test(document.getElementById('fps').textContent)",
                           timeout=10_000)


def tap(page: Any, element_id: str) -> None:
    """A finger on the middle of the element and off again (CDP touch events: real pointers)."""
    box = page.evaluate(UNCOVERED_JS, element_id)
    point = {"x": (box["left"] + box["right"]) / 2, "y": (box["top"] + box["bottom"]) / 2, "id": 1}
    cdp = page.context.new_cdp_session(page)
    cdp.send("Input.dispatchTouchEvent", {"type": "touchStart", "touchPoints": [point]})
    cdp.send("Input.dispatchTouchEvent", {"type": "touchEnd", "touchPoints": []})


@pytest.mark.parametrize("phone", PHONES)
def test_stop_stays_in_reach_with_120_cases_in_review_and_a_tap_stops(
    browser: Any, served: str, phone: str,  # noqa: F811
) -> None:
    page, rover = open_page(browser, served, phone, status_of(mode="training", cases_stored=120), cases=120)
    page.click("#btn-review")
    page.wait_for_function("() => document.querySelectorAll('#case-grid button').length === 120",
                           timeout=10_000)
    page.wait_for_function("() => Array.from(document.querySelectorAll('#case-grid img')).every("
                           "(img) => img.complete && img.naturalWidth === 80)", timeout=10_000)
    height = page.evaluate("() => document.documentElement.scrollHeight")
    assert height > 3 * PHONES[phone][1]  # a long page: the review scrolls far under the dock
    for where in ("top", "bottom"):
        page.evaluate("() => window.scrollTo(0, 0)" if where == "top"
                      else "() => window.scrollTo(0, document.documentElement.scrollHeight)")
        page.wait_for_timeout(100)
        in_view(page, "btn-stop")
        in_view(page, "btn-reset")
    last = page.locator("#case-grid li").last.bounding_box()
    assert last is not None and last["y"] + last["height"] <= page.evaluate(UNCOVERED_JS, "dock")["top"]
    OUTPUT.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(OUTPUT / f"remote-review-{phone}.png"))  # the end of the review, STOP below it
    tap(page, "btn-stop")
    page.wait_for_timeout(200)
    assert "stop" in rover.types(), rover.types()
    rover.status(mode="estop", estop=True)  # the rover latched: the page says so, STOP still in reach
    page.wait_for_selector('body[data-estop="true"]', timeout=5_000)
    assert page.locator("#btn-stop").inner_text() == "STOPPED"
    in_view(page, "btn-stop")
    page.context.close()


COACHING = {"interventions": 14, "kept": 40, "corrections": 26, "approvals": 14,
            "coached": {"F": 14, "L": 13, "R": 13}, "per_minute": 4.5, "rate_span_s": 120.0,
            "coached_s": 300.0, "trend": [8, 6, 5, 4, 3], "trend_from": 0}


@pytest.mark.parametrize("phone", PHONES)
@pytest.mark.parametrize("mode", ["training", "autonomous"])
def test_the_view_and_the_pad_are_on_one_screen(browser: Any, served: str, phone: str, mode: str) -> None:  # noqa: F811
    notice = ("Autonomous: the rover drives itself; hold a direction to correct it" if mode == "autonomous"
              else "Training: drive along the road as the rover should; every step is a lesson")
    status = status_of(mode=mode, notice=notice, notice_seq=1, coaching=COACHING,
                       routine="new controller: generation 300, error 0.153 on 115 cases (lower is better)",
                       decision="F", outputs=[0.8, 0.1, 0.2])
    page, rover = open_page(browser, served, phone, status)
    frames(page, rover)
    page.evaluate("() => window.scrollTo(0, 0)")
    page.wait_for_timeout(100)
    view = in_view(page, "view")
    for button in ("btn-l", "btn-f", "btn-r", "btn-stop"):
        pad = in_view(page, button)
        assert pad["top"] >= view["bottom"]
    assert view["top"] >= page.evaluate(UNCOVERED_JS, "bar")["bottom"]  # not under the header either
    OUTPUT.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(OUTPUT / f"remote-{mode}-{phone}.png"))
    page.context.close()


BAR_JS = """() => {
  const bar = document.getElementById("bar");
  const rects = Array.from(bar.children).map((c) => c.getBoundingClientRect());
  const conn = document.getElementById("conn");
  // one row: every child overlaps every other vertically (a wrapped one lies below the rest)
  const oneRow = Math.max(...rects.map((r) => r.top)) < Math.min(...rects.map((r) => r.bottom));
  return {height: bar.getBoundingClientRect().height, rows: oneRow ? 1 : 2,
          cut: conn.scrollWidth > conn.clientWidth, text: conn.textContent};
}"""


def test_the_header_keeps_one_line_at_320_px(browser: Any, served: str) -> None:  # noqa: F811
    page, rover = open_page(browser, served, "320x568", status_of(mode="idle"))
    one_line = page.evaluate(BAR_JS)
    assert one_line["rows"] == 1 and not one_line["cut"], one_line
    rover.ws.close(code=TOKEN_REPLACED_CODE, reason=TOKEN_REPLACED_REASON)  # the longest it says
    page.wait_for_selector('#conn[data-state="closed"]', timeout=5_000)
    closed = page.evaluate(BAR_JS)
    assert TOKEN_REPLACED_REASON in closed["text"] and closed["cut"], closed  # too long: it gives way
    assert closed["rows"] == 1 and closed["height"] == one_line["height"], (closed, one_line)
    assert TOKEN_REPLACED_REASON in page.locator("#banner").inner_text()  # said in full below
    in_view(page, "btn-stop")
    page.context.close()


TAGS_JS = """(box) => {
  const view = document.getElementById("view").getBoundingClientRect();
  const sx = view.width / 640, sy = view.height / 480;
  const sample = {left: view.left + box[0] * sx, top: view.top + box[1] * sy,
                  right: view.left + box[2] * sx, bottom: view.top + box[3] * sy};
  return ["mode-tag", "fps"].map((id) => {
    const r = document.getElementById(id).getBoundingClientRect();
    const apart = r.right <= sample.left || r.left >= sample.right || r.bottom <= sample.top
      || r.top >= sample.bottom;
    return {id, apart, text: document.getElementById(id).textContent};
  });
}"""


@pytest.mark.parametrize("phone", PHONES)
def test_the_view_tags_leave_the_road_sample_box_clear(browser: Any, served: str, phone: str) -> None:  # noqa: F811
    page, rover = open_page(browser, served, phone, status_of(mode="autonomous"))
    frames(page, rover)
    tags = page.evaluate(TAGS_JS, rover.current["sample_box"])
    assert all(tag["apart"] for tag in tags), tags
    assert tags[0]["text"] == "Autonomous"  # the widest mode name
    page.context.close()
