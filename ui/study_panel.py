"""Study management on the dashboard: subjects, sessions (Latin-square plans), trials.

The panel holds no study logic: its controls call ``on_action(action, client)`` with a typed
action of ui/actions.py, and the console renders the trial manager's state back through
:meth:`StudyPanel.show`.
"""

from __future__ import annotations

import html
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import viser

from data.config import STRATEGY_NAMES
from data.study.ledger import TrialRecord

from .actions import (
    AbortTrial,
    ChooseForceSource,
    CreateSubject,
    ForceSourceOption,
    NextTrial,
    OnAction,
    OpenSession,
    PauseTrial,
    PlanSession,
    ResumeTrial,
    SelectSubject,
    SkipQuestionnaire,
    StartPractice,
    StartTrial,
)

NO_CHOICE = "(none)"


def _chosen(value: str) -> str | None:
    """A dropdown's value, None for its "(none)" entry."""
    return None if value == NO_CHOICE else value


#: Why no trial can start, by StudyView.controller.
BLOCKED = {
    "waiting": "no trial can start: the controller is not connected yet",
    "lost": "no trial can start: the controller is lost (see the Live panel)",
    "hold": "no trial can start during a safety hold: press Release safety hold first",
}

#: How the trial manager's states read in the page.
STATE_LABELS = {
    "no_session": "no session open",
    "ready": "ready to start",
    "starting": "starting (configuring the controller)",
    "running": "running",
    "paused": "paused",
    "stopping": "stopping",
    "between": "between trials",
    "complete": "session complete",
}

STATUS_COLORS = {
    "planned": "#868e96",
    "running": "#1971c2",
    "complete": "#2b8a3e",
    "aborted": "#e67700",
    "interrupted": "#c92a2a",
}


@dataclass(frozen=True)
class StudyView:
    """What the study panel shows (built by the console from the trial manager's snapshot)."""

    state: str = "no_session"
    message: str = ""
    error: bool = False
    subjects: tuple[str, ...] = ()
    sessions: tuple[str, ...] = ()
    protocols: tuple[str, ...] = ()
    force_sources: tuple[ForceSourceOption, ...] = ()
    force_source: str = ""
    subject: str | None = None
    session: str | None = None
    plan: tuple[TrialRecord, ...] = ()
    current: TrialRecord | None = None
    questionnaire: str | None = None
    trial_line: str = ""  #: e.g. "Cycle 2 of 3 - assist - 4 s left"
    suggested_subject: str = "sub-01"
    default_protocol: str | None = None  #: selected when the dropdown holds no valid choice
    controller: str = "ok"  #: "ok", or why no trial can start: "waiting", "lost", "hold"
    extra: dict[str, str] = field(default_factory=dict)


def plan_html(plan: Sequence[TrialRecord], current: TrialRecord | None) -> str:
    """The session plan (every attempt) as an HTML table."""
    if not plan:
        return '<div style="color:#868e96;font-size:0.85em">No session open.</div>'
    rows = []
    for t in plan:
        slot = "practice" if t.order_index is None else f"{t.order_index + 1}"
        color = STATUS_COLORS.get(t.status, "#495057")
        mark = " &#9664;" if current is not None and t.trial_id == current.trial_id else ""
        run = "-" if t.run is None else f"{t.run:02d}"
        rows.append(
            f"<tr><td>{slot}</td><td><b>{html.escape(t.strategy.upper())}</b></td>"
            f"<td>{html.escape(t.protocol)}</td><td>{run}</td>"
            f'<td style="color:{color};font-weight:600">{t.status}{mark}</td></tr>'
        )
    head = "<tr><th>#</th><th>strategy</th><th>protocol</th><th>run</th><th>status</th></tr>"
    return (
        '<table data-testid="plan" style="font-size:0.82em;width:100%;text-align:left">'
        f"{head}{''.join(rows)}</table>"
    )


def message_html(text: str, error: bool) -> str:
    """An info or error line."""
    if not text:
        return ""
    color, bg = ("#c92a2a", "#fff5f5") if error else ("#1864ab", "#e7f5ff")
    return (
        f'<div data-testid="study-message" style="color:{color};background:{bg};'
        f'border-radius:6px;padding:6px 8px;font-size:0.88em">{html.escape(text)}</div>'
    )


