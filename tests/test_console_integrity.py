"""Session integrity and the experimenter's flow, in headless Chromium against real processes:
the trial panel names the subject every trial is recorded under (choosing another subject
closes the open session), a practice run is kept apart, the subject screen's presence shows
(and warns when it closes mid-trial), the one primary button says what comes next through a
whole session including an abort and a move-on, and a TLX skip needs a reason and a
confirmation and can be asked again."""

from __future__ import annotations

import re

import pytest

from data.study.ledger import Ledger, latin_square_order
from data.study.questionnaires import TLX_INSTRUMENT
from tests.console_support import (
    START,
    Stack,
    browser,
    button,
    fill_text,
    need_browser,
    open_page,
    row_of,
    screenshot,
    select_option,
    wait_for_text,
    wait_until,
)
from tests.test_console_session import answer_tlx

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture
def stack(tmp_path_factory):
    """A fresh console for each attempt (the test walks one session from its start)."""
    need_browser()
    # 9.5 s trials: a Pause after a slow Start click and two waits still finds one running.
    s = Stack(tmp_path_factory.mktemp("integrity"), period=9.0, settle=0.5)
    yield s
    rc = s.close()
    assert rc[0] == 0, (s.root / "console.log").read_text()[-3000:]


@pytest.fixture
def ctx(stack):
    """A browser for the attempt's console."""
    with browser() as c:
        yield c


def primary(page, label: str | re.Pattern) -> object:
    """The primary button once it reads `label`."""
    btn = button(page, label)
    btn.wait_for(timeout=30000)
    return btn


def trial_info(page) -> str:
    return page.get_by_test_id("trial-info").inner_text()


