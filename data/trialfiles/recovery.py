"""Recovery of trial files whose recording never finished (the writer died: crash, SIGKILL,
power loss, disk full).

Such a file has no summary or footer, so seeking readers refuse it, but every chunk flushed
before the crash is intact. :func:`recover_file` reads it with the stream reader, keeps every
complete record (schemas, channels, metadata, attachments, and the messages of every chunk that
is whole and passes its CRC), and rewrites them into a valid, indexed MCAP file with a
``phri.recovery`` metadata record saying what was kept.

What happens to the files (documented contract)::

    sub-01_..._run-03.mcap           the recovered, valid file (same name: the ledger's path)
    sub-01_..._run-03.mcap.partial   the original bytes, renamed, never modified

An empty file, a file that is not MCAP, or one cut before its MCAP header is complete is left
untouched (not even renamed) and reported with a clear message. A file a recorder still holds
open (flock) is skipped.

How the trial ended: with the study ledger, :func:`recover_data_dir` writes the trial's ledger
status into the recovered file as its ``phri.outcome`` record (as the recorder would have at
close), so ``phri analyze`` treats the file as the ledger does. A trial the ledger lists as
running was cut short: it becomes ``interrupted`` in both. A trial the ledger already has as
complete (or aborted) keeps that status: the console stopped after the trial had ended, e.g.
while the subject answered the NASA TLX (the recorder stays open for it), so only the
questionnaire's events are missing, and every frame, flushed at the trial's end, is kept.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import cast

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from data.study.ledger import Ledger
from data.study.records import LedgerError
from data.trialfiles.file_state import check_file, describe_state, file_in_use
from data.trialfiles.layout import (
    OUTCOME_RECORD,
    TOPIC_FRAME,
    Outcome,
    TrialFileError,
    decode_metadata,
    outcome_metadata,
)
from data.trialfiles.reader import read_trial

PARTIAL_SUFFIX = ".partial"


class RecoveryError(ValueError):
    """A file that cannot be recovered; the message names the file and why. It is untouched."""


@dataclass(frozen=True)
class RecoveryReport:
    """What recovery kept of one file.

    messages: messages kept; frames: ticks kept (/frame messages); kept_seconds: log-time span
    of the kept messages [s]; bytes_original / bytes_kept: size of the original file and the
    offset up to which its records were complete; stopped: why reading stopped; outcome: the
    ``phri.outcome`` status the recovered file holds (kept from the original or added), or None.
    """

    path: str
    original: str
    messages: int
    frames: int
    channels: int
    first_ns: int | None
    last_ns: int | None
    kept_seconds: float
    bytes_original: int
    bytes_kept: int
    stopped: str
    outcome: str | None = None

    def summary(self) -> str:
        """One line for a log or a notification."""
        lost = self.bytes_original - self.bytes_kept
        ended = f"; trial {self.outcome}" if self.outcome else ""
        return (
            f"{self.path}: recovered {self.messages} messages ({self.frames} frames, "
            f"{self.kept_seconds:.1f} s of data); {lost} trailing bytes were incomplete "
            f"({self.stopped}); original kept as {Path(self.original).name}{ended}"
        )


def _partial_name(path: Path) -> Path:
    cand = path.with_name(path.name + PARTIAL_SUFFIX)
    i = 1
    while cand.exists():
        cand = path.with_name(f"{path.name}{PARTIAL_SUFFIX}.{i}")
        i += 1
    return cand


def recover_file(
    path: str | Path, outcome: Outcome | None = None, note: str = ""
) -> RecoveryReport:
    """Rewrite an unfinished MCAP file into a valid one (see the module docstring).

    outcome: how the trial ended (``complete``, ``aborted``, ``interrupted``), written with
    `note` as the file's ``phri.outcome`` record unless the original already holds one (the
    writer died while finishing the file); None writes none, and readers then take the file
    for ``interrupted``. Raises :class:`RecoveryError` (file untouched) for a missing, empty,
    non-MCAP, already finished, in-use or header-less file; ValueError for an unknown outcome.
    """
    added = None if outcome is None else outcome_metadata(outcome, note, source="recovery")
    p = Path(path)
    state = check_file(p)
    if state == "finished":
        raise RecoveryError(f"{p}: already a finished MCAP file; nothing to recover")
    if state != "unfinished":
        raise RecoveryError(describe_state(p, state) + "; left untouched")
    if file_in_use(p):
        raise RecoveryError(f"{p}: a recorder is still writing it; left untouched")
    size = p.stat().st_size

    header: Header | None = None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    items: list[Message | Metadata | Attachment] = []
    kept_offset = 0
    stopped = "end of file"
    with p.open("rb") as f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=size)
        records = reader.records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except Exception as exc:  # noqa: BLE001 - any parse failure ends the complete part
                if kept_offset < size:
                    stopped = f"incomplete record at byte {kept_offset}: {type(exc).__name__}"
                break
            # Chunks yield their records at once after being read whole: the stream position
            # is then past the chunk, so the offset marks the end of the last complete record.
            kept_offset = f.tell()
            if isinstance(rec, Header):
                header = rec
            elif isinstance(rec, Schema):
                schemas.setdefault(rec.id, rec)
            elif isinstance(rec, Channel):
                channels.setdefault(rec.id, rec)
            elif isinstance(rec, Message | Metadata | Attachment):
                items.append(rec)
    if header is None:
        raise RecoveryError(
            f"{p}: truncated before its MCAP header was complete ({size} bytes); nothing to "
            "recover; left untouched"
        )

    tmp = p.with_name(p.name + ".recovering")
    tmp.unlink(missing_ok=True)
    messages = frames = 0
    first_ns: int | None = None
    last_ns: int | None = None
    frame_ch = {cid for cid, ch in channels.items() if ch.topic == TOPIC_FRAME}
    kept_outcome = next(
        (
            str(decode_metadata(r.metadata).get("status"))
            for r in items
            if isinstance(r, Metadata) and r.name == OUTCOME_RECORD
        ),
        None,
    )
    if kept_outcome is not None:
        added = None
    try:
        with tmp.open("xb") as out:
            w = Writer(out, compression=CompressionType.ZSTD)
            w.start(profile=header.profile, library=header.library)
            schema_ids = {
                sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in schemas.items()
            }
            chan_ids: dict[int, int] = {}
            for cid, ch in channels.items():
                chan_ids[cid] = w.register_channel(
                    ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0), ch.metadata
                )
            for rec in items:
                if isinstance(rec, Message):
                    if rec.channel_id not in chan_ids:
                        continue
                    w.add_message(
                        chan_ids[rec.channel_id],
                        rec.log_time,
                        rec.data,
                        rec.publish_time,
                        rec.sequence,
                    )
                    messages += 1
                    frames += rec.channel_id in frame_ch
                    first_ns = rec.log_time if first_ns is None else min(first_ns, rec.log_time)
                    last_ns = rec.log_time if last_ns is None else max(last_ns, rec.log_time)
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, rec.metadata)
                else:
                    w.add_attachment(
                        rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data
                    )
            # first_ns and last_ns are set together, by the first message kept.
            kept_seconds = 0.0 if first_ns is None else (cast(int, last_ns) - first_ns) / 1e9
            w.add_metadata(
                "phri.recovery",
                {
                    "original_file": _partial_name(p).name,
                    "original_bytes": str(size),
                    "kept_bytes": str(kept_offset),
                    "messages": str(messages),
                    "frames": str(frames),
                    "kept_seconds": f"{kept_seconds:.3f}",
                    "stopped": stopped,
                    "recovered_ns": str(time.time_ns()),
                },
            )
            if added is not None:
                w.add_metadata(OUTCOME_RECORD, added)
            w.finish()  # type: ignore[no-untyped-call]  # mcap leaves Writer.finish unannotated
            out.flush()
            os.fsync(out.fileno())
        with tmp.open("rb") as check:
            make_reader(check).get_summary()  # the rewritten file must be readable by seeking
    except OSError as exc:  # e.g. the disk is still full: say so, leave the original as it is
        tmp.unlink(missing_ok=True)
        raise RecoveryError(
            f"{p}: cannot write the recovered file next to it: {exc.strerror or exc}; "
            "left untouched (free space and recover again)"
        ) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    partial = _partial_name(p)
    os.replace(p, partial)
    os.replace(tmp, p)
    _fsync_dir(p.parent)
    return RecoveryReport(
        path=str(p),
        original=str(partial),
        messages=messages,
        frames=frames,
        channels=len(channels),
        first_ns=first_ns,
        last_ns=last_ns,
        kept_seconds=kept_seconds,
        bytes_original=size,
        bytes_kept=kept_offset,
        stopped=stopped,
        outcome=kept_outcome if added is None else outcome,
    )


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def find_unfinished(data_dir: str | Path) -> list[Path]:
    """Trial files (``*.mcap``) under `data_dir` that were never finished and that no recorder
    holds open, sorted by path."""
    out = []
    for p in sorted(Path(data_dir).rglob("*.mcap")):
        if p.is_file() and check_file(p) == "unfinished" and not file_in_use(p):
            out.append(p)
    return out


@dataclass(frozen=True)
class RecoveryOutcome:
    """One file handled by :func:`recover_data_dir`: its report, or the error that left it
    untouched; trial_id: the ledger trial recorded in the file (None without a ledger or for a
    file the ledger does not know); status: that trial's ledger status after recovery
    (``interrupted`` when it was running; ``complete`` or ``aborted`` when the trial had ended
    before the console stopped, e.g. during its questionnaire)."""

    path: str
    report: RecoveryReport | None
    error: str | None
    trial_id: int | None
    status: str | None = None


def recover_data_dir(
    data_dir: str | Path,
    ledger: Ledger | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[RecoveryOutcome]:
    """Recover every unfinished trial file in `data_dir` (what the console runs on start).

    With a :class:`data.study.ledger.Ledger`, each recovered file gets its trial's outcome: a trial
    still running is marked interrupted with how much was kept, and its file says
    ``interrupted``; a trial that had already ended keeps its ledger status (complete or
    aborted), which its file then says too. Trials the ledger still lists as running whose file
    is missing or unrecoverable are marked interrupted with nothing kept. `progress` gets one
    line per file.
    """
    say = progress or (lambda _msg: None)
    outcomes: list[RecoveryOutcome] = []
    handled: set[int] = set()
    for path in find_unfinished(data_dir):
        trial = ledger.trial_by_path(path) if ledger is not None else None
        ended = trial is not None and trial.status in ("complete", "aborted")
        cut = trial is not None and trial.status in ("running", "interrupted")
        outcome: Outcome | None = None
        note = ""
        if ended:
            assert trial is not None
            outcome = cast(Outcome, trial.status)  # ended: "complete" or "aborted"
            note = (
                f"the trial had ended ({trial.status}, from the ledger) when the console stopped "
                "before closing its file" + (f"; {trial.note}" if trial.note else "")
            )
        elif cut:
            outcome = "interrupted"
            note = "the recording was cut short (the console stopped during the trial)"
        try:
            report = recover_file(path, outcome, note)
        except (RecoveryError, OSError) as exc:
            say(f"{exc}")
            outcomes.append(RecoveryOutcome(str(path), None, str(exc), None))
            continue
        say(report.summary())
        tid = status = None
        if cut:
            assert trial is not None and ledger is not None
            ledger.mark_interrupted(
                trial.trial_id,
                message_count=report.messages,
                kept_seconds=report.kept_seconds,
                note=f"recovered: {report.frames} frames, {report.kept_seconds:.1f} s kept; "
                f"original in {Path(report.original).name}",
            )
            handled.add(trial.trial_id)
        if trial is not None and ledger is not None:
            tid = trial.trial_id
            status = ledger.trial(tid).status
        outcomes.append(RecoveryOutcome(str(path), report, None, tid, status))
    if ledger is not None:
        for trial in ledger.trials(status="running"):
            if trial.trial_id in handled or trial.mcap_path is None:
                continue
            f = ledger.mcap_file(trial)
            if file_in_use(f):
                continue  # a recorder of this process or another is writing it
            state = check_file(f)
            if state == "finished":
                note = "the recording finished but the trial was never closed"
                try:
                    td = read_trial(f)
                    ts = td.timeseries
                    n = td.message_count
                    secs = float(ts["t_ns"].iloc[-1] - ts["t_ns"].iloc[0]) / 1e9 if len(ts) else 0.0
                except (TrialFileError, OSError):
                    n, secs = None, None
            else:
                note = describe_state(f, state)
                n, secs = 0, 0.0
            try:
                ledger.mark_interrupted(trial.trial_id, n, secs, note=note)
            except LedgerError as exc:
                say(str(exc))
                continue
            say(f"trial {trial.trial_id} ({trial.mcap_path}) marked interrupted: {note}")
    return outcomes
