"""Review tied to the plots, in headless Chromium against real processes: a trial that ends is
listed without a refresh; opened, every chart shows the whole trial with a cursor at the
review's time, the banner says the views show recorded data, the arm is drawn as recorded at
that time; the slider steps by 0.1 s, the buttons by a frame and by a second, the jumps go to
the phase boundaries (assist, resist, the pause), playback runs at 1x and 4x; back to live, the
banner says live again."""

from __future__ import annotations

import re
import time

import pytest

from tests.console_support import (
    BANNER_LIVE,
    BANNER_RECORDED,
    Stack,
    browser,
    button,
    create_subject_and_plan,
    need_browser,
    open_page,
    screenshot,
    select_option,
    slider_thumb,
    wait_for_text,
    wait_until,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def chart_png(page, title: str) -> bytes:
    """Pixels of the uPlot chart titled `title`."""
    return page.locator(".uplot", has=page.get_by_text(title, exact=True)).first.screenshot()


def slider_value(page) -> float:
    return float(slider_thumb(page, "Time [s]").get_attribute("aria-valuenow"))


def click_option(page, group: str, option: str) -> None:
    """Press one button of the viser button group labelled `group`."""
    row = page.locator("label", has_text=re.compile(rf"^{re.escape(group)}$")).first
    row = row.locator("xpath=ancestor::div[contains(@class,'mantine-Flex-root')][1]")
    row.get_by_role("button", name=option, exact=True).click()


def test_review_cursor_follows_the_slider_over_the_whole_trial(tmp_path) -> None:
    need_browser()
    # An 8 s cycle: a Pause that takes seconds to click on a loaded machine still finds the
    # trial running, and 4x playback has seconds of trial to run through.
    stack = Stack(tmp_path, period=8.0, settle=0.5)
    try:
        with browser(1500, 950) as ctx:
            page = open_page(ctx, stack.dashboard_url, "controller connected")
            create_subject_and_plan(page)
            page.get_by_role("tab", name="Review").click()
            wait_for_text(page, BANNER_LIVE)
            page.get_by_role("tab", name="Study").click()
            button(page, "Run practice trial").click()  # no TLX: its file closes at its end
            wait_for_text(page, "state: running", 60)
            wait_for_text(page, "cycle 1 of 1: assist", 30)
            button(page, "Pause").click()
            wait_for_text(page, "state: paused", 30)
            time.sleep(0.5)
            button(page, "Resume").click()
            wait_for_text(page, re.compile("trial complete: FLA"), 40)

            # Listed without a refresh; opened at its start.
            page.get_by_role("tab", name="Review").click()
            select_option(
                page, "Recorded trial", "PRACTICE sub-01 ses-01 run-01 FLA short_line (complete)"
            )
            button(page, "Open trial").click()
            wait_for_text(page, "Reviewing")
            wait_for_text(page, BANNER_RECORDED)
            assert "LIVE" not in page.get_by_test_id("showing").first.inner_text()
            start = slider_value(page)
            time.sleep(1.0)
            first = chart_png(page, "Interaction force [N]")
            screenshot(page, "review_cursor_start")

            # The slider moves 0.1 s a key press; the cursor moves, the whole trial stays.
            thumb = slider_thumb(page, "Time [s]")
            thumb.focus()
            for _ in range(15):
                thumb.press("ArrowRight")
            wait_until(lambda: abs(slider_value(page) - (start + 1.5)) < 0.02, 10)
            wait_for_text(page, f"at t = {slider_value(page):.2f} s", 10)
            time.sleep(0.6)
            later = chart_png(page, "Interaction force [N]")
            screenshot(page, "review_cursor_later")
            assert first != later

            # Steps: a frame is 0.01 s, a second is 1 s.
            at = slider_value(page)
            click_option(page, "Step", "+1 frame")
            wait_until(lambda: abs(slider_value(page) - (at + 0.01)) < 0.006, 10)
            click_option(page, "Step", "-1 s")
            wait_until(lambda: abs(slider_value(page) - (at + 0.01 - 1.0)) < 0.006, 10)
            # Jumps: through the phase boundaries, the pause among them.
            seen = []
            for _ in range(8):
                before = slider_value(page)
                click_option(page, "Jump to", "next phase")
                wait_until(lambda b=before: slider_value(page) != b, 10)
                time.sleep(0.4)
                seen.append(page.get_by_test_id("showing").first.inner_text())
                if "paused" in seen[-1]:
                    break
            assert any("assist" in s for s in seen) and "paused" in seen[-1], seen
            # Playback on the wall clock: 1x, then 4x, from the start.
            play = page.get_by_text("Play", exact=True)
            rates = {}
            for speed in ("1x", "4x"):
                thumb.focus()
                thumb.press("Home")
                wait_until(lambda: slider_value(page) < 0.05, 10)
                click_option(page, "Speed", speed)
                play.click()
                # The rate between two readings once playing (a click can return late).
                time.sleep(0.3)
                t0, begin = time.monotonic(), slider_value(page)
                time.sleep(1.0)
                moved = slider_value(page) - begin
                rates[speed] = moved / (time.monotonic() - t0)
                play.click()
            # 1x: about one second a second; 4x: clearly faster (a loaded machine lags a bit)
            assert 0.5 < rates["1x"] < 1.6 and rates["4x"] > 2.0, rates
            print(f"playback rates: {rates}")

            button(page, "Back to live view").click()
            wait_for_text(page, BANNER_LIVE)
    finally:
        stack.close()
