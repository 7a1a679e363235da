"""Process faults of the console's side, with the real processes (`phri controller`, `phri
server`) and the dashboard in headless Chromium.

One session, two faults in a row:

1. SIGKILL of the console 2 s into a trial: the controller holds within 200 ms (its console
   watchdog; a ``console_lost`` safety event); `phri server` restarted on the same data folder
   recovers the unfinished trial file at start, marks the trial interrupted, reopens the session
   at that plan slot, and the rerun gets the next run number (after the hold is released); the
   subject's tablet, open all along and without the input focus, reconnects by itself.
2. SIGKILL of the controller 2 s into that rerun: the dashboard shows the controller lost within
   1 s (measured in the page), the trial is marked interrupted, and its file is a valid MCAP file
   holding the frames up to the kill.

What each fault lost is measured against what the controller published (this test's own Zenoh
subscriber) and printed (run with ``-s``).
"""

from __future__ import annotations

import os
import re
import signal
import time

import pytest

from data.study.ledger import Ledger
from data.trialfiles.file_state import check_file
from data.trialfiles.reader import read_trial
from data.wire.keys import Keys
from tests.console_support import (
    START,
    Stack,
    browser,
    button,
    create_subject_and_plan,
    need_browser,
    open_page,
    screenshot,
    stop_process,
    wait_for_text,
    wait_until,
)
from tests.helpers_zenoh import Collector, open_client

pytestmark = [pytest.mark.browser, pytest.mark.slow]

NS = 1_000_000_000

# Records, in the page, the wall-clock time [ms] at which the status banner first says `kind`.
WATCH_BANNER = """
(kind) => {
  window.__bannerAt = null;
  const check = () => {
    const el = document.querySelector(`[data-testid="status-alert"][data-kind="${kind}"]`);
    if (el && window.__bannerAt === null) window.__bannerAt = Date.now();
  };
  new MutationObserver(check).observe(document.body, {subtree: true, childList: true,
                                                      characterData: true});
  check();
}
"""


def running(frames, since_ns: int = 0) -> list:
    """Frames of a running trial published after `since_ns`."""
    return [f for f in frames if f.trial_state == "running" and f.t_ns > since_ns]


