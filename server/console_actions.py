"""The dashboard's actions (ui/actions.py) as the console carries them out: each type's
handler, the trial manager's queue for the study's state changes, the controller for STOP at
once, and a refusal shown to the client who asked, named by what was refused.

A mixin of server.app.ConsoleApp, which holds the attributes declared here.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable
from typing import Any

import viser

from data.config import ConfigError
from data.study.ledger import LedgerError
from data.wire.commands import HoldRequest
from ui.actions import (
    AbortTrial,
    AskQuestionnaireAgain,
    ChooseForceSource,
    ConsoleAction,
    CreateSubject,
    ExportStudy,
    ExportSubject,
    FitTwin,
    HoldNow,
    MoveOn,
    OpenSession,
    PauseTrial,
    PlanSession,
    PnfPreview,
    PnfUse,
    ReleaseHold,
    ResumeTrial,
    ReviewClose,
    ReviewJump,
    ReviewOpen,
    ReviewPlay,
    ReviewSeek,
    ReviewSpeed,
    ReviewStep,
    SelectSubject,
    SkipQuestionnaire,
    StartPractice,
    StartTrial,
    Tare,
    refusal_title,
)
from ui.dashboard import Dashboard

from .access import AccessGate
from .controller_client import ControllerClient, ControllerError
from .export_service import ExportService
from .pnf_service import PnfService
from .review_service import ReviewService
from .scene_paths import ScenePaths
from .subject_screen import SubjectScreen
from .trial_manager import TrialManager
from .trial_state import ManagerAction, ManagerError
from .twin_service import TwinService

log = logging.getLogger("phri.console")


class ConsoleActions:
    """The dashboard's actions, dispatched on their type (a mixin of ConsoleApp)."""

    gate: AccessGate | None
    manager: TrialManager | None
    client: ControllerClient
    dashboard: Dashboard
    scene: ScenePaths
    reviews: ReviewService
    exports: ExportService
    twins: TwinService
    pnf: PnfService
    subject_screen: SubjectScreen
    _selected_subject: str | None
    # The app's own (an annotation only: a stub here would shadow it in the app's MRO).
    _refresh_lists: Callable[[], None]

    def _notify(
        self, client: viser.ClientHandle | None, text: str, title: str = "Not done"
    ) -> None:
        """Show a refusal to `client` under `title` (what was refused)."""
        if client is None:
            return
        try:
            client.add_notification(title, text, color="red", auto_close_seconds=8.0)
        except Exception:  # the tab closed meanwhile
            pass

    def _submit(self, client: viser.ClientHandle | None, action: ManagerAction) -> None:
        """Hand an action to the trial manager; a refusal is shown to the client."""
        assert self.manager is not None
        fut = self.manager.submit(action)

        def done(f: Any) -> None:
            exc = f.exception()
            if exc is not None:
                self._notify(client, str(exc), refusal_title(action))

        fut.add_done_callback(done)

    def _on_action(self, action: ConsoleAction, client: viser.ClientHandle | None) -> None:
        """A dashboard action: dispatched on its type (ui/actions.py); refusals are shown."""
        name = type(action).__name__
        if self.gate is not None and not self.gate.allowed(client):
            # Locked clients' messages are dropped before viser handles them (server.access);
            # this is the second line of that defence.
            log.warning("action %s from a client without the access token refused", name)
            self._notify(client, "enter the access token first", refusal_title(action))
            return
        try:
            self._handlers[type(action)](client, action)
        except (ManagerError, ControllerError, ConfigError, LedgerError, ValueError) as exc:
            self._notify(client, str(exc), refusal_title(action))
        except Exception as exc:  # a widget callback must never take the page down
            log.exception("action %s failed", name)
            self._notify(client, f"{name} failed: {type(exc).__name__}: {exc}", "Failed")

    @functools.cached_property
    def _handlers(self) -> dict[type, Callable[[Any, Any], None]]:
        """The handler of every dashboard action type."""

        def manager(client: Any, action: ManagerAction) -> None:
            self._submit(client, action)

        return {
            CreateSubject: self._create_subject,
            SelectSubject: self._select_subject,
            PlanSession: self._plan_session,
            OpenSession: self._open_session,
            StartTrial: manager,
            PauseTrial: manager,
            ResumeTrial: manager,
            AbortTrial: manager,
            MoveOn: manager,
            AskQuestionnaireAgain: manager,
            HoldNow: self._hold_now,
            ReleaseHold: manager,
            SkipQuestionnaire: manager,
            StartPractice: self._start_practice,
            ChooseForceSource: manager,
            Tare: manager,
            PnfPreview: lambda client, a: self.pnf.preview(a.settings),
            PnfUse: self._pnf_use,
            ReviewOpen: lambda client, a: self.reviews.open(a.label),
            ReviewSeek: lambda client, a: self.reviews.seek(a.t),
            ReviewPlay: lambda client, a: self.reviews.play(a.on),
            ReviewStep: lambda client, a: self.reviews.step(a.frames, a.seconds),
            ReviewJump: lambda client, a: self.reviews.jump(a.direction),
            ReviewSpeed: lambda client, a: self.reviews.set_speed(a.speed),
            ReviewClose: self._review_close,
            ExportSubject: lambda client, a: self.exports.subject(client, a.subject_id),
            ExportStudy: lambda client, a: self.exports.study(client),
            FitTwin: lambda client, a: self.twins.fit(client, a.subject_id),
        }

    def _hold_now(self, client: Any, a: HoldNow) -> None:
        """STOP: the controller's hold at once, from this callback's thread (not behind the
        trial manager's queue, which may be busy configuring a solver); recorded as a safety
        event in the open trial's file, and in the console's log always."""
        clicked = time.time_ns()
        assert self.client is not None and self.manager is not None
        try:
            reply = self.client.call(
                "hold", HoldRequest(source=a.source, clicked_ns=clicked), timeout=2.0
            )
        except ControllerError as exc:
            log.error("STOP from the %s page NOT carried out: %s", a.source, exc)
            self.manager.note_stop(a.source, f"STOP NOT carried out: {exc}", ok=False)
            raise
        log.warning("STOP pressed on the %s page: %s", a.source, reply.message)
        self.manager.note_stop(a.source, reply.message, ok=True)

    def _subject_stop(self, client: viser.ClientHandle | None) -> None:
        """STOP on the subject screen (offered when the trial's protocol has subject_stop)."""
        stop = self.subject_screen.view.stop
        if stop is None or not stop.visible:
            log.warning("a STOP from a subject screen without the button was ignored")
            return
        try:
            self._hold_now(client, HoldNow("subject"))
        except Exception:  # logged and on the dashboard already; the subject sees the prompt
            log.exception("STOP from the subject screen failed")

    def _create_subject(self, client: Any, a: CreateSubject) -> None:
        self._selected_subject = a.subject_id.strip()
        self._submit(client, a)  # the manager also picks it (see its create step)

    def _select_subject(self, client: Any, a: SelectSubject) -> None:
        self._selected_subject = a.subject_id
        self._submit(client, a)  # closes another subject's open session, or says why not

    def _plan_session(self, client: Any, a: PlanSession) -> None:
        if a.subject_id is None:
            raise ManagerError("create or pick a subject first")
        if a.protocol is None:
            raise ManagerError("pick a protocol first")
        self._submit(client, a)

    def _open_session(self, client: Any, a: OpenSession) -> None:
        if a.subject_id is None or a.session_id is None:
            raise ManagerError("pick a subject and one of its sessions first")
        self._submit(client, a)

    def _start_practice(self, client: Any, a: StartPractice) -> None:
        if a.protocol is None:
            raise ManagerError("pick a protocol (Session: Protocol) first")
        self._submit(client, a)

    def _pnf_use(self, client: Any, a: PnfUse) -> None:
        assert self.manager is not None
        protocol = self.pnf.use(a.settings, self.manager, saved=self._refresh_lists)
        if protocol is not None:
            self.dashboard.study.protocol.value = protocol

    def _review_close(self, client: Any, a: ReviewClose) -> None:
        self.reviews.close()
        self.scene.forget_path()
