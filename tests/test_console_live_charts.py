"""The live charts draw whatever the moment the dashboard was opened: at once, after 30 s,
after trials have run, and on a console that has run for a while, each with y tick labels that
differ; a chart whose stream stops during a trial says so, and goes on saying so once the
console has taken the silent controller for lost and interrupted the trial."""

from __future__ import annotations

import time

import pytest

from data.study.ledger import Ledger
from tests.console_support import (
    Stack,
    browser,
    button,
    create_subject_and_plan,
    need_browser,
    open_page,
    wait_until,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

#: Per live chart (viser's uPlot test hook): its visible x range and how many samples of each
#: series lie in the last second (x in [-1, 0], finite) and inside that range.
RECENT_POINTS = """() => {
  const reg = window.__viserTestpoints && window.__viserTestpoints.uplots;
  if (!reg) return [];
  return Object.values(reg).map(({ chart: u }) => {
    const x = u.data[0], lo = u.scales.x.min, hi = u.scales.x.max;
    const counts = [];
    for (let s = 1; s < u.data.length; s++) {
      let n = 0;
      for (let i = 0; i < x.length; i++) {
        const y = u.data[s][i];
        if (x[i] >= -1 && x[i] <= 0 && x[i] >= lo && x[i] <= hi && Number.isFinite(y)) n++;
      }
      counts.push(n);
    }
    const ticks = u.axes[1]._values || [];
    return { title: u.root.querySelector(".u-title")?.textContent, lo, hi, counts, ticks };
  });
}"""


def charts_draw_the_last_second(page) -> list[dict]:
    """The five live charts, each with samples of every series in its last second, and y
    tick labels all different (never "0.001, 0.001" or "-0, -0")."""
    charts = page.evaluate(RECENT_POINTS)
    ok = len(charts) == 5 and all(
        min(c["counts"]) >= 5 and c["ticks"] and len(set(c["ticks"])) == len(c["ticks"])
        for c in charts
    )
    return charts if ok else []


def practice_trials(stack: Stack, status: str) -> int:
    """How many practice trials the ledger has in `status` (running: started, not ended)."""
    with Ledger(stack.data) as ledger:
        return sum(1 for t in ledger.trials() if t.practice and t.status == status)


def run_practice_and_check(stack: Stack, pages: list) -> None:
    """Run a practice trial; once it has started, every page's charts draw the last second
    (the controller streams every tick, so this holds whether or not the trial still runs:
    with three pages rendering on two cores, a check can come after a trial is over).
    The trial is followed in the ledger (a read of a local file), not by asking the
    controller: on a loaded machine each ask opens a Zenoh session and can outlast the trial."""
    main = pages[0]
    done = practice_trials(stack, "complete")
    # Once the click is done, Playwright's wait for "scheduled navigations" needs a turn of
    # the page's main thread, which three pages of software WebGL on two cores can hold for
    # longer than the default 30 s (the click itself long done): 90 s. (no_wait_after would
    # skip that wait, and with it Playwright's check that the click hit the button.)
    button(main, "Run practice trial").click(timeout=90_000)
    wait_until(
        lambda: (
            practice_trials(stack, "running") == 1 or practice_trials(stack, "complete") == done + 1
        ),
        60,
    )
    for page in pages:
        wait_until(lambda p=page: charts_draw_the_last_second(p), 10)
    wait_until(lambda: practice_trials(stack, "complete") == done + 1, 60)


def test_charts_draw_whenever_the_dashboard_was_opened(tmp_path) -> None:
    need_browser()
    # 9.5 s practice trials, on a loaded machine where a click takes seconds: long enough to
    # check three pages while one runs, and for the last to still run when the controller is
    # frozen.
    stack = Stack(tmp_path, period=9.0, settle=0.5)
    started = time.monotonic()
    try:
        with browser(1280, 720) as ctx:
            at_once = open_page(ctx, stack.dashboard_url, "Create subject")
            create_subject_and_plan(at_once)
            run_practice_and_check(stack, [at_once])
            time.sleep(max(0.0, 30.0 - (time.monotonic() - started)))
            after_30s = open_page(ctx, stack.dashboard_url, "Create subject")
            run_practice_and_check(stack, [at_once, after_30s])
            after_trials = open_page(ctx, stack.dashboard_url, "Create subject")
            run_practice_and_check(stack, [after_trials, at_once, after_30s])
            # The stream stops in a trial (the controller frozen): the charts say so. The two
            # later pages are closed first, so that the click is not slowed past the trial.
            after_trials.close()
            after_30s.close()
            button(at_once, "Run practice trial").click(timeout=90_000)
            wait_until(lambda: stack.status().trial_state == "running", 60)
            wait_until(lambda: charts_draw_the_last_second(at_once), 10)
            stack.controller.send_signal(19)  # SIGSTOP: no more frames, nothing else changes
            try:
                silent = at_once.get_by_test_id("charts-silent")
                silent.wait_for(timeout=10000)
                # The console takes the frozen controller for lost and interrupts the trial;
                # the charts still say that they are not live.
                wait_until(lambda: practice_trials(stack, "interrupted") == 1, 30)
                wait_until(lambda: "no data for" in (silent.text_content(timeout=2000) or ""), 5)
                text = silent.inner_text()
                assert text.startswith("no data for ") and "not live" in text
                assert not charts_draw_the_last_second(at_once)
            finally:
                stack.controller.send_signal(18)  # SIGCONT
    finally:
        stack.close()
