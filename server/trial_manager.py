"""The trial state machine of the console: sessions, trials, the controller, the recorder.

One worker thread owns every state change. Viser callbacks (a thread pool), the controller
link's ingest thread and the subject view all *submit* actions to one queue; the worker
carries them out in order, talks to the controller and the ledger, and publishes a
:class:`ManagerSnapshot` to its listeners after each. Only two things happen outside the
worker, both non-blocking: frames and events go straight from the ingest thread into the open
trial's recorder, and the trial time is noted for the countdown.

States::

    no_session --open/plan--> ready --start--> starting --> running <--> paused
        running/paused --abort--> stopping --controller done--> between (trial aborted)
        running --controller done--> between (trial complete; TLX if a strategy block ended)
        running/paused --safety hold--> between (trial aborted, hold to release)
        running/paused --controller lost--> between (trial interrupted)
        between --next--> ready | complete

A planned trial's slot counts as done once an attempt is complete (:mod:`data.study.ledger`); an
aborted or interrupted attempt is re-planned with the next run number, so "start" reruns it
and "next" moves past the block's questionnaire to the next pending slot. Opening a session
resumes it at the first slot that is not done (after a crash too: the console's start-up
recovery has marked the unfinished trial interrupted by then).

The NASA TLX is asked after each strategy block (the last planned trial before the strategy
changes, or the last of the plan). The trial's recorder stays open, without frames, until the
questionnaire is submitted or skipped, so the answers are also a console event in that
trial's MCAP file. Every file the manager closes says how its trial ended (``phri.outcome``:
complete, aborted or interrupted).

A TLX that was never answered is not lost silently: if the console stops while the subject is
answering (a crash, a shutdown), the trial stays complete (start-up recovery keeps the ledger's
status and writes it into the recovered file), and opening the session again asks for that
block's TLX before the next trial can start, as long as no other trial of the session has run
since. The late answers go to the ledger only (the trial's file is closed by then). The
experimenter may skip it, as any TLX: every skip, late or not, is recorded in the ledger
(``questionnaire_skips``, with its reason) and, while the trial's file is open, in the file too,
so a skipped TLX is never asked for again, whatever the number of restarts.
"""

from __future__ import annotations

import functools
import logging
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, replace
from typing import Any, Literal, Protocol

from data.config import ConfigError, StrategyConfig, SubjectParams, SubjectSet, strategy_config
from data.study.ids import UnsafeIdError, validate_session_id, validate_subject_id
from data.study.ledger import Ledger, LedgerError, TrialRecord
from data.study.questionnaires import TLX_INSTRUMENT
from data.study.tlx import TlxResponse
from data.trialfiles.layout import OUTCOMES, Outcome, RecorderError, TrialFileError, trial_metadata
from data.trialfiles.reader import read_console_events
from data.trialfiles.writer import TrialRecorder
from data.wire.commands import (
    CommandReply,
    ConfigureRequest,
    ForceSourceRequest,
    LoadProtocolRequest,
)
from data.wire.events import PhaseEvent, SafetyEvent, TrialEvent
from data.wire.frames import StateFrame
from ui.actions import (
    AbortTrial,
    ChooseForceSource,
    CreateSubject,
    NextTrial,
    OpenSession,
    PauseTrial,
    PlanSession,
    ReleaseHold,
    ResumeTrial,
    SkipQuestionnaire,
    StartPractice,
    StartTrial,
    Tare,
)

from .protocol_library import ProtocolEntry, ProtocolLibrary

log = logging.getLogger("phri.console.trials")

State = Literal[
    "no_session", "ready", "starting", "running", "paused", "stopping", "between", "complete"
]
ACTIVE_STATES = ("starting", "running", "paused", "stopping")
RECORDED_TRIAL_STATES = ("running", "paused", "holding")
#: Why a TLX was skipped, as the ledger and the trial file record it: asked right after its
#: trial, or late (when its session was reopened, the trial's file closed).
SKIP_REASON = "skipped by the experimenter"
LATE_SKIP_REASON = "skipped by the experimenter when asked late, on reopening the session"


