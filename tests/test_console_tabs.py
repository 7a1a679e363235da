"""Five browser tabs (three dashboards, two subject views) open while a trial runs do not
disturb the controller's 100 Hz loop: no overruns, no missed ticks, all tabs follow."""

from __future__ import annotations

import re
import time

import pytest

from data.wire.events import LoopStats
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


def timed_loop_stats(stack: Stack) -> tuple[LoopStats, float, float]:
    """The controller's loop statistics and the monotonic times just before and after asking."""
    start = time.monotonic()
    loop = stack.status().loop
    return loop, start, time.monotonic()


def test_three_dashboards_two_subject_views_keep_the_loop_on_time(tmp_path) -> None:
    need_browser()
    stack = Stack(tmp_path, period=4.0, settle=0.5, realtime=True)
    try:
        if not stack.controller_realtime:
            pytest.skip(
                "cannot give the controller real-time priority here (needs root or "
                "CAP_SYS_NICE); on a shared 2-core machine it then misses deadlines"
            )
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
            for d in dashes[1:]:  # the other dashboards show the same study
                wait_for_text(d, "sub-07 ses-01")
            time.sleep(2.0)  # let every tab finish loading

            # Window 1: five tabs open, the arm idle.
            idle0 = stack.status().loop
            time.sleep(3.0)
            idle1 = stack.status().loop
            button(dashes[2], START).click()  # any dashboard can run it
            for d in dashes:
                wait_for_text(d, "state: running", 60)
            # Window 2: the trial running, every tab following it.
            before, _, before_end = timed_loop_stats(stack)
            for s in subjects:
                wait_for_text(s, re.compile("Move with the robot|Hold the handle"), 20)
            for d in dashes:
                wait_for_text(d, "waiting for the subject's questionnaire", 40)
            for s in subjects:
                wait_for_text(s, "Block 1 of 4 finished", 20)
            after, after_start, _ = timed_loop_stats(stack)
            screenshot(dashes[1], "tabs_dashboard_2")
            screenshot(subjects[1], "tabs_subject_2")
    finally:
        stack.close()
    assert idle1.ticks - idle0.ticks >= 290, (idle0, idle1)
    assert idle1.overruns - idle0.overruns == 0, (idle0, idle1)
    assert idle1.missed - idle0.missed == 0, (idle0, idle1)
    # The window's length depends on how fast the pages showed the trial's start and end, so
    # the tick count is checked against the window's own length: the ticks happened between the
    # two replies, which came no closer together than the end of the first query and the start
    # of the second one.
    window = after_start - before_end
    ticks = after.ticks - before.ticks
    assert ticks >= 0.97 * 100.0 * window, (ticks, window)
    assert after.overruns - before.overruns == 0, (before, after)
    assert after.missed - before.missed == 0, (before, after)
