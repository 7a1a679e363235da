"""The trial steps of the trial manager: start, pause, resume, abort, the controller's events.

A mixin of :class:`server.trial_manager.TrialManager`, which holds the state declared here and
runs every step on its worker thread. A step returns the dashboard's message or raises
:class:`ManagerError` with the reason.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, cast

from data.config import SubjectParams, SubjectSet, strategy_config
from data.study.ledger import Ledger, TrialRecord
from data.trialfiles.foxglove import GEOMETRY_ATTACHMENT
from data.trialfiles.layout import RecorderError, trial_metadata
from data.trialfiles.writer import TrialRecorder
from data.wire.commands import (
    CommandReply,
    ConfigureRequest,
    ForceSourceRequest,
    LoadProtocolRequest,
)
from data.wire.events import SafetyEvent, TrialEvent

from .protocol_library import ProtocolLibrary
from .trial_state import (
    ACTIVE_STATES,
    ActiveTrial,
    Controller,
    ForceSourceChoice,
    ManagerError,
    ManagerSnapshot,
    RecorderFactory,
    State,
    TrialProgress,
)

log = logging.getLogger("phri.console.trials")


class TrialSteps:
    """Running trials on the controller and recording them (a mixin of TrialManager)."""

    ledger: Ledger
    controller: Controller
    protocols: ProtocolLibrary
    subjects: SubjectSet
    recorder_factory: RecorderFactory
    rig: str
    extra_metadata: dict[str, Any]
    _snap: ManagerSnapshot
    _active: ActiveTrial | None
    _recorder: TrialRecorder | None
    _progress: TrialProgress
    _controller_was_lost: bool
    _robot_texts: dict[str, str]
    _update: Callable[..., None]
    _refresh_plan: Callable[..., None]
    _state: Callable[[], State]
    _require_idle: Callable[[str], None]
    _open: Callable[[str, str], str]
    _note: Callable[..., None]
    _recorder_frames_off: Callable[[], None]
    _close_recorder: Callable[[], None]
    _block_ends: Callable[[TrialRecord], bool]
    _tlx_title: Callable[[TrialRecord], str]
    _settle_between: Callable[[], None]

    def _do_set_force_source(self, kind: str, subject: str | None = None) -> str:
        if kind == "subject":
            self.subjects.get(str(subject))
        elif kind not in ("mouse", "none"):
            raise ManagerError(f"unknown force source {kind!r}: subject, mouse or none")
        choice = ForceSourceChoice(kind, subject if kind == "subject" else None)  # type: ignore[arg-type]
        self._update(force_source=choice)
        if self._state() in ACTIVE_STATES:
            return f"force source {choice.label} from the next trial"
        if self.controller.present and choice.kind != "subject":
            # Outside trials the controller takes it at once, so the mouse can push the arm;
            # a virtual subject is only set at the start of a trial (it follows the protocol).
            self._command("force_source", self._force_request(choice))
        return f"force source: {choice.label}"

    def _do_send_protocol(self, name: str) -> str:
        self._require_idle("load a protocol")
        entry = self.protocols.get(name)
        if not self.controller.present:
            raise ManagerError("the controller is not connected: the path was not sent")
        reply = self._command("load_protocol", LoadProtocolRequest(protocol=entry.config))
        return reply.message or f"protocol {name} loaded"

    def _do_tare(self) -> str:
        return self._command("tare").message or "tare started"

    def _do_start(self) -> str:
        s = self._snap
        if s.state not in ("ready", "between"):
            raise ManagerError(
                {
                    "no_session": "nothing to start: open or plan a session first",
                    "complete": "the session is complete: every planned trial is done",
                }.get(s.state, f"cannot start: a trial is {s.state}")
            )
        if s.questionnaire:
            raise ManagerError("the subject's questionnaire is pending: wait for it or skip it")
        if s.current is None or s.current.status not in ("planned", "running"):
            assert s.subject is not None and s.session is not None
            opened = self._open(s.subject, s.session)  # after a trial: the next pending one
            s = self._snap
            if s.questionnaire:  # a TLX the session still owes comes first
                raise ManagerError(opened)
            if s.current is None:
                raise ManagerError("every planned trial is complete")
        return self._start_trial(s.current, practice=False)

    def _do_start_practice(self, strategy: str, protocol: str) -> str:
        s = self._snap
        if s.subject is None or s.session is None:
            raise ManagerError("open or plan a session first (practice trials belong to one)")
        self._require_idle("start a practice trial")
        if s.questionnaire:
            raise ManagerError("the subject's questionnaire is pending: wait for it or skip it")
        strategy_config(strategy)
        self.protocols.get(protocol)
        rec = self.ledger.add_trial(s.subject, s.session, protocol, strategy)
        return self._start_trial(rec, practice=True)

    def _start_trial(self, rec: TrialRecord, practice: bool) -> str:
        if not self.controller.present:
            raise ManagerError("the controller is not connected: start `phri controller` first")
        if rec.status == "running":
            # A stale 'running' row (a crash that recovery could not see): close it first.
            self.ledger.mark_interrupted(rec.trial_id, None, None, note="found running at start")
            nxt = self.ledger.next_pending_trial(rec.subject_id, rec.session_id)
            if nxt is None:
                raise ManagerError("the plan is complete")
            rec = nxt
        self._close_recorder()
        entry = self.protocols.get(rec.protocol)
        strategy = strategy_config(rec.strategy)
        source = self._snap.force_source
        self._update(
            state="starting",
            current=rec,
            practice=practice,
            message=f"configuring {rec.strategy.upper()} (a solver may take a few seconds)...",
            error=False,
        )
        try:
            self._command("configure", ConfigureRequest(strategy=strategy.name))
            self._command("load_protocol", LoadProtocolRequest(protocol=entry.config))
            self._command("force_source", self._force_request(source))
        except ManagerError:
            self._refresh_plan(state="ready" if not practice else "between")
            raise
        started = self.ledger.start_trial(rec.trial_id)
        path = self.ledger.mcap_file(started)
        params = self._subject_params(source)
        metadata = trial_metadata(
            started.subject_id,
            started.session_id,
            int(started.run or 0),
            strategy,
            entry.config,
            virtual_subject=params,
            trial_id=started.trial_id,
            order_index=started.order_index,
            practice=practice,
            force_source=source.label,
            rig=self.rig,
            **self._robot_metadata(),
            subject_screen={
                "feedback": entry.config.subject_feedback,
                "stop": entry.config.subject_stop,
            },
            **self.extra_metadata,
        )
        attachments = [
            (f"protocol/{entry.config.name}.yaml", "application/yaml", entry.text.encode())
        ]
        if entry.path_text:
            attachments.append(
                (
                    f"path/{entry.config.name}.path.yaml",
                    "application/yaml",
                    entry.path_text.encode(),
                )
            )
        model = self._robot_text("robot_model")
        if model:
            attachments.append(("robot/model.mjcf.xml", "application/xml", model.encode()))
        description = self._robot_text("robot_description")
        if description:
            attachments.append(("robot/description.json", "application/json", description.encode()))
        geometry = self._robot_text("robot_geometry")
        if geometry:  # the recorder draws the arm in /tf and /scene from it
            attachments.append((GEOMETRY_ATTACHMENT, "application/json", geometry.encode()))
        try:
            recorder = self.recorder_factory(path, metadata, attachments)
        except RecorderError as exc:
            self.ledger.finish_trial(started.trial_id, "aborted", 0, note=f"recorder: {exc}")
            self._refresh_plan(
                state="between", current=None, last=self.ledger.trial(started.trial_id)
            )
            raise
        active = ActiveTrial(started, entry, strategy, source, recorder)
        self._active = active
        self._progress = TrialProgress(
            n_cycles=len(entry.config.cycles), duration=entry.config.duration
        )
        recorder.console_event(
            "command",
            "configure",
            strategy=strategy.name,
            protocol=entry.config.name,
            force_source=source.label,
        )
        self._recorder = recorder
        recorder.mark_phase("start_requested", 0.0)
        try:
            reply = self._command("start")
        except ManagerError as exc:
            self._end_active("aborted", f"start refused: {exc}")
            raise
        recorder.console_event("command", "start", message=reply.message)
        self._refresh_plan(state="running", current=started, last=None)
        kind = (
            "practice trial"
            if practice
            else f"trial {cast(int, started.order_index) + 1} of {self._snap.slots}"
        )
        return (
            f"{started.subject_id} {started.session_id}: {kind} running: "
            f"{strategy.name.upper()} on {entry.config.name}, run {started.run}"
        )

    def _robot_metadata(self) -> dict[str, Any]:
        """The arm the controller drives, where it placed a protocol given relative to the home
        pose, its payload, its F/T filter and its driver's report (from its status; empty for a
        controller that does not say)."""
        status = self.controller.status
        if status is None or not status.robot:
            return {}
        payload = {"payload": status.payload.model_dump()} if status.payload is not None else {}
        # A robot driver's report as the trial starts (each frame's timing then records how
        # old the controller's sample was and its robot stamp to arrival).
        driver = {"driver": status.driver.model_dump()} if status.driver is not None else {}
        ft_filter = {"cutoff_hz": status.ft_cutoff_hz, "filter": status.ft_filter}
        return {
            "robot": status.robot,
            "home_point": status.home_point,
            "ft_filter": ft_filter,
            **payload,
            **driver,
        }

    def _robot_text(self, command: str) -> str:
        """What the controller's read-only `command` answers (robot_model: its MJCF,
        robot_geometry: its geometry's JSON), asked once per connection; "" if it has none."""
        text = self._robot_texts.get(command)
        if text is None:
            try:
                text = self.controller.call(command, None, timeout=5.0).message
            except Exception as exc:  # an older controller, or one without a model
                log.info("nothing from the controller's %s: %s", command, exc)
                text = ""
            self._robot_texts[command] = text
        return text

    def _force_request(self, source: ForceSourceChoice) -> ForceSourceRequest:
        if source.kind == "subject":
            return ForceSourceRequest(kind="subject", subject_params=self._subject_params(source))
        return ForceSourceRequest(kind=source.kind)

    def _subject_params(self, source: ForceSourceChoice) -> SubjectParams | None:
        return self.subjects.get(str(source.subject)) if source.kind == "subject" else None

    def _command(self, name: str, request: Any = None) -> CommandReply:
        from .controller_client import ControllerError

        try:
            reply = self.controller.call(name, request)
        except ControllerError as exc:
            rec = self._recorder
            if rec is not None:
                rec.console_event("command", name, ok=False, error=str(exc))
            raise ManagerError(str(exc)) from None
        return reply

    def _do_pause(self) -> str:
        if self._state() != "running":
            raise ManagerError(f"no running trial to pause (trial is {self._state()})")
        reply = self._command("pause")
        self._note("command", "pause", reply.message)
        self._update(state="paused")
        return "trial paused"

    def _do_resume(self) -> str:
        if self._state() != "paused":
            raise ManagerError(f"no paused trial to resume (trial is {self._state()})")
        reply = self._command("resume")
        self._note("command", "resume", reply.message)
        self._update(state="running")
        return "trial resumed"

    def _do_abort(self) -> str:
        active = self._active
        if self._state() not in ("running", "paused") or active is None:
            raise ManagerError(f"no trial to abort (trial is {self._state()})")
        active.stop_requested = True
        reply = self._command("stop")
        self._note("command", "stop", reply.message)
        self._update(state="stopping")  # the controller's 'done' event ends the trial
        return "stopping the trial..."

    def _do_release(self) -> str:
        self._require_idle("release a safety hold")
        reply = self._command("release")
        return reply.message or "hold released"

    def _do_event(self, event: TrialEvent | SafetyEvent) -> str:
        active = self._active
        if active is None or active.ended:
            if isinstance(event, SafetyEvent) and event.kind != "released":
                self._update(message=f"safety: {event.reason}", error=True)
            return ""
        if isinstance(event, SafetyEvent):
            if event.kind == "passivity":
                self._note("note", "passivity", event.reason)
                self._update(message=f"passivity monitor: {event.reason}", error=True)
            return ""
        # Events come on their own (higher-priority) Zenoh lane and may arrive late: only a
        # resume or a pause (by its previous state) flips paused/running, never a stale start.
        if event.state == "running" and event.previous == "paused" and self._state() == "paused":
            self._update(state="running")
        elif event.state == "paused" and self._state() == "running":
            self._update(state="paused")
        elif event.state == "done":
            if active.stop_requested:
                self._end_active("aborted", "aborted by the experimenter")
            else:
                self._end_active("complete", "")
        elif event.state == "holding":
            self._end_active("aborted", f"safety hold: {event.reason}")
        elif event.state == "idle" and event.previous in ("running", "paused"):
            self._end_active("aborted", event.reason or "stopped by the controller")
        return ""

    def _do_presence(self, present: bool) -> str:
        self._robot_texts.clear()  # ask the (maybe another) controller again
        if present:
            if self._controller_was_lost:  # the first connection needs no message
                self._controller_was_lost = False
                self._update(message="controller connected again", error=False)
            return ""
        self._controller_was_lost = True
        active = self._active
        if active is not None and not active.ended:
            self._end_active("interrupted", "the controller was lost during the trial")
        else:
            self._update(message="controller lost", error=True)
        return ""

    def _end_active(self, status: str, note: str) -> None:
        """Close the trial in the ledger; keep the recorder for the TLX if a block ended."""
        active = self._active
        if active is None or active.ended:
            return
        active.ended = True
        active.end_status = status
        active.note = note
        self._recorder_frames_off()
        rec = active.recorder
        stats = rec.stats() if rec is not None else None
        count = stats.written + stats.queued if stats is not None else None
        if rec is not None:
            rec.mark_phase(f"trial_{status}", self._progress.t, note=note)
        tid = active.record.trial_id
        if status == "interrupted":
            kept = self._progress.t
            record = self.ledger.mark_interrupted(tid, count, kept, note=note)
        else:
            record = self.ledger.finish_trial(tid, status, count, note=note)  # type: ignore[arg-type]
        practice = active.record.order_index is None
        ask = status == "complete" and not practice and self._block_ends(record)
        if ask:
            self._update(questionnaire=self._tlx_title(record), questionnaire_trial=tid)
        else:
            self._close_recorder()
        self._active = None if not ask else active
        text = {
            "complete": f"trial complete: {record.strategy.upper()} run {record.run}",
            "aborted": f"trial aborted ({note})",
            "interrupted": f"trial interrupted ({note}); data kept in {record.mcap_path}",
        }[status]
        if ask:
            text += "; the subject is answering the TLX"
        self._refresh_plan(
            state="between", last=record, current=record, message=text, error=status != "complete"
        )
        if status == "complete":
            self._settle_between()
