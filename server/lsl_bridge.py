"""The console's trials and the Lab Streaming Layer: markers out, the lab's streams in.

:class:`LslHub` joins the console to its outlets (:mod:`server.lsl_out`) and its stream
recorder (:mod:`server.lsl_record`) without changing the trial manager: the manager's recorder
factory makes :class:`LslTrialRecorder` (a :class:`TrialRecorder` that tells the hub when a
trial opens and closes and what the console notes in it), the controller's events come from the
app's link fan-out, and the TLX being shown from the manager's snapshots.

Markers (JSON strings on the marker stream, ``event`` first):

- ``trial_start`` (subject, session, run, strategy, protocol, trial_id, practice)
- ``phase`` (phase, cycle, mode; stamped with the controller's tick time)
- ``pause`` / ``resume`` / ``trial_state`` (the controller's trial state changes)
- ``abort`` (the experimenter stopped the trial)
- ``safety`` (kind, reason, holding)
- ``trial_end`` (status: complete, aborted or interrupted; note)
- ``tlx_shown`` / ``tlx_stored`` / ``tlx_skipped``
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from data.trialfiles.layout import ConsoleEventKind, Outcome
from data.trialfiles.writer import RecorderStats, TrialRecorder
from data.wire.events import PhaseEvent, SafetyEvent, TrialEvent
from data.wire.frames import StateFrame

from .lsl_out import LslOutlets
from .lsl_record import LslRecorder
from .trial_state import ManagerSnapshot

log = logging.getLogger("phri.console.lsl")

_TRIAL_KEYS = ("subject", "session", "run", "strategy", "protocol", "trial_id", "practice")


class LslHub:
    """The console's LSL side: outlets (or None) and the stream recorder (or None)."""

    def __init__(self, outlets: LslOutlets | None, recorder: LslRecorder | None) -> None:
        self.outlets = outlets
        self.recorder = recorder
        self._questionnaire: str | None = None

    def marker(self, event: str, t_ns: int | None = None, **fields: Any) -> None:
        """Push one marker (nothing without outlets)."""
        if self.outlets is not None:
            self.outlets.push_marker(event, t_ns, **fields)

    def on_frame(self, frame: StateFrame) -> None:
        """A controller tick: one sample of the state stream."""
        if self.outlets is not None:
            self.outlets.push_frame(frame)

    def on_event(self, event: PhaseEvent | TrialEvent | SafetyEvent) -> None:
        """A controller event as a marker, stamped with the controller's time."""
        if isinstance(event, PhaseEvent):
            self.marker(
                "phase",
                event.t_ns,
                phase=event.phase,
                cycle=event.cycle,
                mode=event.mode,
                t=event.t,
            )
        elif isinstance(event, TrialEvent):
            name = (
                "pause"
                if event.state == "paused"
                else "resume"
                if event.state == "running" and event.previous == "paused"
                else "trial_state"
            )
            self.marker(
                name, event.t_ns, state=event.state, previous=event.previous, reason=event.reason
            )
        else:
            self.marker(
                "safety", event.t_ns, kind=event.kind, reason=event.reason, holding=event.holding
            )

    def on_snapshot(self, snap: ManagerSnapshot) -> None:
        """The manager's snapshot: a TLX shown to the subject is a marker."""
        if snap.questionnaire and snap.questionnaire != self._questionnaire:
            self.marker("tlx_shown", title=snap.questionnaire, trial_id=snap.questionnaire_trial)
        self._questionnaire = snap.questionnaire

    def trial_opened(self, recorder: TrialRecorder, metadata: Mapping[str, Any]) -> None:
        """A trial's file is open: the start marker, and its streams recorded into it."""
        self.marker("trial_start", **{k: metadata.get(k) for k in _TRIAL_KEYS})
        if self.recorder is not None:
            self.recorder.attach(recorder)

    def trial_noted(self, kind: str, name: str, data: Mapping[str, Any]) -> None:
        """What the console noted in the trial's file, as markers where one is due."""
        if kind == "phase" and name.startswith("trial_"):
            self.marker("trial_end", status=name[len("trial_") :], note=data.get("note", ""))
        elif kind == "command" and name == "stop":
            self.marker("abort")
        elif kind == "questionnaire":
            self.marker("tlx_skipped" if data.get("skipped") else "tlx_stored", instrument=name)

    def trial_closed(self, recorder: TrialRecorder) -> None:
        """A trial's file is closing: its streams stop going into it."""
        if self.recorder is not None:
            self.recorder.detach(recorder)

    def close(self) -> None:
        """Stop the stream recorder and close the outlets."""
        if self.recorder is not None:
            self.recorder.close()
        if self.outlets is not None:
            self.outlets.close()


class LslTrialRecorder(TrialRecorder):
    """A trial recorder that tells the hub when its trial opens, what is noted in it, and when
    it closes (``hub``: keyword; every other argument as :class:`TrialRecorder`)."""

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, Any],
        attachments: Sequence[tuple[str, str, bytes]] = (),
        *,
        hub: LslHub,
        **kwargs: Any,
    ) -> None:
        super().__init__(path, metadata, attachments, **kwargs)
        self._hub = hub
        hub.trial_opened(self, metadata)

    def console_event(
        self,
        kind: ConsoleEventKind,
        name: str,
        t: float | None = None,
        log_time_ns: int | None = None,
        **data: Any,
    ) -> bool:
        """As :meth:`TrialRecorder.console_event`, and a marker where one is due."""
        ok = super().console_event(kind, name, t, log_time_ns, **data)
        if name != "lsl":  # the stream recorder's own notes are not markers
            self._hub.trial_noted(kind, name, data)
        return ok

    def close(
        self, outcome: Outcome | None = None, note: str = "", timeout: float = 30.0
    ) -> RecorderStats:
        """Detach the streams, then close as :meth:`TrialRecorder.close`."""
        if self.accepting:
            self._hub.trial_closed(self)
        return super().close(outcome, note, timeout)
