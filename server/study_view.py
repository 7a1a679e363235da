"""What the dashboard's study panel shows: the subject, the session, its plan, the next step.

:func:`study_view` composes the panel's :class:`ui.study_panel.StudyView` from the manager's
snapshot, the ledger, the subject the experimenter picked last and the subject screen's
connection.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

from data.study.ledger import Ledger
from ui.actions import ForceSourceOption
from ui.study_panel import StudyView

from .subject_screen import ScreenPresence
from .trial_state import ManagerSnapshot

#: The protocol the panel offers first.
DEFAULT_PROTOCOL = "straight_line"


def study_view(
    snap: ManagerSnapshot,
    ledger: Ledger,
    protocols: Sequence[str],
    force_options: Sequence[ForceSourceOption],
    selected_subject: str | None,
    controller: str,
    screen: ScreenPresence,
) -> StudyView:
    """The study panel for `snap`. The Subject dropdown shows the open session's subject (the
    one every trial is recorded under); with no session open, `selected_subject`, the
    experimenter's last pick. `controller` is the link's readiness ('ok', 'waiting', 'lost',
    'hold') and `screen` the subject screen's connection."""
    subjects = tuple(ledger.subjects())
    if snap.subject in subjects:
        subject: str | None = snap.subject
    elif selected_subject in subjects:
        subject = selected_subject
    else:
        subject = subjects[-1] if subjects else None
    sessions = tuple(ledger.sessions(subject)) if subject else ()
    fs = snap.force_source
    fs_label = next(
        (o.label for o in force_options if (o.kind, o.subject) == (fs.kind, fs.subject)),
        f"virtual subject {fs.subject}",
    )
    recording = f"{snap.subject} {snap.session}" if snap.subject and snap.session else None
    seen = ""
    if screen.last_seen is not None:
        seen = time.strftime("%H:%M:%S", time.localtime(screen.last_seen))
    return StudyView(
        state=snap.state,
        message=snap.message,
        error=snap.error,
        subjects=subjects,
        sessions=sessions,
        protocols=tuple(protocols),
        force_sources=tuple(force_options),
        force_source=fs_label,
        subject=subject,
        session=snap.session if snap.subject == subject else (sessions[-1] if sessions else None),
        recording=recording,
        plan=snap.plan,
        current=snap.current,
        last=snap.last,
        upcoming=snap.upcoming,
        slots=snap.slots,
        passed=snap.passed,
        skipped_tlx=snap.skipped_tlx,
        next_run=snap.next_run,
        questionnaire=snap.questionnaire,
        trial_line=trial_line(snap),
        suggested_subject=suggest_subject(subjects),
        default_protocol=DEFAULT_PROTOCOL,
        controller=controller,
        screen_pages=screen.connected,
        screen_last_seen=seen,
    )


def suggest_subject(subjects: tuple[str, ...]) -> str:
    """The first free pseudonym sub-NN."""
    used = set(subjects)
    for i in range(1, 1000):
        cand = f"sub-{i:02d}"
        if cand not in used:
            return cand
    return "sub-01"


def trial_line(snap: ManagerSnapshot) -> str:
    """Where the running trial is, in words ("" outside trials)."""
    p = snap.progress
    if snap.state not in ("running", "paused", "stopping") or p.n_cycles == 0:
        return ""
    if p.cycle < 0:
        return f"settling - t {p.t:.1f} s (moving to the start of the path, then holding)"
    left = "" if p.cycle_left is None else f" - {math.ceil(p.cycle_left)} s left in this cycle"
    head = f"cycle {p.cycle + 1} of {p.n_cycles}: {p.phase}{left}"
    return f"{head} (t {p.t:.1f} of {p.duration:.1f} s)"
