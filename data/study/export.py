"""One zip per subject in a BIDS-like layout (https://bids-specification.readthedocs.io).

Layout of ``sub-01.zip`` (``<stem>`` = ``sub-01_ses-01_task-<protocol>_acq-<strategy>_run-NN``)::

    dataset_description.json         Name, BIDSVersion, DatasetType, GeneratedBy
    README.md                        what is where
    participants.tsv / .json         participant_id (the pseudonym only)
    phenotype/nasatlx.tsv / .json    one row per NASA TLX asked after a trial, answered or
                                     skipped, in the order they were stored: participant_id,
                                     session_id, run, acq, task, response (answered | skipped),
                                     submitted_at, time_after_trial, skip_reason, the six
                                     ratings, the 15 pairwise choices, the six weights, raw and
                                     weighted TLX, instrument version (all n/a when skipped)
    sourcedata/sub-01/ses-01/<stem>.mcap        the recorded trial, byte for byte
    sub-01/sub-01_trials.tsv         every trial of the ledger: session, run, order, strategy,
                                     protocol, status, data kept, file
    sub-01/ses-01/beh/<stem>_beh.tsv / .json    the time series (data/timeseries.py columns +
                                     seq, trial_state); the sidecar gives every column's
                                     description and unit, SamplingFrequency, task, strategy
    sub-01/ses-01/beh/<stem>_events.tsv / .json onset, duration, trial_type, value, cycle,
                                     source, detail (data.trialfiles.reader.EVENT_COLUMNS)
    sub-01/ses-01/beh/<stem>_metrics.tsv        Table I metrics (data.analysis.metrics), trial:
                                     one row for the whole trial, one per mode (assist, resist)
    sourcedata/sub-01/ses-01/practice/<stem>.mcap, <stem>_beh.tsv, ...
                                     a practice trial (outside the plan): its file and the
                                     same derived files, kept out of the BIDS ``beh/`` folders

TSV files are tab-separated with a header, ``n/a`` for missing values, as BIDS asks.
Absolute times of frames and events (Unix ns) stay in the MCAP files only; the TSVs use trial
time [s]. The one wall-clock time is ``submitted_at`` in ``phenotype/nasatlx.tsv`` (ISO 8601,
UTC): when the ledger stored the answers or the experimenter's skip. With
``time_after_trial`` (seconds from the end of the trial) it shows a TLX answered late, e.g. when
the console was restarted while the subject was answering and the session reopened later.
A skipped TLX is a row with ``response`` = ``skipped``, its ``skip_reason``, and ``n/a`` in every
rating, choice, weight and score column: select ``response == "answered"`` for the scores.
Nothing but pseudonyms enters the archive: ids are checked by :mod:`data.study.ids`.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import pandas as pd

from data.analysis.metrics import cycle_metrics, trial_metrics
from data.study.ids import UnsafeIdError, validate_subject_id
from data.study.ledger import Ledger
from data.study.questionnaires import TLX_INSTRUMENT
from data.study.records import LEDGER_FILE, QuestionnaireSkip, TrialRecord
from data.study.tlx import SUBSCALES, TlxResponse, tsv_row
from data.study.tlx import TSV_COLUMNS as TLX_COLUMNS
from data.study.tlx import TSV_DESCRIPTIONS as TLX_DESCRIPTIONS
from data.timeseries import NUMERIC_COLUMNS, TEXT_COLUMNS
from data.trialfiles.file_state import check_file, describe_state
from data.trialfiles.layout import TrialFileError, software_versions
from data.trialfiles.reader import EVENT_COLUMNS, TrialData, read_trial

BIDS_VERSION = "1.9.0"
NA = "n/a"

#: Extra columns of ``*_beh.tsv`` after those of data/timeseries.py.
BEH_EXTRA_COLUMNS: list[tuple[str, str, str]] = [
    ("seq", "1", "controller tick counter (gaps mark lost ticks)"),
    ("trial_state", "", "controller trial state: running, paused, holding, done, idle"),
]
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
#: ``phenotype/nasatlx.tsv`` columns with units, for the sidecar.
TLX_UNITS = {"time_after_trial": "s"}
TRIALS_COLUMNS: list[tuple[str, str]] = [
    ("session_id", "session"),
    ("run", "run number (n/a: never started)"),
    ("order_index", "position in the session plan (n/a: a practice trial)"),
    ("practice", "true for a practice trial (outside the plan, left out of the analysis)"),
    ("strategy", "adaptation strategy (acq)"),
    ("protocol", "protocol (task)"),
    ("status", "planned, running, complete, aborted or interrupted"),
    ("message_count", "messages recorded (kept, for an interrupted trial)"),
    ("kept_seconds", "seconds of data kept by recovery (interrupted trials)"),
    ("file", "the trial's MCAP file under sourcedata/ (n/a: none)"),
]


class ExportError(ValueError):
    """An export that cannot be made (bad subject id, no ledger, no such subject)."""


@dataclass
class ExportResult:
    """What an export wrote: the zip, the trials exported (stems) and those skipped (why)."""

    path: Path
    trials: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    files: list[str] = field(default_factory=list)


def _tsv(df: pd.DataFrame) -> bytes:
    return df.to_csv(sep="\t", index=False, na_rep=NA, lineterminator="\n").encode()


def _json(obj: Any) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode()


def sampling_frequency(td: TrialData) -> float | None:
    """The trial's loop rate [Hz]: from the recorded loop config, else the median tick period."""
    loop = td.trial.get("loop")
    if isinstance(loop, dict) and loop.get("rate_hz"):
        return float(loop["rate_hz"])
    t = td.timeseries["t"].to_numpy(dtype=float)
    if len(t) < 2:
        return None
    return round(1.0 / float(np.median(np.diff(t))), 3)


