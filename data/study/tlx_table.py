"""The NASA TLX table of a subject (``phenotype/nasatlx.tsv`` of the export) and the TSV
files it is written in: BIDS conventions (tab-separated, a header, ``n/a`` for missing values).

Both the export (:mod:`data.study.export`) and the analysis of a study's questionnaires
(:mod:`data.analysis.questionnaires`) build the table here, from the ledger's answers and skips.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import pandas as pd

from data.study.questionnaires import TLX_INSTRUMENT
from data.study.records import QuestionnaireSkip, TrialRecord
from data.study.tlx import SUBSCALES, TlxResponse, tsv_row
from data.study.tlx import TSV_COLUMNS as TLX_COLUMNS

NA = "n/a"


#: Columns of ``phenotype/nasatlx.tsv`` before the TLX columns: the trial it followed, and
#: whether, when and why not it was answered.
TLX_ID_COLUMNS: list[tuple[str, str]] = [
    ("participant_id", "subject pseudonym"),
    ("session_id", "session"),
    ("run", "run number of the trial the questionnaire followed (n/a if none)"),
    ("acq", "strategy of that trial"),
    ("task", "protocol of that trial"),
    ("response", "answered, or skipped by the experimenter (every TLX column n/a)"),
    (
        "submitted_at",
        "when the ledger stored the answers or the skip: ISO 8601 date and time, UTC",
    ),
    (
        "time_after_trial",
        "seconds from the end of the trial to submitted_at; a TLX answered or skipped late "
        "(asked again when the session was reopened after a console restart) shows as a long "
        "time (n/a if no trial or no end time)",
    ),
    ("skip_reason", "why the TLX was skipped, as recorded by the console (n/a if answered)"),
]


#: Levels of the ``response`` column of ``phenotype/nasatlx.tsv``.
TLX_RESPONSE_LEVELS = {
    "answered": "the subject answered; the rating, choice, weight and score columns hold it",
    "skipped": "the experimenter skipped the questionnaire; those columns are n/a",
}


def seconds_between(start: str | None, end: str) -> float | None:
    """Seconds from ISO time `start` to ISO time `end` (None without a start)."""
    if not start:
        return None
    delta = pd.Timestamp(end) - pd.Timestamp(start)
    return round(delta.total_seconds(), 3)


def tlx_table(
    sid: str,
    trials: list[TrialRecord],
    questionnaires: list[dict[str, Any]],
    skips: list[QuestionnaireSkip],
) -> pd.DataFrame:
    """``phenotype/nasatlx.tsv``: every NASA TLX answered or skipped, in the order stored."""
    by_id = {t.trial_id: t for t in trials}
    rows: list[tuple[str, int, dict[str, Any]]] = []

    def ids(trial_id: int | None, session_id: str, at: str) -> dict[str, Any]:
        t = by_id.get(trial_id) if trial_id is not None else None
        return {
            "participant_id": sid,
            "session_id": session_id,
            "run": t.run if t else None,
            "acq": t.strategy if t else None,
            "task": t.protocol if t else None,
            "submitted_at": at,
            "time_after_trial": seconds_between(t.ended_at if t else None, at),
        }

    for q in questionnaires:
        if q["instrument"] != TLX_INSTRUMENT:
            continue
        row = ids(q["trial_id"], q["session_id"], q["submitted_at"])
        row.update(response="answered", skip_reason=None)
        row.update(tsv_row(TlxResponse.model_validate(q["answers"])))
        rows.append((q["submitted_at"], 0, row))
    for k in skips:
        row = ids(k.trial_id, k.session_id, k.skipped_at)
        row.update(response="skipped", skip_reason=k.reason)
        rows.append((k.skipped_at, 1, row))
    rows.sort(key=lambda r: (r[0], r[1]))  # ISO 8601 UTC strings of one format sort as times
    cols = [c for c, _ in TLX_ID_COLUMNS] + TLX_COLUMNS
    table = pd.DataFrame([r for _, _, r in rows], columns=cols)
    # Whole numbers stay whole next to the n/a of a skipped row.
    ints = ["run"] + [f"{s}_{kind}" for s in SUBSCALES for kind in ("rating", "weight")]
    for c in ints:
        table[c] = table[c].astype("Int64")
    return table


def read_tsv(data: bytes | str | Path | io.BytesIO) -> pd.DataFrame:
    """Load one of the exported TSV files with pandas (``n/a`` read as missing)."""
    src = io.BytesIO(data) if isinstance(data, bytes) else data
    return pd.read_csv(src, sep="\t", na_values=[NA], keep_default_na=False)


def write_tsv(df: pd.DataFrame) -> bytes:
    """A table as BIDS TSV bytes: tab-separated, a header, ``n/a`` for missing values."""
    return df.to_csv(sep="\t", index=False, na_rep=NA, lineterminator="\n").encode()