def test_one_subject_per_trial_practice_apart_and_the_buttons_through_a_session(stack, ctx) -> None:
    page = open_page(ctx, stack.dashboard_url, "controller connected")
    assert primary(page, "Plan or open a session first").is_disabled()
    for sid in ("sub-01", "sub-02"):
        fill_text(page, "New subject ID", sid)
        button(page, "Create subject").click()
        wait_for_text(page, f"subject {sid} created")
    wait_for_text(page, "row 2 of the Latin square")  # rows count from 1
    # sub-02's session: FLA and FHA only, in sub-02's counterbalanced order.
    for name in ("FVA", "MPVA"):
        row_of(page, name).locator("input").first.click()
    select_option(page, "Subject", "sub-02")
    select_option(page, "Protocol", "short_line")
    button(page, "Plan session").click()
    first, second = (s.upper() for s in latin_square_order(["fla", "fha"], 1))
    wait_for_text(page, f"sub-02 ses-01 planned on short_line: {first} -> {second}")
    primary(page, f"Start trial 1 of 2: {first}")
    assert "recorded as sub-02 ses-01" in trial_info(page)

    # Choosing sub-01 closes sub-02's session: the panel never offers sub-02's plan under
    # sub-01's name, and nothing can start until a session of the chosen subject is open.
    select_option(page, "Subject", "sub-01")
    wait_for_text(page, "session sub-02 ses-01 closed; sub-01 chosen")
    assert primary(page, "Plan or open a session first").is_disabled()
    assert "No session open" in trial_info(page) and "sub-02" not in trial_info(page)
    screenshot(page, "integrity_other_subject_chosen")
    page.reload()  # the page rebuilt from the console's state says the same
    assert primary(page, "Plan or open a session first").is_disabled()
    select_option(page, "Subject", "sub-02")
    select_option(page, "Session", "ses-01")
    button(page, "Open / resume session").click()
    primary(page, f"Start trial 1 of 2: {first}")
    wait_for_text(page, re.compile(rf"next: trial 1 of 2, {first} on short_line, run 01"))

    # The subject's screen: connected, then closed during a trial (a warning), then back.
    subject = open_page(ctx, stack.subject_url, "Get ready")
    wait_for_text(page, "subject screen: connected")

    # A practice run: kept apart (practice/ folder, marked in Review), the plan untouched.
    select_option(page, "Practice with", "FLA")
    button(page, "Run practice trial").click()
    wait_for_text(page, "sub-02 ses-01: practice trial running: FLA", 60)
    wait_for_text(page, re.compile("trial complete: FLA run 1"), 40)
    primary(page, f"Start trial 1 of 2: {first}")
    with Ledger(stack.data) as led:
        (practice,) = [t for t in led.trials("sub-02") if t.practice]
        assert led.mcap_file(practice).parent.name == "practice"
    page.get_by_role("tab", name="Review").click()
    row_of(page, "Recorded trial").locator("input").first.click()
    page.get_by_role("option", name=re.compile(r"^PRACTICE sub-02 ses-01 run-01 FLA")).wait_for()
    page.keyboard.press("Escape")
    page.get_by_role("tab", name="Study").click()

    # Trial 1 starts with a line naming subject, session, trial, strategy and run.
    primary(page, f"Start trial 1 of 2: {first}").click()
    wait_for_text(page, f"sub-02 ses-01: trial 1 of 2 running: {first} on short_line, run 2", 60)
    assert primary(page, "Trial running").is_disabled()
    # Paused, the trial waits for the experimenter however slow the machine is.
    button(page, "Pause").click()
    wait_for_text(page, "state: paused", 30)
    assert primary(page, "Trial paused").is_disabled()
    subject.close()
    wait_for_text(page, "the trial goes on; reopen the subject screen", 15)
    screenshot(page, "integrity_subject_screen_closed")
    button(page, "Abort trial...").click()  # Abort asks first; keeping the trial keeps it
    button(page, "Keep the trial running").click()
    wait_for_text(page, "state: paused", 10)
    button(page, "Abort trial...").click()
    button(page, "Abort the trial").click()
    wait_for_text(page, re.compile(r"trial aborted \("), 30)
    # After an abort: repeat as a new run, or move on.
    primary(page, f"Repeat trial 1: {first} (new run)")
    move_on = button(page, f"Move on to trial 2 of 2: {second}")
    move_on.wait_for(timeout=15000)
    screenshot(page, "integrity_after_abort")
    move_on.click()
    wait_for_text(page, f"trial 1 ({first}) moved past")
    primary(page, f"Start trial 2 of 2: {second}")
    wait_for_text(page, "moved past")  # in the plan table too
    subject = open_page(ctx, stack.subject_url, "Get ready")
    wait_for_text(page, "subject screen: connected")

    # Trial 2 ends its block: the TLX is asked; the primary button waits for it.
    primary(page, START).click()
    wait_for_text(page, "waiting for the subject's questionnaire", 60)
    assert primary(page, "Next: TLX on the tablet").is_disabled()
    # Skipping needs a reason, then a confirmation; keeping waiting changes nothing.
    button(page, "Skip questionnaire...").click()
    wait_for_text(page, "Skip questionnaire refused")
    wait_for_text(page, "write why the TLX is skipped")
    fill_text(page, "Skip reason", "subject needed a break")
    button(page, "Skip questionnaire...").click()
    wait_for_text(page, "Skip the NASA TLX?")
    screenshot(page, "integrity_skip_confirm")
    button(page, "Keep waiting for the subject").click()
    wait_until(lambda: button(page, "Skip the TLX").count() == 0, 10)
    with Ledger(stack.data) as led:
        assert led.questionnaire_skips("sub-02") == []
    button(page, "Skip questionnaire...").click()
    button(page, "Skip the TLX").click()
    wait_for_text(page, "questionnaire skipped: subject needed a break")
    # Nothing is left to run: the session says it is complete, without an error.
    assert primary(page, "Session complete").is_disabled()
    wait_for_text(page, "state: session complete")
    screenshot(page, "integrity_session_complete")

    # The skipped TLX is asked again; the subject answers it; the ledger keeps both.
    select_option(page, "Skipped TLX", f"run 3 ({second})")
    button(page, "Ask the TLX again").click()
    wait_for_text(subject, "(asked again)", 20)
    answer_tlx(subject)
    wait_for_text(page, "TLX stored", 20)
    with Ledger(stack.data) as led:
        (reask,) = led.questionnaire_reasks("sub-02", TLX_INSTRUMENT)
        (answer,) = led.questionnaires("sub-02", TLX_INSTRUMENT)
        assert reask.skip_reason == "subject needed a break"
        assert answer["trial_id"] == reask.trial_id and led.questionnaire_skips("sub-02") == []
        (passed,) = led.passed_slots("sub-02", "ses-01")
        assert passed.order_index == 0 and "moved on" in passed.reason
        statuses = [(t.order_index, t.run, t.status) for t in led.trials("sub-02", "ses-01")]
    assert statuses == [(0, 2, "aborted"), (1, 3, "complete"), (None, 1, "complete")]
    assert primary(page, "Session complete").is_disabled()
