"""The questionnaire steps of the trial manager: the NASA TLX after each strategy block.

A mixin of :class:`server.trial_manager.TrialManager` (see its module docstring for when a TLX
is asked, kept owed across restarts, or skipped).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from data.study.ledger import Ledger, LedgerError, TrialRecord
from data.study.questionnaires import TLX_INSTRUMENT
from data.study.tlx import TlxResponse
from data.trialfiles.layout import TrialFileError
from data.trialfiles.reader import read_console_events
from data.trialfiles.writer import TrialRecorder

from .trial_state import LATE_SKIP_NOTE, ManagerError, ManagerSnapshot

log = logging.getLogger("phri.console.trials")


class QuestionnaireSteps:
    """Asking, storing and skipping the NASA TLX (a mixin of TrialManager)."""

    ledger: Ledger
    _snap: ManagerSnapshot
    _recorder: TrialRecorder | None
    _update: Callable[..., None]
    _refresh_plan: Callable[..., None]
    _note: Callable[..., None]
    _close_recorder: Callable[[], None]
    _settle_between: Callable[[], None]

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

    def _reasked_tlx(self, sid: str, ses: str) -> TrialRecord | None:
        """The session's latest skipped TLX that the experimenter asked for again and that
        is still neither answered nor skipped anew (the console stopped while the subject was
        asked): it is owed, whichever trial came after it."""
        for reask in reversed(self.ledger.questionnaire_reasks(sid, TLX_INSTRUMENT)):
            record = self.ledger.trial(reask.trial_id)
            if record.session_id != ses:
                continue
            if not self.ledger.questionnaire_settled(record.trial_id, TLX_INSTRUMENT):
                return record
        return None

    def _tlx_title(self, record: TrialRecord) -> str:
        """The title the subject sees on the TLX after `record`'s block."""
        blocks = self._block_label(record)
        return f"{blocks} finished" if blocks else f"After {record.strategy.upper()}: how was it?"

    def _reasked_title(self, record: TrialRecord) -> str:
        """The title of a skipped TLX asked again."""
        return f"{self._tlx_title(record)} (asked again)"

    def _do_skip_questionnaire(self, reason: str) -> str:
        """Skip the pending TLX for `reason` (required): recorded in the ledger first (a
        refused write keeps it pending), then in the trial's file if it is still open."""
        s = self._snap
        if not s.questionnaire:
            raise ManagerError("no questionnaire is pending")
        why = reason.strip()
        if not why:
            raise ManagerError(
                "write why the TLX is skipped in Skip reason first (it is kept in the ledger)"
            )
        late = self._recorder is None  # asked on reopening the session: its file is closed
        if late:
            why += LATE_SKIP_NOTE
        if s.questionnaire_trial is not None:
            self.ledger.record_questionnaire_skip(s.questionnaire_trial, TLX_INSTRUMENT, why)
        self._note("questionnaire", TLX_INSTRUMENT, why, skipped=True)
        if late:
            log.info("late TLX of trial %s skipped: %s", s.questionnaire_trial, why)
        self._close_recorder()
        self._refresh_plan(questionnaire=None, questionnaire_trial=None)
        self._settle_between()
        return "questionnaire skipped: " + why

    def _do_ask_again(self, trial_id: int | None) -> str:
        """Ask again for a TLX skipped earlier in the session (between trials)."""
        s = self._snap
        if s.state not in ("ready", "between", "complete"):
            raise ManagerError(f"ask it again between trials (a trial is {s.state})")
        if s.questionnaire:
            raise ManagerError("another questionnaire is pending: wait for it or skip it")
        known = dict(s.skipped_tlx)
        if trial_id is None or trial_id not in known:
            raise ManagerError("pick a skipped TLX of this session first")
        self.ledger.reask_questionnaire(trial_id, TLX_INSTRUMENT)
        record = self.ledger.trial(trial_id)
        self._refresh_plan(
            questionnaire=self._reasked_title(record),
            questionnaire_trial=trial_id,
        )
        return f"the subject is asked again for the TLX after {known[trial_id]}"

    def _skipped_tlx(self, sid: str, ses: str) -> tuple[tuple[int, str], ...]:
        """The session's skipped TLXs (trial id, label), oldest first."""
        out = []
        for skip in self.ledger.questionnaire_skips(sid, TLX_INSTRUMENT):
            if skip.session_id == ses:
                t = self.ledger.trial(skip.trial_id)
                out.append((t.trial_id, f"run {t.run} ({t.strategy.upper()})"))
        return tuple(out)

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
        self._settle_between()
        return f"TLX stored: raw {scores.raw_tlx:.1f}, weighted {scores.weighted_tlx:.1f}"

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
