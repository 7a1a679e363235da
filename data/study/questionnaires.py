"""The study ledger's questionnaires: the answers stored after a trial and the ones skipped.

Questionnaires are answered (``questionnaires``: raw answers and scores) or skipped by the
experimenter (``questionnaire_skips``: the trial, the instrument and why), so a questionnaire
that was skipped is known as such after any restart and is not asked for again unless the
experimenter asks for it again (``questionnaire_reasks``, which keeps the withdrawn skip).
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from typing import Any, cast

from data.study.ids import validate_session_id, validate_subject_id
from data.study.records import (
    LedgerError,
    QuestionnaireReask,
    QuestionnaireSkip,
    TrialRecord,
    checked_id,
    utc_now,
    where_clause,
)

#: The NASA TLX's instrument name in ``questionnaires`` and ``questionnaire_skips``.
TLX_INSTRUMENT = "nasa-tlx"


class LedgerQuestionnaires:
    """The questionnaire answers and skips of the ledger (a mixin of
    data.study.ledger.Ledger, which holds the connection and the methods declared here)."""

    _tx: Callable[[], AbstractContextManager[sqlite3.Connection]]
    _query: Callable[[str, Sequence[Any]], list[tuple[Any, ...]]]
    _get: Callable[[sqlite3.Connection, int], TrialRecord]
    trial: Callable[[int], TrialRecord]
    add_session: Callable[[str, str], None]

    def record_questionnaire(
        self,
        subject_id: str,
        session_id: str,
        instrument: str,
        instrument_version: str,
        answers: dict[str, Any],
        scores: dict[str, Any],
        trial_id: int | None = None,
    ) -> int:
        """Store one questionnaire: the raw answers and their scores (JSON); returns its id.

        Everything is checked before anything is written: a refused questionnaire (bad id,
        unknown trial or a trial of another subject or session, answers that are not JSON)
        registers nothing."""
        checked_id(validate_subject_id, subject_id)
        checked_id(validate_session_id, session_id)
        try:
            answers_json = json.dumps(answers, sort_keys=True, allow_nan=False)
            scores_json = json.dumps(scores, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError, RecursionError) as exc:
            raise LedgerError(f"questionnaire {instrument!r}: not JSON: {exc}") from None
        if trial_id is not None:
            trial = self.trial(trial_id)
            if (trial.subject_id, trial.session_id) != (subject_id, session_id):
                raise LedgerError(
                    f"trial {trial_id} belongs to {trial.subject_id} {trial.session_id}, "
                    f"not {subject_id} {session_id}"
                )
        self.add_session(subject_id, session_id)
        with self._tx() as db:
            if trial_id is not None:
                self._get(db, trial_id)
            cur = db.execute(
                "INSERT INTO questionnaires (subject_id, session_id, trial_id, instrument, "
                "instrument_version, answers_json, scores_json, submitted_at) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    subject_id,
                    session_id,
                    trial_id,
                    instrument,
                    instrument_version,
                    answers_json,
                    scores_json,
                    utc_now(),
                ),
            )
            return int(cast(int, cur.lastrowid))

    def record_tlx(
        self, subject_id: str, session_id: str, response: Any, trial_id: int | None = None
    ) -> Any:
        """Score a :class:`data.study.tlx.TlxResponse`, store answers and scores; returns the
        scores."""
        from data.study.tlx import TlxResponse, score_tlx

        if not isinstance(response, TlxResponse):
            raise LedgerError(f"record_tlx needs a TlxResponse, got {type(response).__name__}")
        scores = score_tlx(response)
        self.record_questionnaire(
            subject_id,
            session_id,
            TLX_INSTRUMENT,
            response.instrument_version,
            response.model_dump(mode="json"),
            scores.model_dump(mode="json"),
            trial_id,
        )
        return scores

    def questionnaires(
        self, subject_id: str | None = None, instrument: str | None = None
    ) -> list[dict[str, Any]]:
        """Stored questionnaires (answers and scores decoded), in submission order."""
        where, params = where_clause(subject_id=subject_id, instrument=instrument)
        sql = (
            "SELECT questionnaire_id, subject_id, session_id, trial_id, instrument, "
            "instrument_version, answers_json, scores_json, submitted_at "
            f"FROM questionnaires{where} ORDER BY questionnaire_id"
        )
        out = []
        for r in self._query(sql, params):
            out.append(
                {
                    "questionnaire_id": r[0],
                    "subject_id": r[1],
                    "session_id": r[2],
                    "trial_id": r[3],
                    "instrument": r[4],
                    "instrument_version": r[5],
                    "answers": json.loads(r[6]),
                    "scores": json.loads(r[7]),
                    "submitted_at": r[8],
                }
            )
        return out

    def record_questionnaire_skip(self, trial_id: int, instrument: str, reason: str) -> None:
        """Record that the questionnaire `instrument` (e.g. ``nasa-tlx``) after trial
        `trial_id` was skipped, and why (e.g. ``skipped by the experimenter``).

        Refused (nothing written) for an unknown trial, an empty instrument or reason, a trial
        that already has answers of that instrument, or one whose skip is already recorded."""
        instrument = instrument.strip()
        reason = reason.strip()
        if not instrument:
            raise LedgerError(f"questionnaire skip of trial {trial_id}: no instrument given")
        if not reason:
            raise LedgerError(f"questionnaire skip of trial {trial_id}: no reason given")
        with self._tx() as db:
            self._get(db, trial_id)
            answered = db.execute(
                "SELECT submitted_at FROM questionnaires WHERE trial_id=? AND instrument=? "
                "ORDER BY questionnaire_id LIMIT 1",
                (trial_id, instrument),
            ).fetchone()
            if answered is not None:
                raise LedgerError(
                    f"trial {trial_id}: its {instrument} was answered at {answered[0]}: "
                    "it cannot be skipped"
                )
            skipped = db.execute(
                "SELECT skipped_at FROM questionnaire_skips WHERE trial_id=? AND instrument=?",
                (trial_id, instrument),
            ).fetchone()
            if skipped is not None:
                raise LedgerError(
                    f"trial {trial_id}: its {instrument} was already skipped at {skipped[0]}"
                )
            db.execute(
                "INSERT INTO questionnaire_skips (trial_id, instrument, reason, skipped_at) "
                "VALUES (?, ?, ?, ?)",
                (trial_id, instrument, reason, utc_now()),
            )

    def questionnaire_skips(
        self, subject_id: str | None = None, instrument: str | None = None
    ) -> list[QuestionnaireSkip]:
        """Recorded questionnaire skips (of one subject, of one instrument), in the order they
        were recorded."""
        where, params = where_clause(**{"t.subject_id": subject_id, "s.instrument": instrument})
        sql = (
            "SELECT s.skip_id, s.trial_id, t.subject_id, t.session_id, s.instrument, s.reason, "
            "s.skipped_at FROM questionnaire_skips s JOIN trials t ON t.trial_id = s.trial_id"
            f"{where} ORDER BY s.skip_id"
        )
        return [QuestionnaireSkip(*r) for r in self._query(sql, params)]

    def reask_questionnaire(self, trial_id: int, instrument: str) -> QuestionnaireReask:
        """Withdraw the skip of the questionnaire `instrument` after trial `trial_id`, to ask
        it again: the skip (reason and time) is kept with the time it was asked again, and
        the questionnaire is owed until answered or skipped anew. Refused when it was not
        skipped."""
        with self._tx() as db:
            self._get(db, trial_id)
            row = db.execute(
                "SELECT skip_id, reason, skipped_at FROM questionnaire_skips "
                "WHERE trial_id=? AND instrument=?",
                (trial_id, instrument),
            ).fetchone()
            if row is None:
                raise LedgerError(f"trial {trial_id}: its {instrument} was not skipped")
            skip_id, reason, skipped_at = row
            asked = utc_now()
            cur = db.execute(
                "INSERT INTO questionnaire_reasks (trial_id, instrument, asked_at, skip_reason, "
                "skipped_at) VALUES (?, ?, ?, ?, ?)",
                (trial_id, instrument, asked, reason, skipped_at),
            )
            db.execute("DELETE FROM questionnaire_skips WHERE skip_id=?", (skip_id,))
            reask_id = int(cast(int, cur.lastrowid))
        return QuestionnaireReask(reask_id, trial_id, instrument, asked, reason, skipped_at)

    def questionnaire_reasks(
        self, subject_id: str | None = None, instrument: str | None = None
    ) -> list[QuestionnaireReask]:
        """Skipped questionnaires asked again (of one subject, of one instrument), in order."""
        where, params = where_clause(**{"t.subject_id": subject_id, "r.instrument": instrument})
        sql = (
            "SELECT r.reask_id, r.trial_id, r.instrument, r.asked_at, r.skip_reason, "
            "r.skipped_at FROM questionnaire_reasks r JOIN trials t ON t.trial_id = r.trial_id"
            f"{where} ORDER BY r.reask_id"
        )
        return [QuestionnaireReask(*r) for r in self._query(sql, params)]

    def questionnaire_settled(self, trial_id: int, instrument: str) -> bool:
        """Whether the questionnaire `instrument` after trial `trial_id` was answered or
        skipped (as the ledger knows)."""
        rows = self._query(
            "SELECT 1 FROM questionnaires WHERE trial_id=? AND instrument=? "
            "UNION ALL SELECT 1 FROM questionnaire_skips WHERE trial_id=? AND instrument=? "
            "LIMIT 1",
            (trial_id, instrument, trial_id, instrument),
        )
        return bool(rows)