class StudyPanel:
    """Subjects, sessions and trial controls, in the current GUI container."""

    def __init__(self, gui: viser.GuiApi, on_action: OnAction) -> None:
        self._gui = gui
        self._act = on_action
        self._force_options: dict[str, ForceSourceOption] = {}
        self._lock = threading.Lock()
        self._shown: dict[str, object] = {}
        self.message = gui.add_html("")

        with gui.add_folder("Subjects"):
            self.new_subject = gui.add_text("New subject ID", "sub-01", hint="e.g. sub-01, sub-P03")
            self.create_subject = gui.add_button("Create subject", icon=viser.Icon.USER_PLUS)
            self.subject = gui.add_dropdown("Subject", (NO_CHOICE,), initial_value=NO_CHOICE)

        with gui.add_folder("Session"):
            self.session_id = gui.add_text("Session ID", "ses-01")
            self.protocol = gui.add_dropdown("Protocol", (NO_CHOICE,), initial_value=NO_CHOICE)
            self.strategies = {
                s: gui.add_checkbox(s.upper(), True, hint=f"include {s.upper()} in the plan")
                for s in STRATEGY_NAMES
            }
            self.repetitions = gui.add_number("Repetitions", 1, min=1, max=10, step=1)
            self.plan_session = gui.add_button("Plan session", icon=viser.Icon.LIST_NUMBERS)
            self.existing = gui.add_dropdown("Session", (NO_CHOICE,), initial_value=NO_CHOICE)
            self.open_session = gui.add_button("Open / resume session", color="gray")

        with gui.add_folder("Trial"):
            self.force_source = gui.add_dropdown(
                "Force source", (NO_CHOICE,), initial_value=NO_CHOICE
            )
            self.trial_info = gui.add_html("")
            self.start = gui.add_button("Start trial", color="green", icon=viser.Icon.PLAYER_PLAY)
            self.pause = gui.add_button("Pause", color="yellow", disabled=True)
            self.resume = gui.add_button("Resume", color="teal", disabled=True)
            self.abort = gui.add_button("Abort trial", color="red", disabled=True)
            self.next = gui.add_button("Next trial", color="blue", disabled=True)
            self.skip_reason = gui.add_text(
                "Skip reason", "", hint="why the TLX is skipped (kept in the ledger)", visible=False
            )
            self.skip = gui.add_button("Skip questionnaire", color="gray", visible=False)
            self.plan_table = gui.add_html(plan_html((), None))
            self.practice_strategy = gui.add_dropdown(
                "Practice with", tuple(s.upper() for s in STRATEGY_NAMES), initial_value="FLA"
            )
            self.practice = gui.add_button("Run practice trial", color="gray")

        self.create_subject.on_click(
            lambda e: self._act(CreateSubject(self.new_subject.value), e.client)
        )
        self.subject.on_update(self._subject_changed)
        self.plan_session.on_click(self._plan)
        self.open_session.on_click(
            lambda e: self._act(
                OpenSession(_chosen(self.subject.value), _chosen(self.existing.value)), e.client
            )
        )
        self.force_source.on_update(self._force_changed)
        for action, btn in (
            (StartTrial(), self.start),
            (PauseTrial(), self.pause),
            (ResumeTrial(), self.resume),
            (AbortTrial(), self.abort),
            (NextTrial(), self.next),
        ):
            btn.on_click(lambda e, a=action: self._act(a, e.client))
        self.skip.on_click(
            lambda e: self._act(SkipQuestionnaire(self.skip_reason.value.strip()), e.client)
        )
        self.practice.on_click(
            lambda e: self._act(
                StartPractice(self.practice_strategy.value.lower(), _chosen(self.protocol.value)),
                e.client,
            )
        )

    # ---------------------------------------------------------------- events

    def _subject_changed(self, event: viser.GuiEvent) -> None:
        if event.client is not None:
            self._act(SelectSubject(_chosen(self.subject.value)), event.client)

    def _force_changed(self, event: viser.GuiEvent) -> None:
        if event.client is not None:
            option = self._force_options.get(self.force_source.value)
            if option is not None:
                self._act(ChooseForceSource(option.kind, option.subject), event.client)

    def _plan(self, event: viser.GuiEvent) -> None:
        chosen = [s for s, box in self.strategies.items() if box.value]
        self._act(
            PlanSession(
                subject_id=_chosen(self.subject.value),
                session_id=self.session_id.value,
                protocol=_chosen(self.protocol.value),
                strategies=tuple(chosen),
                repetitions=int(self.repetitions.value),
            ),
            event.client,
        )

    # ---------------------------------------------------------------- rendering

    def _show_skip(self, pending: object) -> None:
        """The skip button and its reason field while a TLX is pending (the field cleared)."""
        self.skip.visible = bool(pending)
        self.skip_reason.visible = bool(pending)
        if pending:
            self.skip_reason.value = ""

    def _set(self, key: str, value: object, apply: Callable[[object], None]) -> None:
        if self._shown.get(key) != value:
            self._shown[key] = value
            apply(value)

    def _options(
        self, handle: viser.GuiDropdownHandle, options: Sequence[str], value: str | None
    ) -> None:
        opts = tuple(options) or (NO_CHOICE,)
        key = f"opts:{id(handle)}"
        if self._shown.get(key) != opts:
            self._shown[key] = opts
            handle.options = opts
        if value is not None and value in opts and handle.value != value:
            handle.value = value

    def show(self, v: StudyView) -> None:
        """Render the view (only what changed is sent to the browsers)."""
        with self._lock:
            self._set(
                "msg",
                (v.message, v.error),
                lambda m: setattr(
                    self.message,
                    "content",
                    message_html(*m),  # type: ignore[misc]
                ),
            )
            self._options(self.subject, v.subjects, v.subject)
            self._options(self.existing, v.sessions, v.session)
            self._options(self.protocol, v.protocols, None)
            if v.default_protocol in v.protocols and "default_protocol" not in self._shown:
                self._shown["default_protocol"] = v.default_protocol  # once, at start
                self.protocol.value = v.default_protocol
            self._force_options = {o.label: o for o in v.force_sources}
            self._options(self.force_source, tuple(self._force_options), v.force_source)
            if v.suggested_subject:
                self._set(
                    "suggest", v.suggested_subject, lambda s: setattr(self.new_subject, "value", s)
                )
            active = v.state in ("starting", "running", "paused", "stopping")
            pending = v.questionnaire is not None
            blocked = v.controller != "ok"
            states = {
                "start": not (v.state in ("ready", "between") and not pending) or blocked,
                "pause": v.state != "running",
                "resume": v.state != "paused",
                "abort": v.state not in ("running", "paused"),
                "next": active or pending or v.session is None,
                "plan": active,
                "open": active,
                "practice": active or pending or v.session is None or blocked,
            }
            for key, btn in (
                ("start", self.start),
                ("pause", self.pause),
                ("resume", self.resume),
                ("abort", self.abort),
                ("next", self.next),
                ("plan", self.plan_session),
                ("open", self.open_session),
                ("practice", self.practice),
            ):
                self._set(f"dis:{key}", states[key], lambda d, b=btn: setattr(b, "disabled", d))
            self._set("skip", pending, self._show_skip)
            self._set(
                "plan_table",
                (v.plan, v.current),
                lambda pc: setattr(
                    self.plan_table,
                    "content",
                    plan_html(*pc),  # type: ignore[misc]
                ),
            )
            self._set(
                "trial_info", self._trial_html(v), lambda h: setattr(self.trial_info, "content", h)
            )

    @staticmethod
    def _trial_html(v: StudyView) -> str:
        lines = []
        head = {"no_session": "No session", "complete": "Session complete"}.get(v.state, "")
        if v.subject and v.session:
            lines.append(f"<b>{html.escape(v.subject)} {html.escape(v.session)}</b>")
        cur = v.current
        if cur is not None and v.state != "complete":
            slot = "practice" if cur.order_index is None else f"trial {cur.order_index + 1}"
            done = v.state == "between"
            verb = "last" if done else ("now" if v.state in ("running", "paused") else "next")
            lines.append(
                f"{verb}: {slot}, <b>{html.escape(cur.strategy.upper())}</b> on "
                f"{html.escape(cur.protocol)}"
                + (f", run {cur.run:02d}" if cur.run else "")
                + (f" ({cur.status})" if done else "")
            )
        elif head:
            lines.append(head)
        lines.append(f"state: <b>{html.escape(STATE_LABELS.get(v.state, v.state))}</b>")
        if v.trial_line:
            lines.append(f'<span data-testid="countdown">{html.escape(v.trial_line)}</span>')
        if v.questionnaire:
            lines.append(
                '<span style="color:#1864ab">waiting for the subject\'s questionnaire: '
                f"{html.escape(v.questionnaire)}</span>"
            )
        why = BLOCKED.get(v.controller)
        if why and v.state not in ("running", "paused", "stopping"):
            lines.append(f'<span data-testid="start-blocked" style="color:#c92a2a">{why}</span>')
        return (
            '<div data-testid="trial-info" style="font-size:0.9em;line-height:1.5">'
            + "<br>".join(lines)
            + "</div>"
        )