def beh_sidecar(td: TrialData, trial: TrialRecord) -> dict[str, Any]:
    """The JSON sidecar of a ``*_beh.tsv``: column descriptions and units, sampling rate."""
    cols = [c for c, _, _ in NUMERIC_COLUMNS] + [c for c, _ in TEXT_COLUMNS]
    cols += [c for c, _, _ in BEH_EXTRA_COLUMNS]
    side: dict[str, Any] = {
        "TaskName": trial.protocol,
        "Strategy": trial.strategy,
        "TrialStatus": trial.status,
        "SamplingFrequency": sampling_frequency(td),
        "StartTime": 0.0,
        "Columns": cols,
    }
    for name, unit, desc in NUMERIC_COLUMNS + BEH_EXTRA_COLUMNS:
        side[name] = {"Description": desc, "Units": unit}
    for name, desc in TEXT_COLUMNS:
        side[name] = {"Description": desc}
    side["StrategyParameters"] = td.trial.get("strategy_config")
    side["VirtualSubject"] = td.trial.get("virtual_subject")
    side["SoftwareVersions"] = td.metadata.get("phri.software", {})
    side["Gaps"] = td.gaps
    return side


def events_sidecar() -> dict[str, Any]:
    """The JSON sidecar of every ``*_events.tsv``."""
    return {
        name: {"Description": desc, **({"Units": unit} if unit else {})}
        for name, unit, desc in EVENT_COLUMNS
        if name != "t_ns"
    }


def trial_metrics_table(ts: pd.DataFrame) -> pd.DataFrame:
    """Table I metrics of one trial: a row ``trial`` and one per mode (assist, resist)."""
    rows: list[dict[str, object]] = [{"scope": "trial", **trial_metrics(ts)}]
    split = cycle_metrics(ts)
    for phase, vals in split.iterrows():
        # cycle_metrics names its columns by metric (strs).
        rows.append({"scope": str(phase), **cast(dict[str, object], vals.to_dict())})
    return pd.DataFrame(rows)


