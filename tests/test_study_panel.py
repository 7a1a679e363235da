"""The study panel's one next step: the primary button's label through a whole session."""

import pytest

from data.study.records import TrialRecord
from ui.study_panel import StudyView, next_step


def trial(tid, slot, strategy, status="planned", run=None):
    return TrialRecord(
        tid, "sub-01", "ses-01", slot, run, strategy, "line", status, None, "", None, None,
        None, None, None, "",
    )  # fmt: skip


PLAN = (trial(1, 0, "fla"), trial(2, 1, "mpva"), trial(3, 2, "fva"))


def view(state, upcoming, **kw):
    return StudyView(state=state, upcoming=upcoming, slots=3, recording="sub-01 ses-01", **kw)


@pytest.mark.parametrize(
    "state,extra,label,does",
    [
        ("no_session", {}, "Plan or open a session first", "wait"),
        ("ready", {}, "Start trial 1 of 3: FLA", "start"),
        ("starting", {}, "Starting the trial...", "wait"),
        ("running", {}, "Trial running", "wait"),
        ("paused", {}, "Trial paused", "wait"),
        ("stopping", {}, "Stopping the trial...", "wait"),
        ("between", {"questionnaire": "Block 1 of 3 finished"}, "Next: TLX on the tablet", "wait"),
        ("complete", {}, "Session complete", "wait"),
    ],
)
def test_the_primary_button_says_what_it_does(state, extra, label, does):
    step = next_step(view(state, PLAN, **extra))
    assert (step.label, step.does, step.move_on) == (label, does, None)


def test_after_a_complete_trial_the_next_slot_is_offered():
    done = trial(1, 0, "fla", "complete", run=1)
    step = next_step(view("between", PLAN[1:], last=done))
    assert (step.label, step.does, step.move_on) == ("Start trial 2 of 3: MPVA", "start", None)
    assert next_step(view("between", (), last=done)).label == "Session complete"


def test_after_an_abort_repeat_or_move_on():
    aborted = trial(2, 1, "mpva", "aborted", run=2)
    step = next_step(view("between", (aborted, PLAN[2]), last=aborted))
    assert step.label == "Repeat trial 2: MPVA (new run)" and step.does == "start"
    assert step.move_on == "Move on to trial 3 of 3: FVA"
    last = trial(3, 2, "fva", "interrupted", run=3)
    assert next_step(view("between", (last,), last=last)).move_on == "Move on (end the session)"
    # An aborted practice trial is no plan slot: the plan goes on as before.
    practice = trial(9, None, "fha", "aborted", run=4)
    step = next_step(view("between", PLAN[1:], last=practice))
    assert (step.label, step.move_on) == ("Start trial 2 of 3: MPVA", None)