def test_console_then_controller_sigkill_mid_trial(tmp_path) -> None:
    need_browser()
    # Both kills come mid-trial however slow the clicks before them (no trial runs to its end).
    stack = Stack(tmp_path, period=10.0, settle=0.5)
    session = open_client(stack.zenoh_port)
    collector = Collector(session, Keys(stack.rig))
    try:
        with browser() as ctx:
            page = open_page(ctx, stack.dashboard_url, "controller connected")
            # The subject's tablet, open all along and never touched: no input focus (the
            # browser's focus emulation off for it, the dashboard in front).
            tablet = open_page(ctx, stack.subject_url, "Please wait")
            for each in (page, tablet):
                cdp = ctx.new_cdp_session(each)
                cdp.send("Emulation.setFocusEmulationEnabled", {"enabled": False})
            page.bring_to_front()
            create_subject_and_plan(page)
            wait_for_text(page, "subject screen: connected")
            button(page, START).click()
            wait_for_text(page, "state: running", 60)
            collector.wait_for(
                lambda: any(f.t > 2.0 for f in running(collector.snapshot()[0])),
                20,
                "2 s of the first trial",
            )

            # ---- fault 1: SIGKILL of the console
            t_kill = time.time_ns()
            os.kill(stack.console.pid, signal.SIGKILL)
            stop_process(stack.console)
            collector.wait_for(lambda: collector.safety("console_lost"), 10, "console_lost")
            time.sleep(0.3)
            frames, _ = collector.snapshot()
            after = [f for f in frames if f.t_ns > t_kill]
            hold = next(f for f in after if f.holding)
            to_hold = (hold.t_ns - t_kill) / NS
            assert to_hold <= 0.2, f"the controller held {to_hold * 1e3:.0f} ms after the kill"
            lost_event = collector.safety("console_lost")[0]
            assert lost_event.holding and lost_event.t_ns > t_kill
            assert stack.status().trial_state == "holding"
            published_1 = [f for f in running(frames) if f.t_ns <= t_kill]

            # ---- restart on the same data folder: recovery at start, the session resumes
            with Ledger(stack.data) as led:
                (first,) = led.trials("sub-01", "ses-01", status="running")
                path_1 = led.mcap_file(first)
            assert check_file(path_1) == "unfinished"
            stack.start_console("console2.log")
            assert "recovered" in stack.console_log.read_text()  # recover_data_dir at start
            # A new dashboard first: closing the last one in front would focus the tablet.
            old, page = page, open_page(ctx, stack.dashboard_url, "Create subject")
            old.close()
            wait_for_text(page, re.compile(r"start-up recovery: 1 of 1 unfinished trial file"))
            wait_for_text(page, "Session sub-01 ses-01 reopened")
            # The untouched tablet found the new console by itself, without a reload.
            wait_for_text(page, "subject screen: connected", 30)
            wait_for_text(page, re.compile(r"next: trial 1 of 4, FLA on short_line, run 02"))
            alert = page.get_by_test_id("status-alert")
            wait_until(lambda: alert.get_attribute("data-kind") == "hold", 10)
            assert "console" in alert.inner_text().lower()
            wait_for_text(page, "no trial can start during a safety hold")
            assert button(page, START).is_disabled()
            screenshot(page, "faults_console_restarted")
            with Ledger(stack.data) as led:
                rec_1 = led.trial(first.trial_id)
                assert rec_1.status == "interrupted", rec_1
            assert check_file(path_1) == "finished"
            td_1 = read_trial(path_1, validate=True)
            assert td_1.outcome == "interrupted"
            kept_1 = set(td_1.timeseries["seq"])
            old_1 = [f for f in published_1 if f.t_ns <= t_kill - NS]
            missing_old_1 = [f.seq for f in old_1 if f.seq not in kept_1]
            assert len(old_1) > 50 and not missing_old_1, missing_old_1[:20]
            last_kept_1 = max(f.t_ns for f in published_1 if f.seq in kept_1)
            lost_1 = [f for f in published_1 if f.seq not in kept_1]

            # ---- release the hold; the rerun of the slot gets run 2
            button(page, "Release safety hold").click()
            wait_until(lambda: alert.get_attribute("data-kind") == "ok", 10)
            button(page, START).click()
            wait_for_text(page, re.compile(r"trial 1 of \d running: FLA on short_line, run 2"), 60)
            collector.wait_for(
                lambda: any(f.t > 2.0 for f in running(collector.snapshot()[0], hold.t_ns)),
                20,
                "2 s of the rerun",
            )

            # ---- fault 2: SIGKILL of the controller
            page.evaluate(WATCH_BANNER, "lost")
            t_kill_2 = time.time_ns()
            os.killpg(stack.controller.pid, signal.SIGKILL)
            stop_process(stack.controller)
            page.wait_for_function("window.__bannerAt !== null", timeout=10000)
            shown = (page.evaluate("window.__bannerAt") * 1_000_000 - t_kill_2) / NS
            assert shown < 1.0, f"the dashboard showed the controller lost after {shown:.2f} s"
            wait_for_text(page, "trial interrupted (the controller was lost during the trial)")
            wait_for_text(page, "no trial can start: the controller is lost")
            assert button(page, START).is_disabled()
            screenshot(page, "faults_controller_lost")
    finally:
        collector.close()
        session.close()
        rc = stack.close()
    assert rc[0] == 0, stack.console_log.read_text()[-3000:]

    published_2 = running(collector.snapshot()[0], hold.t_ns)
    with Ledger(stack.data) as led:
        trials = led.trials("sub-01", "ses-01")
        rerun = next(t for t in trials if t.run == 2)
        assert rerun.order_index == first.order_index and rerun.strategy == first.strategy
        assert rerun.status == "interrupted"
        path_2 = led.mcap_file(rerun)
    assert check_file(path_2) == "finished"  # closed by the console, no recovery needed
    td_2 = read_trial(path_2, validate=True)
    kept_2 = set(td_2.timeseries["seq"])
    missing_2 = [f.seq for f in published_2 if f.seq not in kept_2]
    assert len(published_2) > 150 and len(missing_2) <= 0.01 * len(published_2), missing_2[:20]
    assert max(kept_2) >= published_2[-1].seq - 2  # the frames up to the kill are there

    print(
        f"\nconsole SIGKILL: hold after {to_hold * 1e3:.0f} ms; the recovered file keeps "
        f"{len(kept_1)} frames, every frame older than 1 s; lost {len(lost_1)} of "
        f"{len(published_1)} running frames, data kept up to {(t_kill - last_kept_1) / 1e6:.0f} "
        "ms before the kill"
        f"\ncontroller SIGKILL: dashboard said 'lost' after {shown * 1e3:.0f} ms; the file keeps "
        f"{len(kept_2)} frames, {len(missing_2)} of {len(published_2)} published frames missing"
    )
