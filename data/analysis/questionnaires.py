"""The NASA TLX answers of a study's sources, for Fig. 5 and the statistics.

A data folder's ledger (``ledger.sqlite3``) or an export's ``phenotype/nasatlx.tsv`` (a zip or
its unzipped folder) gives one row per TLX asked after a trial, answered or skipped
(:func:`data.study.export.tlx_table`: the same table either way). A single ``.mcap`` file has
none. Per subject and strategy, :func:`tlx_values` averages the answered rows (one per
strategy block; more with repetitions); a subject and strategy whose every TLX was skipped is a
missing cell, reported with the skip's reason.
"""

from __future__ import annotations

import zipfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from data.study.tlx import SUBSCALES

#: The TLX scores analysed: raw and weighted TLX, then each subscale's rating.
TLX_MEASURES: dict[str, str] = {
    "raw_tlx": "Raw TLX",
    "weighted_tlx": "Weighted TLX",
    **{f"{s}_rating": s.capitalize() for s in SUBSCALES},
}
NASATLX_MEMBER = "phenotype/nasatlx.tsv"


@dataclass
class LoadedTlx:
    """Every TLX row of the sources (answered or skipped), and notes on what was read."""

    table: pd.DataFrame
    notes: list[str] = field(default_factory=list)


def _from_ledger(folder: Path) -> pd.DataFrame:
    from data.study.ledger import Ledger
    from data.study.questionnaires import TLX_INSTRUMENT
    from data.study.tlx_table import tlx_table

    parts = []
    with Ledger(folder) as led:
        for sid in led.subjects():
            parts.append(
                tlx_table(
                    sid,
                    led.trials(subject_id=sid),
                    led.questionnaires(sid),
                    led.questionnaire_skips(sid, TLX_INSTRUMENT),
                )
            )
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def _from_archive(source: Path) -> pd.DataFrame:
    from data.study.tlx_table import read_tsv

    with zipfile.ZipFile(source) as zf:
        members = [n for n in zf.namelist() if n.endswith(NASATLX_MEMBER)]
        parts = [read_tsv(zf.read(n)) for n in members]
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def load_tlx(sources: Iterable[str | Path]) -> LoadedTlx:
    """The TLX rows of every source (see the module docstring); rows repeated across sources
    (the same subject, session and run in two of them) are kept once."""
    from data.study.records import LEDGER_FILE
    from data.study.tlx_table import read_tsv

    tables: list[pd.DataFrame] = []
    notes: list[str] = []
    for src in sources:
        path = Path(src)
        if path.is_dir() and (path / LEDGER_FILE).is_file():
            table = _from_ledger(path)
        elif path.is_dir() and (path / NASATLX_MEMBER).is_file():
            table = read_tsv(path / NASATLX_MEMBER)
        elif path.is_file() and zipfile.is_zipfile(path):
            table = _from_archive(path)
        else:
            notes.append(f"{path}: no NASA TLX (no ledger, no {NASATLX_MEMBER})")
            continue
        notes.append(f"{path}: {len(table)} NASA TLX row(s)")
        tables.append(table)
    table = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame()
    if not table.empty:
        key = ["participant_id", "session_id", "run", "response"]
        before = len(table)
        table = table.drop_duplicates(subset=key).reset_index(drop=True)
        if len(table) < before:
            notes.append(f"{before - len(table)} TLX row(s) found in two sources kept once")
    return LoadedTlx(table, notes)


def tlx_values(
    table: pd.DataFrame, subjects: Iterable[str], strategies: Iterable[str]
) -> tuple[pd.DataFrame, list[str]]:
    """A long table (subject, strategy, measure, value) of the TLX measures over `subjects` x
    `strategies` (NaN where no TLX was answered), and why each missing cell is missing."""
    rows: list[dict[str, object]] = []
    why: list[str] = []
    answered = (
        table[table["response"] == "answered"] if not table.empty else pd.DataFrame(columns=[])
    )
    for subject in subjects:
        for strategy in strategies:
            mine = answered
            if not answered.empty:
                mine = answered[
                    (answered["participant_id"] == subject) & (answered["acq"] == strategy)
                ]
            if mine.empty:
                skipped = pd.DataFrame()
                if not table.empty:
                    skipped = table[
                        (table["participant_id"] == subject)
                        & (table["acq"] == strategy)
                        & (table["response"] == "skipped")
                    ]
                reason = (
                    f"skipped ({'; '.join(str(r) for r in skipped['skip_reason'])})"
                    if not skipped.empty
                    else "none recorded"
                )
                why.append(f"NASA TLX {subject} {strategy.upper()}: {reason}")
            for measure in TLX_MEASURES:
                value = float(mine[measure].astype(float).mean()) if not mine.empty else None
                rows.append(
                    {"subject": subject, "strategy": strategy, "measure": measure, "value": value}
                )
    long = pd.DataFrame(rows, columns=["subject", "strategy", "measure", "value"])
    long["value"] = long["value"].astype(float)
    return long, why
