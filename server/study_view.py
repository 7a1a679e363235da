"""What the dashboard's study panel shows: the subject, the session, its plan, the next step.

:func:`study_view` composes the panel's :class:`ui.study_panel.StudyView` from the manager's
snapshot, the ledger and the subject the experimenter picked last.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from data.study.ledger import Ledger
from ui.actions import ForceSourceOption
from ui.study_panel import StudyView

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
) -> StudyView:
    """The study panel for `snap`; `selected_subject` is the experimenter's last pick and
    `controller` the link's readiness ('ok', 'waiting', 'lost', 'hold')."""
    subjects = tuple(ledger.subjects())
    subject = selected_subject
    if subject not in subjects:
        subject = snap.subject if snap.subject in subjects else None
    if subject is None and subjects:
        subject = subjects[-1]
    sessions = tuple(ledger.sessions(subject)) if subject else ()
    fs = snap.force_source
    fs_label = next(
        (o.label for o in force_options if (o.kind, o.subject) == (fs.kind, fs.subject)),
        f"virtual subject {fs.subject}",
    )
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
        plan=snap.plan,
        current=snap.current,
        questionnaire=snap.questionnaire,
        trial_line=trial_line(snap),
        suggested_subject=suggest_subject(subjects),
        default_protocol=DEFAULT_PROTOCOL,
        controller=controller,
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
