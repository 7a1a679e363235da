"""The trial manager's vocabulary: its states, its snapshot, its actions, the running trial.

Shared by the manager (server/trial_manager.py) and its steps (server/trial_steps.py,
server/questionnaire_steps.py); the dashboard and the subject view read the snapshot.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from data.config import StrategyConfig
from data.study.ledger import TrialRecord
from data.study.tlx import TlxResponse
from data.trialfiles.writer import TrialRecorder
from data.wire.commands import CommandReply
from data.wire.frames import StateFrame
from ui.actions import (
    AbortTrial,
    AskQuestionnaireAgain,
    ChooseForceSource,
    CreateSubject,
    MoveOn,
    OpenSession,
    PauseTrial,
    PlanSession,
    ReleaseHold,
    ResumeTrial,
    SelectSubject,
    SkipQuestionnaire,
    StartPractice,
    StartTrial,
    Tare,
)

from .protocol_library import ProtocolEntry

#: The manager's state (see server/trial_manager.py for its transitions).
State = Literal[
    "no_session", "ready", "starting", "running", "paused", "stopping", "between", "complete"
]
ACTIVE_STATES = ("starting", "running", "paused", "stopping")
RECORDED_TRIAL_STATES = ("running", "paused", "holding")
#: What the ledger and the trial file add to the experimenter's reason for a TLX skipped when
#: asked late (its session reopened, the trial's file closed).
LATE_SKIP_NOTE = " (asked late, on reopening the session)"


class ManagerError(RuntimeError):
    """An action that cannot be done now; the message says why (shown in the dashboard)."""


class Controller(Protocol):
    """What the manager needs of the controller link (server.controller_client)."""

    @property
    def present(self) -> bool: ...

    def call(
        self, name: str, request: Any = None, timeout: float | None = None
    ) -> CommandReply: ...


#: Makes the recorder of one trial (path, metadata, attachments): TrialRecorder, or a test's.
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
    passed: tuple[int, ...] = ()  #: plan slots moved past after an aborted attempt
    #: TLXs of this session skipped and not asked again: (trial id, what the dashboard calls it)
    skipped_tlx: tuple[tuple[int, str], ...] = ()
    next_run: int | None = None  #: the run number the subject's next trial gets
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

    @property
    def upcoming(self) -> tuple[TrialRecord, ...]:
        """The plan slots still to do, in order: each slot's latest attempt (slots complete
        or moved past left out)."""
        latest: dict[int, TrialRecord] = {}
        done: set[int] = set()
        for t in self.plan:
            if t.order_index is not None:
                latest[t.order_index] = t
                if t.status == "complete":
                    done.add(t.order_index)
        skip = done | set(self.passed)
        return tuple(latest[i] for i in sorted(latest) if i not in skip)

    @property
    def next_slot(self) -> TrialRecord | None:
        """The plan slot the session goes on with (None when none is left)."""
        upcoming = self.upcoming
        return upcoming[0] if upcoming else None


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


#: What the trial manager does: the dashboard's study actions (ui/actions.py) and the console's.
ManagerAction = (
    CreateSubject
    | PlanSession
    | OpenSession
    | StartTrial
    | PauseTrial
    | ResumeTrial
    | AbortTrial
    | MoveOn
    | ReleaseHold
    | SkipQuestionnaire
    | AskQuestionnaireAgain
    | SelectSubject
    | StartPractice
    | ChooseForceSource
    | Tare
    | SendProtocol
    | Note
    | SubmitTlx
)


@dataclass
class ActiveTrial:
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


class EventsOnlyRecorder:
    """Wraps a recorder after the trial ended: frames are dropped, everything else goes in."""

    def __init__(self, inner: TrialRecorder) -> None:
        self.inner = inner

    def write_frame(self, frame: StateFrame, log_time_ns: int | None = None) -> bool:
        """Drop the frame (the trial has ended)."""
        return False

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)
