"""A trial paused three times through the console (2 s, 35 s, 120 s), in headless Chromium
against real processes: its file passes the trial file reader and records the three pauses,
its metrics equal those of the same trial with the pauses cut out, it exports, `phri analyze`
includes it, and Review marks the three pauses on its charts."""

from __future__ import annotations

import time

import numpy as np
import pandas as pd
import pytest

from data.analysis.metrics import trial_metrics
from data.study.export import export_subject
from data.study.ledger import Ledger
from phri.cli import main
from tests.console_support import (
    BANNER_RECORDED,
    START,
    Stack,
    browser,
    button,
    fill_text,
    need_browser,
    open_page,
    read_closed_trial,
    row_of,
    screenshot,
    select_option,
    wait_for_text,
    wait_until,
    write_short_protocol,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

PAUSES_S = (2.0, 35.0, 120.0)

#: Keeps the text of Review's "Opening ..." note whenever one is drawn (it lasts only while the
#: file is read, which can be over before a slow click returns).
WATCH_OPENING = """() => {
  window.__opening = '';
  new MutationObserver(() => {
    const el = document.querySelector('[data-testid="review-opening"]');
    if (el) window.__opening = el.textContent;
  }).observe(document.body, { childList: true, subtree: true, characterData: true });
}"""

#: Per chart shown (viser's uPlot test hook): how many separate runs its "paused" series draws.
PAUSE_BANDS = """() => Object.values(window.__viserTestpoints.uplots).map(({ chart: u }) => {
  const i = u.series.findIndex((s) => s.label === 'paused');
  if (i < 0) return 0;
  let runs = 0, on = false;
  for (const y of u.data[i]) {
    const now = Number.isFinite(y);
    if (now && !on) runs++;
    on = now;
  }
  return runs;
})"""


def test_a_trial_paused_three_times_is_recorded_analysed_exported_and_reviewed(
    tmp_path, capsys
) -> None:
    need_browser()
    # Written before the console starts, which lists the protocols it finds then.
    write_short_protocol(
        tmp_path / "data", name="pause_line", period=6.0, cycles="assist, resist, assist"
    )  # 18 s of motion: three pauses, each with two clicks that can take seconds, fit in it
    stack = Stack(tmp_path, period=3.0, settle=0.5)
    try:
        with browser(1280, 720) as ctx:
            page = open_page(ctx, stack.dashboard_url, "controller connected")
            fill_text(page, "New subject ID", "sub-01")
            button(page, "Create subject").click()
            wait_for_text(page, "subject sub-01 created")
            for name in ("FHA", "FVA", "MPVA"):  # FLA only: one trial
                row_of(page, name).locator("input").first.click()
            select_option(page, "Subject", "sub-01")
            select_option(page, "Protocol", "pause_line")
            button(page, "Plan session").click()
            wait_for_text(page, "sub-01 ses-01 planned on pause_line")
            button(page, START).click()
            wait_until(lambda: stack.status().trial_state == "running", 60)
            held: list[float] = []  # from paused seen to running seen again, here
            for pause in PAUSES_S:
                time.sleep(1.5)
                button(page, "Pause").click()
                wait_until(lambda: stack.status().trial_state == "paused", 15)
                since = time.monotonic()
                time.sleep(pause)
                button(page, "Resume").click()  # may take seconds on a loaded machine
                wait_until(lambda: stack.status().trial_state == "running", 15)
                held.append(time.monotonic() - since)
            wait_for_text(page, "waiting for the subject's questionnaire", 60)
            fill_text(page, "Skip reason", "pause test: no subject")
            button(page, "Skip questionnaire...").click()
            button(page, "Skip the TLX").click()

            with Ledger(stack.data) as led:
                wait_until(lambda: [t.status for t in led.trials("sub-01")] == ["complete"], 30)
                path = led.mcap_file(led.trials("sub-01")[0])
            td = read_closed_trial(path, validate=True)
            spans = td.pauses
            assert len(spans) == 3
            # Each recorded pause lasts at least as long as the test slept in it and no longer
            # than it saw it (plus a status poll, 0.5 s, at either end).
            for span, pause, seen in zip(spans, PAUSES_S, held, strict=True):
                assert pause - 0.2 < span.duration_s < seen + 1.2, (spans, held)
            ts = td.timeseries
            cut = ts[ts["trial_state"] != "paused"].drop(columns=["trial_state"])
            assert len(cut) < len(ts) - 100 * (sum(PAUSES_S) - 3)
            got, want = trial_metrics(ts), trial_metrics(cut)
            assert np.isfinite(got["kdot_path"]) and np.isfinite(got["rmse"])
            assert got == pytest.approx(want, rel=0, abs=0, nan_ok=True)

            result = export_subject(stack.data, "sub-01", tmp_path / "sub-01.zip")
            assert len(result.trials) == 1 and not result.skipped, result.skipped
            capsys.readouterr()
            assert main(["analyze", str(stack.data), "--out", str(tmp_path / "report")]) == 0
            out = capsys.readouterr().out
            assert "3 pause(s)" in out and "left out of every metric" in out
            per_trial = pd.read_csv(tmp_path / "report" / "per_trial.csv")
            assert list(per_trial["strategy"]) == ["fla"]

            page.get_by_role("tab", name="Review").click()
            select_option(page, "Recorded trial", "sub-01 ses-01 run-01 FLA pause_line (complete)")
            page.evaluate(WATCH_OPENING)
            button(page, "Open trial").click()
            # Three minutes of trial (34 MB) took 42 s to open in the console on an idle 2-core
            # machine; the panel said so while it read.
            wait_for_text(page, BANNER_RECORDED, 180)
            assert "Opening sub-01 ses-01 run-01 FLA" in page.evaluate("window.__opening"), (
                page.evaluate("window.__opening")
            )
            wait_until(lambda: page.evaluate(PAUSE_BANDS) == [3] * 5, 20)
            screenshot(page, "review_three_pauses")
    finally:
        stack.close()