def export_subject(
    data_dir: str | Path,
    subject_id: str,
    out_zip: str | Path | None = None,
    progress: Callable[[str], None] | None = print,
) -> ExportResult:
    """Write one subject's trials and questionnaires as a BIDS-like zip (module docstring).

    Trials whose file is unfinished (recover it first), missing or unreadable are listed in
    ``skipped`` and left out; running trials are left out. The zip is written to a temporary
    file and moved into place, so a failed export leaves no partial archive.
    Default output: ``<data_dir>/exports/<subject>.zip``.
    """
    say = progress or (lambda _m: None)
    try:
        sid = validate_subject_id(subject_id)
    except UnsafeIdError as exc:
        raise ExportError(str(exc)) from None
    data = Path(data_dir)
    if not (data / LEDGER_FILE).is_file():
        raise ExportError(f"{data}: no study ledger ({LEDGER_FILE}) in this folder")
    with Ledger(data) as ledger:
        if sid not in ledger.subjects():
            raise ExportError(f"{data}: no subject {sid} in the ledger")
        trials = ledger.trials(subject_id=sid)
        questionnaires = ledger.questionnaires(sid)
        skips = ledger.questionnaire_skips(sid, TLX_INSTRUMENT)
        files = {t.trial_id: ledger.mcap_file(t) for t in trials if t.mcap_path}
    out = Path(out_zip) if out_zip is not None else data / "exports" / f"{sid}.zip"
    out.parent.mkdir(parents=True, exist_ok=True)
    result = ExportResult(path=out)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            _write_trials(zf, sid, trials, files, result, say)
            _write_common(zf, sid, trials, questionnaires, skips, result)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    say(f"wrote {out}: {len(result.trials)} trials, {len(result.skipped)} skipped")
    return result


def _add(
    zf: zipfile.ZipFile, name: str, data: bytes, result: ExportResult, store: bool = False
) -> None:
    zf.writestr(name, data, compress_type=zipfile.ZIP_STORED if store else zipfile.ZIP_DEFLATED)
    result.files.append(name)


def _write_trials(
    zf: zipfile.ZipFile,
    sid: str,
    trials: list[TrialRecord],
    files: dict[int, Path],
    result: ExportResult,
    say: Callable[[str], None],
) -> None:
    todo = [t for t in trials if t.trial_id in files and t.status != "running"]
    for i, trial in enumerate(todo, 1):
        path = files[trial.trial_id]
        state = check_file(path)
        if state != "finished":
            result.skipped.append(describe_state(path, state))
            say(f"[{i}/{len(todo)}] skipped: {describe_state(path, state)}")
            continue
        try:
            td = read_trial(path)
        except TrialFileError as exc:
            result.skipped.append(str(exc))
            say(f"[{i}/{len(todo)}] skipped: {exc}")
            continue
        if td.trial.get("subject", sid) != sid:
            msg = f"{path}: recorded for {td.trial.get('subject')!r}, not {sid}; left out"
            result.skipped.append(msg)
            say(f"[{i}/{len(todo)}] skipped: {msg}")
            continue
        stem = trial.stem
        _add(zf, archive_file(trial), path.read_bytes(), result, store=True)
        beh = _derived_prefix(trial)
        ts = td.timeseries.drop(columns=["t_ns"])
        _add(zf, f"{beh}_beh.tsv", _tsv(ts), result)
        _add(zf, f"{beh}_beh.json", _json(beh_sidecar(td, trial)), result)
        ev = td.events.drop(columns=["t_ns"])
        _add(zf, f"{beh}_events.tsv", _tsv(ev), result)
        _add(zf, f"{beh}_events.json", _json(events_sidecar()), result)
        _add(zf, f"{beh}_metrics.tsv", _tsv(trial_metrics_table(td.timeseries)), result)
        result.trials.append(stem)
        say(f"[{i}/{len(todo)}] {stem}: {len(ts)} rows, {len(ev)} events ({trial.status})")


