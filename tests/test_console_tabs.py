"""Five browser tabs (three dashboards, two subject views) open while a trial runs: any
dashboard starts it, every tab follows it to its end, the subject views ask the TLX. (What
many tabs cost the controller's 100 Hz loop is measured by bench/load.py --tabs N: a timing
figure for a benchmark, not a test.)"""

from __future__ import annotations

import re
import time

import pytest

from tests.console_support import (
    START,
    Stack,
    browser,
    button,
    fill_text,
    need_browser,
    open_page,
    screenshot,
    select_option,
    wait_for_text,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def test_three_dashboards_two_subject_views_follow_one_trial(tmp_path) -> None:
    need_browser()
    stack = Stack(tmp_path, period=8.0, settle=0.5, realtime=True)
    try:
        with browser(1280, 800) as ctx:
            dashes = [open_page(ctx, stack.dashboard_url, "Create subject")]
            main = dashes[0]
            fill_text(main, "New subject ID", "sub-07")
            button(main, "Create subject").click()
            wait_for_text(main, "subject sub-07 created")
            select_option(main, "Protocol", "short_line")
            button(main, "Plan session").click()
            wait_for_text(main, "planned on short_line")
            dashes += [open_page(ctx, stack.dashboard_url, "Create subject") for _ in range(2)]
            subjects = [open_page(ctx, stack.subject_url, "Get ready") for _ in range(2)]
            for d in dashes[1:]:  # the other dashboards show the same study (a page opened
                wait_for_text(d, "sub-07 ses-01", 90)  # beside three others loads slowly)
            time.sleep(2.0)  # let every tab finish loading
            # Any dashboard can run it; five pages drawing on two cores can take a minute to
            # show its button.
            button(dashes[2], START).click(timeout=90_000)
            for d in dashes:
                wait_for_text(d, "state: running", 60)
            for s in subjects:
                wait_for_text(s, re.compile("Move with the robot|Hold the handle"), 20)
            for d in dashes:
                wait_for_text(d, "waiting for the subject's questionnaire", 40)
            for s in subjects:
                wait_for_text(s, "Part 1 of 4 done", 20)
            screenshot(dashes[1], "tabs_dashboard_2")
            screenshot(subjects[1], "tabs_subject_2")
    finally:
        stack.close()
