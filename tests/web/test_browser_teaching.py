"""In Chromium at 390 x 844 against `roverd run --sim`: the teaching data on the phone page.
Cases taught in Training are listed with their thumbnails, label and source; a tap excludes
one (the counter drops, the case stays listed) and another gives it back; Undo takes back the
last seconds; Clear cases asks twice. STOP stays in reach with the review open.
The screenshot goes to tests/output/remote-cases-390x844.png."""

from __future__ import annotations

import re
import time
from typing import Any

from test_browser import (  # noqa: F401  (the fixtures)
    OUTPUT,
    Daemon,
    assert_stop_in_reach,
    browser,
    counter,
    daemon,
    hold,
    phone_page,
)

IMAGES_JS = """() => Array.from(document.querySelectorAll("#case-grid img")).map(
  (img) => [img.complete, img.naturalWidth, img.naturalHeight])"""


def poll(page: Any, check: Any, what: str, timeout_s: float = 15.0) -> None:
    """Wait until `check()` holds (the page's CSP forbids the eval a string predicate needs)."""
    deadline = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        page.wait_for_timeout(100)


def hold_until(page: Any, selector: str, check: Any, what: str) -> None:
    hold(page, selector)
    try:
        poll(page, check, what, 20.0)
    finally:
        page.mouse.up()


def tiles(page: Any) -> Any:
    return page.locator("#case-grid button")


def test_the_page_reviews_excludes_undoes_and_clears_cases(daemon: Daemon, browser: Any) -> None:  # noqa: F811
    base, token = daemon.url()
    page = phone_page(browser)
    page.goto(f"{base}/?token={token}")
    page.wait_for_selector('#role[data-role="driver"]', timeout=20_000)

    page.click('button.mode[data-mode="train_vision"]')
    page.wait_for_selector('body[data-mode="train_vision"]', timeout=10_000)
    hold_until(page, "#btn-f", lambda: counter(page, "#road") >= 2, "road samples")
    page.click('button.mode[data-mode="training"]')
    page.wait_for_selector('body[data-mode="training"]', timeout=10_000)
    hold_until(page, "#btn-f", lambda: counter(page, "#cases-f") >= 3, "forward cases")
    page.wait_for_timeout(1500)  # the release's case (a press lag later) lands
    taught = counter(page, "#cases-f")

    page.click("#btn-review")
    page.wait_for_selector("#review:not(.hidden)", timeout=5000)
    poll(page, lambda: tiles(page).count() == taught, f"{taught} tiles")
    poll(page, lambda: all(done and w == 80 and h == 60 for done, w, h in page.evaluate(IMAGES_JS)),
         "every thumbnail decoded at 80 x 60")
    newest = tiles(page).first
    assert newest.get_attribute("data-command") == "F"
    assert newest.inner_text().replace("\n", " ").startswith("F · demonstration")
    assert page.locator("#review-count").inner_text() == f"({taught})"
    assert_stop_in_reach(page, "review open")

    serial = newest.get_attribute("data-serial")
    newest.click()  # excluded: kept, listed, no longer counted for learning
    page.wait_for_selector(f'#case-grid button[data-serial="{serial}"][data-excluded="true"]', timeout=10_000)
    poll(page, lambda: counter(page, "#cases-f") == taught - 1, "the counter without it")
    assert tiles(page).count() == taught
    assert page.locator("#review-count").inner_text() == f"({taught}, 1 excluded)"
    OUTPUT.mkdir(parents=True, exist_ok=True)
    page.locator("#review").scroll_into_view_if_needed()
    page.screenshot(path=str(OUTPUT / "remote-cases-390x844.png"))  # the review above STOP
    page.locator(f'#case-grid button[data-serial="{serial}"]').click()  # and back
    back = f'#case-grid button[data-serial="{serial}"][data-excluded="false"]'
    page.wait_for_selector(back, timeout=10_000)
    poll(page, lambda: counter(page, "#cases-f") == taught, "the counter with it again")

    hold_until(page, "#btn-f", lambda: counter(page, "#cases-f") >= taught + 2, "more cases")
    page.wait_for_timeout(300)
    page.click("#btn-undo")
    poll(page, lambda: "undo 5 s: removed" in page.locator("#notice").inner_text(), "the undo's notice")
    removed = int(re.search(r"removed (\d+) case", page.locator("#notice").inner_text()).group(1))  # type: ignore[union-attr]
    assert removed >= 1
    poll(page, lambda: tiles(page).count() == counter(page, "#cases-f"), "the list after the undo")
    assert counter(page, "#cases-f") <= taught + 2 - 1

    clear = page.locator("#btn-clear-cases")
    clear.click()
    assert clear.inner_text() == "Tap again: delete every case"
    assert counter(page, "#cases-f") > 0  # one tap deletes nothing
    clear.click()
    poll(page, lambda: page.locator(".cases").inner_text().replace("\n", "").startswith("F0L0R0"), "no cases")
    page.wait_for_selector("#case-grid li.empty", timeout=10_000)
    assert "No cases stored yet" in page.locator("#case-grid").inner_text()
    assert_stop_in_reach(page, "after clearing")