def _write_common(
    zf: zipfile.ZipFile,
    sid: str,
    trials: list[TrialRecord],
    questionnaires: list[dict[str, Any]],
    skips: list[QuestionnaireSkip],
    result: ExportResult,
) -> None:
    version = software_versions().get("phri-console", "unknown")
    _add(
        zf,
        "dataset_description.json",
        _json(
            {
                "Name": f"pHRI admittance-control trials, {sid}",
                "BIDSVersion": BIDS_VERSION,
                "DatasetType": "raw",
                "GeneratedBy": [{"Name": "phri-console", "Version": version}],
            }
        ),
        result,
    )
    _add(zf, "README.md", (__doc__ or "").encode(), result)
    _add(zf, "participants.tsv", _tsv(pd.DataFrame({"participant_id": [sid]})), result)
    _add(
        zf,
        "participants.json",
        _json({"participant_id": {"Description": "subject pseudonym (never a real identity)"}}),
        result,
    )
    _add(zf, "phenotype/nasatlx.tsv", _tsv(tlx_table(sid, trials, questionnaires, skips)), result)
    _add(zf, "phenotype/nasatlx.json", _json(tlx_sidecar()), result)
    exported = set(result.trials)
    listing = []
    for t in trials:
        stem = t.stem if t.run is not None else None
        src = archive_file(t) if stem is not None else None
        listing.append(
            {
                "session_id": t.session_id,
                "run": t.run,
                "order_index": t.order_index,
                "practice": "true" if t.practice else "false",
                "strategy": t.strategy,
                "protocol": t.protocol,
                "status": t.status,
                "message_count": t.message_count,
                "kept_seconds": t.kept_seconds,
                "file": src if stem in exported else None,
            }
        )
    table = pd.DataFrame(listing, columns=[c for c, _ in TRIALS_COLUMNS])
    for c in ("run", "order_index", "message_count"):
        table[c] = table[c].astype("Int64")
    _add(zf, f"{sid}/{sid}_trials.tsv", _tsv(table), result)


def archive_file(trial: TrialRecord) -> str:
    """Where a started trial's MCAP file goes in the archive (practice trials apart)."""
    folder = f"sourcedata/{trial.subject_id}/{trial.session_id}"
    return (
        f"{folder}/practice/{trial.stem}.mcap" if trial.practice else f"{folder}/{trial.stem}.mcap"
    )


def _derived_prefix(trial: TrialRecord) -> str:
    """The path prefix of a trial's derived files (time series, events, metrics)."""
    if trial.practice:
        return f"sourcedata/{trial.subject_id}/{trial.session_id}/practice/{trial.stem}"
    return f"{trial.subject_id}/{trial.session_id}/beh/{trial.stem}"


def _seconds_between(start: str | None, end: str) -> float | None:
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
            "time_after_trial": _seconds_between(t.ended_at if t else None, at),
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


def tlx_sidecar() -> dict[str, Any]:
    """The JSON sidecar of ``phenotype/nasatlx.tsv``: every column's description (units and
    levels where it has them)."""
    side: dict[str, Any] = {c: {"Description": d} for c, d in TLX_ID_COLUMNS}
    side.update({c: {"Description": TLX_DESCRIPTIONS[c]} for c in TLX_COLUMNS})
    side["response"]["Levels"] = dict(TLX_RESPONSE_LEVELS)
    for c, unit in TLX_UNITS.items():
        side[c]["Units"] = unit
    return side


def read_tsv(data: bytes | str | Path | io.BytesIO) -> pd.DataFrame:
    """Load one of the exported TSV files with pandas (``n/a`` read as missing)."""
    src = io.BytesIO(data) if isinstance(data, bytes) else data
    return pd.read_csv(src, sep="\t", na_values=[NA], keep_default_na=False)
