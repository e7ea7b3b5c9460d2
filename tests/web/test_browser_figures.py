"""In Chromium at 390 x 844: the page's figures say what is true, and its notices stay.

Against a rover the test plays (tests/web/played_rover.py), on the page's own clock
(Playwright's `page.clock`, paused: time moves only when the test moves it). A notice stays at
least 5 s whatever comes after it, and a routine line (a controller swapped in) has its own
line, never a notice's; the fitness is named an error, with its cases, lower is better; "try
Auto" is not said in Auto; the press rate names the time it is over, and the chart's scale
holds it; the guide's "Ready" and the case counters follow one rule.
"""

from __future__ import annotations

from typing import Any

import pytest
from played_rover import PlayedRover, status_of
from test_browser import browser  # noqa: F401  (the fixture)
from test_browser_fit import open_page, served  # noqa: F401  (the fixture)

pytestmark = pytest.mark.timeout(240)
PING_MS = 250  # app.js: the page pings this often; the test answers, so moves time in such steps


def notices(page: Any) -> list[str]:
    return [str(t) for t in page.locator("#notice p").all_inner_texts()]


def run_for(page: Any, ms: int) -> None:
    """Move the page's clock on by `ms`, a ping interval at a time, so each ping is answered
    (by the played rover, between the steps) before the link would count as lost."""
    for _ in range(ms // PING_MS):
        page.clock.run_for(PING_MS)
        page.wait_for_timeout(20)  # the pong comes back (real time; the page's clock stands still)
    page.clock.run_for(ms % PING_MS)


def clocked_page(browser: Any, url: str, **status: Any) -> tuple[Any, PlayedRover]:  # noqa: F811
    context = browser.new_context(viewport={"width": 390, "height": 844}, device_scale_factor=2,
                                  has_touch=True)
    page = context.new_page()
    page.clock.install(time=0)
    page.clock.pause_at(1000)
    rover = PlayedRover(page, status_of(**status))
    page.goto(url)
    page.wait_for_selector('#role[data-role="driver"]', timeout=20_000)
    return page, rover


def test_a_notice_stays_5_s_and_routine_lines_have_their_own_line(browser: Any, served: str) -> None:  # noqa: F811
    page, rover = clocked_page(browser, served, mode="training")
    undo = "undo 5 s: removed 3 cases and 0 road samples; brought back the 3 cases they had replaced"
    rover.status(notice=undo, notice_seq=1)
    page.wait_for_function("() => document.getElementById('notice').textContent.includes('undo 5 s')")
    # a controller swapped in: its own line, and the notice as it was
    swap = "new controller: generation 812, error 0.153 on 75 cases (lower is better)"
    rover.status(routine=swap)
    page.wait_for_function(f"() => document.getElementById('routine').textContent === {swap!r}")
    assert notices(page) == [undo]
    assert page.locator("#routine").is_visible() and swap not in page.locator("#notice").inner_text()
    run_for(page, 1500)  # (the undo's result was gone within 1.5 s)
    rover.status(routine="new controller: generation 813, error 0.151 on 75 cases (lower is better)")
    page.wait_for_function("() => document.getElementById('routine').textContent.includes('813')")
    assert notices(page) == [undo]
    # a newer notice 2 s after it: both show, the newer first, until the older has had its 5 s
    run_for(page, 500)
    mode = "Idle: drive by hand; nothing is recorded"
    rover.status(notice=mode, notice_seq=2)
    page.wait_for_function("() => document.querySelectorAll('#notice p').length === 2")
    assert notices(page) == [mode, undo]
    run_for(page, 2750)  # 4.75 s after the undo's result
    assert notices(page) == [mode, undo]
    run_for(page, 500)  # 5.25 s
    page.wait_for_function("() => document.querySelectorAll('#notice p').length === 1")
    assert notices(page) == [mode]
    # the same words told again are news again: they stay their 5 s beside a newer one
    rover.status(notice=mode, notice_seq=3)
    rover.status(notice=undo, notice_seq=4)
    page.wait_for_function("() => document.querySelectorAll('#notice p').length === 2")
    assert notices(page) == [undo, mode]
    assert page.locator("#conn").inner_text() == "connected"  # the clock moved with the link up
    page.context.close()


def test_the_fitness_is_an_error_on_its_cases_and_auto_is_not_offered_in_auto(
    browser: Any, served: str,  # noqa: F811
) -> None:
    page, rover = open_page(browser, served, "390x844", status_of(mode="training"))
    evo = page.locator("#evo")
    assert evo.inner_text() == "done: try Auto · gen 300 · error 0.153 on 75 cases (lower is better)"
    assert "best" not in evo.inner_text()
    # cases arrive: the error rises, and says on how many more cases
    rover.status(cases={"F": 25, "L": 25, "R": 25}, coaching={"coached": {"F": 10, "L": 10, "R": 7}},
                 evolution={"running": True, "best_fitness": 0.247, "generation": 340})
    page.wait_for_function("() => document.getElementById('evo').textContent.includes('0.247')")
    assert evo.inner_text() == "running · gen 340 · error 0.247 on 102 cases (lower is better)"
    rover.status(mode="autonomous", evolution={"running": False})
    page.wait_for_selector('body[data-mode="autonomous"]')
    assert evo.inner_text().startswith("paused while the rover drives · gen 340")
    assert "Auto" not in evo.inner_text()
    rover.status(evolution={"running": True})
    page.wait_for_function("() => document.getElementById('evo').textContent.startsWith('learning')")
    assert "try Auto" not in evo.inner_text()
    page.context.close()


def test_the_rate_names_the_time_it_is_over_and_the_chart_holds_it(browser: Any, served: str) -> None:  # noqa: F811
    # 1.5 minutes of coaching, 12 presses: 8.1 a minute over those 1.5 minutes; the first whole
    # minute had 5 (the minute under way is no bar)
    coaching = {"interventions": 12, "per_minute": 8.1, "rate_span_s": 90.0, "coached_s": 90.0,
                "trend": [5], "trend_from": 0}
    page, rover = open_page(browser, served, "390x844", status_of(mode="autonomous", coaching=coaching))
    page.wait_for_selector("#coaching:not(.hidden)")
    assert page.locator("#per-minute").inner_text() == "8.1"
    assert page.locator("#rate-note").inner_text() == "over the last 1.5 min of coaching"
    chart = page.locator("#press-trend")
    assert float(chart.get_attribute("data-top") or 0) >= 8.1  # the chart's scale holds the rate
    assert float(chart.get_attribute("data-rate") or 0) == 8.1  # drawn on it, dashed
    assert page.locator("#trend-note").inner_text() == (
        "presses per minute of coaching, minutes 1–1; dashed: the rate")
    rover.status(coaching={"per_minute": 4.0, "rate_span_s": 120.0, "coached_s": 400.0,
                           "trend": [5, 7, 4, 3, 2, 3], "interventions": 30})
    page.wait_for_function("() => document.getElementById('per-minute').textContent === '4.0'")
    assert page.locator("#rate-note").inner_text() == "over the last 2 min of coaching"
    assert float(chart.get_attribute("data-top") or 0) == 7  # the bars' top: the rate is below it
    rover.status(coaching={"per_minute": None, "rate_span_s": None})
    page.wait_for_function("() => document.getElementById('per-minute').textContent === '–'")
    assert page.locator("#rate-note").inner_text() == "after 30 s of coaching and 3 presses"
    page.context.close()


def test_the_guide_and_the_counters_follow_one_rule(browser: Any, served: str) -> None:  # noqa: F811
    # 23 / 10 / 10 of a 25-case library with 10 to start: ready, and nothing on the counters says not
    page, rover = open_page(browser, served, "390x844",
                            status_of(mode="training", cases={"F": 23, "L": 10, "R": 10}))
    guide = page.locator("#guide")
    assert guide.inner_text().startswith("Ready: choose Auto")
    assert page.locator("#cases-cap").inner_text() == "10 each to start · keeps 25"
    assert page.locator('.cases span[data-short="true"]').count() == 0
    rover.status(cases={"F": 23, "L": 9, "R": 10}, controller=False,
                 evolution={"generation": 0, "best_fitness": None, "history": []})
    page.wait_for_function("() => document.getElementById('guide').textContent.includes('Still needed')")
    assert guide.inner_text() == "Drive as the road asks: each press is a lesson. Still needed: L 1."
    marked = [page.locator(f"#cases-{c}").get_attribute("data-short") for c in "flr"]
    assert marked == ["false", "true", "false"]
    page.context.close()


BOARD_JS = """() => {
  const board = new NoticeBoard(5000, 4);
  const seen = {};
  seen.first = board.note(1, "undo", 0);
  seen.again = board.note(1, "undo", 500);  // the same status again: no news
  seen.renewed = [board.note(2, "undo", 1000), board.shown(1000)];  // the same words: one line
  board.note(3, "idle", 2000);
  seen.both = [board.shown(5999), board.nextChange(2000)];  // "undo" renewed at 1000: until 6000
  seen.after = [board.shown(6000), board.nextChange(6000)];
  board.note(null, "stop", 7000);  // a status without notice_seq: the words decide
  seen.noSeq = [board.note(null, "stop", 7100), board.shown(7100)];
  for (let i = 0; i < 6; i++) board.note(10 + i, "n" + i, 8000 + i);
  seen.kept = board.shown(8005);
  board.reconnected();  // another daemon run: its seq 1 is news
  seen.fresh = board.note(1, "restored", 9000);
  return seen;
}"""


def test_the_notice_board_on_set_times(browser: Any) -> None:  # noqa: F811
    from roverd.adapters.web_remote import WEB_DIR

    page = browser.new_page()
    page.add_script_tag(path=str(WEB_DIR / "notices.js"))
    seen = page.evaluate(BOARD_JS)
    assert seen["first"] and not seen["again"]
    assert seen["renewed"] == [True, ["undo"]]
    assert seen["both"] == [["idle", "undo"], 4000]
    assert seen["after"] == [["idle"], None]
    assert seen["noSeq"] == [False, ["stop"]]  # ("idle" had its 5 s)
    assert seen["kept"] == ["n5", "n4", "n3", "n2"]  # at most 4 kept, the oldest gone first
    assert seen["fresh"] is True
    page.close()