class ManagerError(RuntimeError):
    """An action that cannot be done now; the message says why (shown in the dashboard)."""


class Controller(Protocol):
    """What the manager needs of the controller link (server.controller_client)."""

    @property
    def present(self) -> bool: ...

    def call(
        self, name: str, request: Any = None, timeout: float | None = None
    ) -> CommandReply: ...


RecorderFactory = Callable[..., TrialRecorder]


@dataclass(frozen=True)
class ForceSourceChoice:
    """Who pushes the handle in the next trials: a virtual subject by name, the mouse, nobody."""

    kind: Literal["subject", "mouse", "none"] = "subject"
    subject: str | None = None

    @property
    def label(self) -> str:
        """Display name."""
        if self.kind == "subject":
            return f"virtual subject {self.subject}"
        return "mouse (be the subject)" if self.kind == "mouse" else "nobody (real hand / F/T)"


@dataclass(frozen=True)
class TrialProgress:
    """Where the running trial is (from the state frames)."""

    t: float = 0.0
    phase: str = "idle"
    cycle: int = -1
    n_cycles: int = 0
    duration: float = 0.0
    cycle_left: float | None = None


@dataclass(frozen=True)
class ManagerSnapshot:
    """Everything the dashboard and the subject view show about the study (immutable)."""

    state: State = "no_session"
    subject: str | None = None
    session: str | None = None
    plan: tuple[TrialRecord, ...] = ()
    current: TrialRecord | None = None  #: the trial to start next, or the one running
    last: TrialRecord | None = None  #: the trial that ended last
    message: str = ""
    error: bool = False
    questionnaire: str | None = None  #: title of the pending TLX, if any
    questionnaire_trial: int | None = None
    force_source: ForceSourceChoice = ForceSourceChoice()
    progress: TrialProgress = TrialProgress()
    practice: bool = False  #: the current/last trial is outside the plan
    version: int = 0

    @property
    def slots(self) -> int:
        """Number of plan slots."""
        return len({t.order_index for t in self.plan if t.order_index is not None})

    @property
    def slots_done(self) -> int:
        """Plan slots with a complete attempt."""
        return len(
            {
                t.order_index
                for t in self.plan
                if t.order_index is not None and t.status == "complete"
            }
        )


@dataclass(frozen=True)
class SendProtocol:
    """Load a protocol of the library into the controller (not during a trial)."""

    name: str


@dataclass(frozen=True)
class Note:
    """Show a message on the dashboard (e.g. what start-up recovery did)."""

    text: str
    error: bool = False


@dataclass(frozen=True)
class SubmitTlx:
    """The subject's NASA TLX answers, from the subject view."""

    response: TlxResponse


@dataclass(frozen=True)
class _LinkEvent:
    event: TrialEvent | SafetyEvent


@dataclass(frozen=True)
class _Presence:
    present: bool


@dataclass(frozen=True)
class _Shutdown:
    pass


#: What the trial manager does: the dashboard's study actions (ui/actions.py) and the console's.
ManagerAction = (
    CreateSubject
    | PlanSession
    | OpenSession
    | StartTrial
    | PauseTrial
    | ResumeTrial
    | AbortTrial
    | NextTrial
    | ReleaseHold
    | SkipQuestionnaire
    | StartPractice
    | ChooseForceSource
    | Tare
    | SendProtocol
    | Note
    | SubmitTlx
)
#: Actions from the controller link: no message of their own on the dashboard.
_INTERNAL = (_LinkEvent, _Presence)


@dataclass
class _Queued:
    action: ManagerAction | _LinkEvent | _Presence | _Shutdown
    future: Future | None = None


@dataclass
class _Active:
    """The trial in progress (or just ended and still recording console events)."""

    record: TrialRecord
    protocol: ProtocolEntry
    strategy: StrategyConfig
    source: ForceSourceChoice
    recorder: TrialRecorder | None = None
    stop_requested: bool = False
    ended: bool = False
    end_status: str = ""
    note: str = ""
    #: [s] the settling the controller actually used: the protocol's, or longer when the arm
    #: started far from the path (its transit); known from the first frame of cycle 0.
    settle: float | None = None


class TrialManager:
    """Runs sessions and trials. Start with :meth:`start`; stop with :meth:`close`."""

    def __init__(
        self,
        ledger: Ledger,
        controller: Controller,
        protocols: ProtocolLibrary,
        subjects: SubjectSet,
        *,
        recorder_factory: RecorderFactory = TrialRecorder,
        rig: str = "sim",
        extra_metadata: dict[str, Any] | None = None,
    ) -> None:
        self.ledger = ledger
        self.controller = controller
        self.protocols = protocols
        self.subjects = subjects
        self.recorder_factory = recorder_factory
        self.rig = rig
        self.extra_metadata = dict(extra_metadata or {})
        self._queue: queue.Queue[_Queued] = queue.Queue()
        self._listeners: list[Callable[[ManagerSnapshot], None]] = []
        self._snap = ManagerSnapshot(
            force_source=ForceSourceChoice("subject", subjects.subjects[0].name)
        )
        self._snap_lock = threading.Lock()
        self._active: _Active | None = None
        self._recorder: TrialRecorder | None = None  # read by the ingest thread
        self._progress = TrialProgress()
        self._controller_was_lost = False
        self._robot_model: str | None = None  # the controller's MJCF ("" when it has none)
        self._thread: threading.Thread | None = None
        self._quit = threading.Event()

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Start the worker thread."""
        self._thread = threading.Thread(target=self._run, name="phri-trials", daemon=True)
        self._thread.start()

    def close(self, timeout: float = 10.0) -> None:
        """Stop a running trial (best effort), close its recorder and the worker."""
        if self._thread is not None and self._thread.is_alive():
            self._queue.put(_Queued(_Shutdown()))
            self._thread.join(timeout)
        self._quit.set()

    def add_listener(self, fn: Callable[[ManagerSnapshot], None]) -> None:
        """Call fn(snapshot) after every change (from the worker thread)."""
        self._listeners.append(fn)

    def snapshot(self) -> ManagerSnapshot:
        """The current snapshot, with the latest trial progress."""
        with self._snap_lock:
            snap = self._snap
        return replace(snap, progress=self._progress)

    # ---------------------------------------------------------------- actions (any thread)

    def submit(self, action: ManagerAction) -> Future:
        """Queue an action; the future resolves to a message text or raises ManagerError."""
        fut: Future = Future()
        self._queue.put(_Queued(action, fut))
        return fut

    def do(self, action: ManagerAction, timeout: float = 30.0) -> str:
        """Submit an action and wait for it; returns its message (ManagerError on refusal)."""
        result: str = self.submit(action).result(timeout)
        return result

    def submit_tlx(self, response: TlxResponse, timeout: float = 15.0) -> str | None:
        """The subject view's submission: None when stored, else the error text to show."""
        try:
            self.do(SubmitTlx(response), timeout=timeout)
        except ManagerError as exc:
            return str(exc)
        except TimeoutError:
            return "the console did not answer in time; please try again"
        return None

    # ---------------------------------------------------------------- from the link (ingest)

    def on_frame(self, frame: StateFrame) -> None:
        """Record the frame into the open trial and note the progress (never blocks)."""
        rec = self._recorder
        if rec is not None and frame.trial_state in RECORDED_TRIAL_STATES:
            rec.write_frame(frame)
        active = self._active
        # Only the trial's own frames: before the start takes effect the controller still
        # publishes idle frames that carry the last trial's clock.
        if active is not None and not active.ended and frame.trial_state in RECORDED_TRIAL_STATES:
            p = active.protocol.config
            left = None
            if frame.cycle >= 0:
                if active.settle is None:
                    active.settle = max(p.settle, frame.t - frame.cycle * p.period)
                into = (frame.t - active.settle) - frame.cycle * p.period
                left = max(0.0, p.period - into)
            settle = p.settle if active.settle is None else active.settle
            self._progress = TrialProgress(
                t=frame.t,
                phase=frame.phase if frame.trial_state != "paused" else "paused",
                cycle=frame.cycle,
                n_cycles=len(p.cycles),
                duration=settle + p.period * len(p.cycles),
                cycle_left=left,
            )

    def on_event(self, event: PhaseEvent | TrialEvent | SafetyEvent) -> None:
        """Record the event; trial-state and safety events go to the worker."""
        rec = self._recorder
        if rec is not None:
            rec.write_event(event)
        if isinstance(event, TrialEvent | SafetyEvent):
            self._queue.put(_Queued(_LinkEvent(event)))

    def on_presence(self, present: bool) -> None:
        """The controller appeared or went away."""
        self._queue.put(_Queued(_Presence(present)))

    # ---------------------------------------------------------------- worker

    def _run(self) -> None:
        while not self._quit.is_set():
            try:
                queued = self._queue.get(timeout=0.25)
            except queue.Empty:
                continue
            if isinstance(queued.action, _Shutdown):
                self._shutdown()
                return
            action = queued.action
            name = type(action).__name__
            try:
                message = self._handlers[type(action)](action) or ""
            except (ManagerError, LedgerError, UnsafeIdError, ConfigError, RecorderError) as exc:
                self._update(message=str(exc), error=True)
                if queued.future is not None:
                    queued.future.set_exception(ManagerError(str(exc)))
                continue
            except Exception as exc:  # keep the console up whatever happens
                log.exception("action %s failed", name)
                text = f"{name} failed: {type(exc).__name__}: {exc}"
                self._update(message=text, error=True)
                if queued.future is not None:
                    queued.future.set_exception(ManagerError(text))
                continue
            if message and not isinstance(action, _INTERNAL):
                self._update(message=message, error=False)
            if queued.future is not None:
                queued.future.set_result(message)

    @functools.cached_property
    def _handlers(self) -> dict[type, Callable[[Any], str]]:
        """The step of every action type (run on the worker thread)."""
        return {
            CreateSubject: lambda a: self._do_create_subject(a.subject_id),
            PlanSession: lambda a: self._do_plan_session(
                a.subject_id or "",
                a.session_id,
                a.protocol or "",
                list(a.strategies),
                a.repetitions,
            ),
            OpenSession: lambda a: self._do_open_session(a.subject_id or "", a.session_id or ""),
            StartTrial: lambda a: self._do_start(),
            PauseTrial: lambda a: self._do_pause(),
            ResumeTrial: lambda a: self._do_resume(),
            AbortTrial: lambda a: self._do_abort(),
            NextTrial: lambda a: self._do_next(),
            ReleaseHold: lambda a: self._do_release(),
            SkipQuestionnaire: lambda a: self._do_skip_questionnaire(a.reason),
            StartPractice: lambda a: self._do_start_practice(a.strategy, a.protocol or ""),
            ChooseForceSource: lambda a: self._do_set_force_source(a.kind, a.subject),
            Tare: lambda a: self._do_tare(),
            SendProtocol: lambda a: self._do_send_protocol(a.name),
            Note: lambda a: self._do_note(a.text, a.error),
            SubmitTlx: lambda a: self._do_submit_tlx(a.response),
            _LinkEvent: lambda a: self._do_event(a.event),
            _Presence: lambda a: self._do_presence(a.present),
        }

    def _update(self, **changes: Any) -> None:
        with self._snap_lock:
            self._snap = replace(self._snap, version=self._snap.version + 1, **changes)
            snap = self._snap
        snap = replace(snap, progress=self._progress)
        for fn in list(self._listeners):
            try:
                fn(snap)
            except Exception:
                log.exception("snapshot listener failed")

    def _state(self) -> State:
        return self._snap.state

    def _refresh_plan(self, **changes: Any) -> None:
        s = self._snap
        subject = changes.get("subject", s.subject)
        session = changes.get("session", s.session)
        plan: tuple[TrialRecord, ...] = ()
        if subject and session:
            plan = tuple(self.ledger.trials(subject, session))
        self._update(plan=plan, **changes)

    # ---------------------------------------------------------------- study actions

    def _require_idle(self, what: str) -> None:
        if self._state() in ACTIVE_STATES:
            raise ManagerError(f"cannot {what} while a trial is {self._state()}")

    def _require_no_questionnaire(self) -> None:
        if self._snap.questionnaire:
            raise ManagerError("the subject's questionnaire is pending: wait for it or skip it")

    def _do_create_subject(self, subject_id: str) -> str:
        sid = validate_subject_id(subject_id.strip())
        known = sid in self.ledger.subjects()
        index = self.ledger.add_subject(sid)
        if known:
            return f"{sid} exists already (subject #{index + 1})"
        return f"subject {sid} created (#{index + 1}; Latin-square row {index})"

    def _do_plan_session(
        self,
        subject_id: str,
        session_id: str,
        protocol: str,
        strategies: list[str],
        repetitions: int = 1,
    ) -> str:
        self._require_idle("plan a session")
        self._require_no_questionnaire()
        sid = validate_subject_id(subject_id.strip())
        ses = validate_session_id(session_id.strip())
        if sid not in self.ledger.subjects():
            raise ManagerError(f"unknown subject {sid}: create it first")
        self.protocols.get(protocol)
        if not strategies:
            raise ManagerError("choose at least one strategy")
        for s in strategies:
            strategy_config(s)
        planned = self.ledger.plan_session(sid, ses, protocol, strategies, repetitions)
        order = " -> ".join(t.strategy.upper() for t in planned)
        self._open(sid, ses)
        return f"{sid} {ses} planned on {protocol}: {order}"

    def _do_open_session(self, subject_id: str, session_id: str) -> str:
        self._require_idle("open another session")
        self._require_no_questionnaire()
        sid = validate_subject_id(subject_id)
        ses = validate_session_id(session_id)
        if ses not in self.ledger.sessions(sid):
            raise ManagerError(f"{sid} has no session {ses}")
        return self._open(sid, ses)

    def _open(self, sid: str, ses: str) -> str:
        """Open a session at its first plan slot not done; ask for a TLX it still owes."""
        self._close_recorder()
        nxt = self.ledger.next_pending_trial(sid, ses)
        owed = self._owed_tlx(sid, ses)
        state: State = "ready" if nxt is not None else "complete"
        extra: dict[str, Any] = {} if owed is None else {"last": owed}
        self._refresh_plan(
            subject=sid,
            session=ses,
            current=nxt,
            state=state,
            questionnaire=None if owed is None else self._tlx_title(owed),
            questionnaire_trial=None if owed is None else owed.trial_id,
            practice=False,
            **extra,
        )
        late = ""
        if owed is not None:
            late = (
                f"; the NASA TLX after run {owed.run} ({owed.strategy.upper()}) was never "
                "submitted: the subject is asked for it now (or skip it)"
            )
        if nxt is None:
            return f"{sid} {ses}: every planned trial is complete{late}"
        done = self._snap.slots_done
        total = self._snap.slots
        resumed = " (resumed)" if done else ""
        return (
            f"{sid} {ses}{resumed}: trial {nxt.order_index + 1} of {total} is next "
            f"({nxt.strategy.upper()} on {nxt.protocol}){late}"
        )

    def _owed_tlx(self, sid: str, ses: str) -> TrialRecord | None:
        """The session's last trial if its NASA TLX is owed: it ended a strategy block as
        complete, the ledger has neither answers nor a skip of its TLX, and its file's console
        events show no TLX submitted or skipped (files from before the ledger recorded skips):
        the console crashed, was shut down, or opened another session while the subject was
        answering. Only the last trial run counts: once another trial of the session has
        started, that block's questionnaire can no longer be asked."""
        started = [t for t in self.ledger.trials(sid, ses) if t.run is not None]
        if not started:
            return None
        last = max(started, key=lambda t: int(t.run or 0))
        if last.status != "complete" or last.order_index is None or not self._block_ends(last):
            return None
        if self.ledger.questionnaire_settled(last.trial_id, TLX_INSTRUMENT):
            return None  # answered or skipped (the ledger holds both)
        try:
            events = read_console_events(self.ledger.mcap_file(last))
        except (TrialFileError, LedgerError) as exc:
            # Unreadable (e.g. not recovered yet): no sign of an answer, so ask for it.
            log.warning("trial %s: cannot read its questionnaire events: %s", last.trial_id, exc)
            events = []
        if any(e.kind == "questionnaire" and e.name == TLX_INSTRUMENT for e in events):
            return None  # submitted or skipped while the trial's file was open
        return last

    def _tlx_title(self, record: TrialRecord) -> str:
        """The title the subject sees on the TLX after `record`'s block."""
        blocks = self._block_label(record)
        return f"{blocks} finished" if blocks else f"After {record.strategy.upper()}: how was it?"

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

    def _do_note(self, text: str, error: bool = False) -> str:
        self._update(message=text, error=error)
        return ""

    # ---------------------------------------------------------------- trial actions

    def _do_start(self) -> str:
        s = self._snap
        if s.state not in ("ready", "between"):
            raise ManagerError(
                "nothing to start: open or plan a session first"
                if s.state in ("no_session", "complete")
                else f"cannot start: a trial is {s.state}"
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
        model = self._robot_model_text()
        if model:
            attachments.append(("robot/model.mjcf.xml", "application/xml", model.encode()))
        try:
            recorder = self.recorder_factory(path, metadata, attachments)
        except RecorderError as exc:
            self.ledger.finish_trial(started.trial_id, "aborted", 0, note=f"recorder: {exc}")
            self._refresh_plan(
                state="between", current=None, last=self.ledger.trial(started.trial_id)
            )
            raise
        active = _Active(started, entry, strategy, source, recorder)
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
        kind = "practice trial" if practice else f"trial {started.order_index + 1}"
        return f"{kind} running: {strategy.name.upper()} on {entry.config.name}, run {started.run}"

    def _robot_model_text(self) -> str:
        """The controller's robot model (MJCF), asked once per connection; "" if it has none."""
        if self._robot_model is None:
            try:
                self._robot_model = self.controller.call("robot_model", None, timeout=5.0).message
            except Exception as exc:  # an older controller, or one without a model text
                log.info("no robot model from the controller: %s", exc)
                self._robot_model = ""
        return self._robot_model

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

    def _do_next(self) -> str:
        s = self._snap
        if s.state in ACTIVE_STATES:
            raise ManagerError(f"a trial is {s.state}: abort it first")
        if s.subject is None or s.session is None:
            raise ManagerError("open or plan a session first")
        if s.questionnaire:
            raise ManagerError("the subject's questionnaire is pending: wait for it or skip it")
        return self._open(s.subject, s.session)

    def _do_skip_questionnaire(self, reason: str | None = None) -> str:
        """Skip the pending TLX: recorded in the ledger first (a refused write keeps it
        pending), then in the trial's file if it is still open. `reason` replaces the default
        text (:data:`SKIP_REASON`, or :data:`LATE_SKIP_REASON` for a late TLX)."""
        s = self._snap
        if not s.questionnaire:
            raise ManagerError("no questionnaire is pending")
        late = self._recorder is None  # asked on reopening the session: its file is closed
        why = (reason or "").strip() or (LATE_SKIP_REASON if late else SKIP_REASON)
        if s.questionnaire_trial is not None:
            self.ledger.record_questionnaire_skip(s.questionnaire_trial, TLX_INSTRUMENT, why)
        self._note("questionnaire", TLX_INSTRUMENT, why, skipped=True)
        if late:
            log.info("late TLX of trial %s skipped: %s", s.questionnaire_trial, why)
        self._close_recorder()
        self._update(questionnaire=None, questionnaire_trial=None)
        return "questionnaire skipped"

    def _do_submit_tlx(self, response: TlxResponse) -> str:
        s = self._snap
        if not s.questionnaire or s.questionnaire_trial is None:
            raise ManagerError("no questionnaire is expected now")
        if response.untouched:
            raise ManagerError(
                "every scale must be rated: " + ", ".join(response.untouched) + " untouched"
            )
        assert s.subject is not None and s.session is not None
        scores = self.ledger.record_tlx(s.subject, s.session, response, s.questionnaire_trial)
        rec = self._recorder
        if rec is not None:
            rec.console_event(
                "questionnaire",
                TLX_INSTRUMENT,
                answers=response.model_dump(mode="json"),
                scores=scores.model_dump(mode="json"),
                trial_id=s.questionnaire_trial,
            )
            rec.mark_phase("questionnaire_submitted")
        self._close_recorder()
        self._refresh_plan(questionnaire=None, questionnaire_trial=None)
        return (
            f"TLX stored: raw {scores.raw_tlx:.1f}, weighted {scores.weighted_tlx:.1f} "
            "- press Next trial"
        )

    # ---------------------------------------------------------------- controller events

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
        self._robot_model = None  # ask the (maybe another) controller again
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

    def _blocks(self, record: TrialRecord) -> list[tuple[str, list[int]]]:
        """The session's strategy blocks: (strategy, plan slots) in plan order."""
        slots: dict[int, str] = {}
        for t in self.ledger.trials(record.subject_id, record.session_id):
            if t.order_index is not None:
                slots.setdefault(t.order_index, t.strategy)
        blocks: list[tuple[str, list[int]]] = []
        for index in sorted(slots):
            if blocks and blocks[-1][0] == slots[index]:
                blocks[-1][1].append(index)
            else:
                blocks.append((slots[index], [index]))
        return blocks

    def _block_ends(self, record: TrialRecord) -> bool:
        return any(slots[-1] == record.order_index for _, slots in self._blocks(record))

    def _block_label(self, record: TrialRecord) -> str:
        blocks = self._blocks(record)
        for i, (_, slots) in enumerate(blocks):
            if record.order_index in slots:
                return f"Block {i + 1} of {len(blocks)}"
        return ""

    # ---------------------------------------------------------------- recorder

    def _note(self, kind: str, name: str, message: str = "", **data: Any) -> None:
        rec = self._recorder
        if rec is not None:
            rec.console_event(kind, name, t=self._progress.t, message=message, **data)  # type: ignore[arg-type]

    def _recorder_frames_off(self) -> None:
        """Stop recording frames (events and console events still go in)."""
        rec = self._recorder
        if rec is not None:
            self._recorder = _EventsOnly(rec)  # type: ignore[assignment]

    def _close_recorder(self) -> None:
        """Finish the open trial file. An ended trial's outcome (complete, aborted or
        interrupted) and its note go into the file's ``phri.outcome`` record, which
        `phri analyze` selects trials by; a trial not ended gets none."""
        active = self._active
        rec = self._recorder
        self._recorder = None
        target = rec.inner if isinstance(rec, _EventsOnly) else rec
        outcome: Outcome | None = None
        note = ""
        if active is not None and active.ended and active.end_status in OUTCOMES:
            outcome = active.end_status  # type: ignore[assignment]
            note = active.note
        closed: list[TrialRecorder] = []
        for r in (target, active.recorder if active is not None else None):
            if r is None or any(r is c for c in closed):
                continue
            closed.append(r)
            try:
                r.close(outcome=outcome, note=note)
            except Exception:
                log.exception("closing the recorder failed")
        if active is not None and active.ended:
            self._active = None

    def note_prompt(self, phase: str, text: str) -> None:
        """Record that the subject view shows a new prompt (from the app's timer)."""
        rec = self._recorder
        if rec is not None:
            rec.console_event("prompt", phase, t=self._progress.t, text=text)

    def _shutdown(self) -> None:
        active = self._active
        if active is not None and not active.ended:
            try:
                self.controller.call("stop", None, timeout=2.0)
            except Exception:
                pass
            self._end_active("aborted", "the console shut down")
        self._close_recorder()


class _EventsOnly:
    """Wraps a recorder after the trial ended: frames are dropped, everything else goes in."""

    def __init__(self, inner: TrialRecorder) -> None:
        self.inner = inner

    def write_frame(self, frame: StateFrame, log_time_ns: int | None = None) -> bool:
        return False

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)
