"""One MCAP file per trial: the recorder (off the hot path) and the reader.

File layout (JSON messages, each channel with a JSON schema, zstd chunks)::

    /frame                     FrameHeader        t, cycle, phase, trial state, hold (per tick)
    /robot/state               RobotState         q, dq, dq_cmd
    /robot/wrench              Wrench             raw F/T and the tared human force
    /robot/ee                  EndEffectorPose    measured pose and tracking error
    /reference                 ReferencePoses     reference and desired (admittance) motion
    /gains                     GainsRecord        K, D, dK/dt, target K, compute time
    /interpretation            InterpretationRecord
    /power                     PowerRecord        passivity terms
    /controller/timing         TickTiming         (when the controller sends it)
    /tf                        foxglove.FrameTransforms  base->ee, base->reference, base->desired
    /controller/events/phase   PhaseEvent
    /controller/events/trial   TrialEvent
    /safety                    SafetyEvent
    /console/events            ConsoleEvent       phases, prompts, commands, questionnaires

Each :class:`data.wire.messages.StateFrame` is split into the per-tick channels (one per part of
``data.wire.messages.FRAME_PARTS``; the desired motion travels with the reference in
``ReferencePoses``, as the controller publishes it). Every message of one frame carries the
frame's ``seq`` as its MCAP sequence number and its ``t_ns`` (Unix epoch ns, the one epoch of
the system) as log time, so the reader joins the parts back into frames and counts gaps.

Metadata records: ``phri.trial`` (what the caller passes: subject, session, run, strategy and
its parameters, protocol, virtual subject and seed, ...; every value JSON-encoded),
``phri.software`` (versions of Python and our dependencies) and ``phri.recording`` (format
version, epoch, flush interval); at close, ``phri.outcome`` (how the trial ended: ``complete``,
``aborted`` or ``interrupted``, with a note), which ``phri analyze`` selects trials by; a
recovered file gets ``phri.recovery`` and, from the ledger, the ``phri.outcome`` its trial had
(:mod:`data.trialfiles.recovery`). Attachments: whatever the caller passes (protocol file, PNF
path file, robot model).

Durability: the writer thread closes the chunk, flushes and fsyncs at least every
``flush_interval`` (default 0.5 s) and at every :meth:`TrialRecorder.mark_phase`, so a crash loses
at most the last interval; :mod:`data.trialfiles.recovery` turns such an unfinished file into a
valid one.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.metadata
import io
import itertools
import json
import logging
import os
import platform
import queue
import struct
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np
import pandas as pd
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel, Field, ValidationError

from data.study.ids import validate_session_id, validate_subject_id
from data.timeseries import COLUMN_NAMES
from data.wire.messages import (
    FRAME_PARTS,
    Finite,
    PhaseEvent,
    Record,
    SafetyEvent,
    StateFrame,
    TrialEvent,
    TrialState,
    schema_name,
    to_row,
)

try:  # POSIX advisory lock: recovery must not touch a file that is still being written
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]  # None stands in for the POSIX-only module

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_TAIL = 1 + 8 + 20 + len(MCAP_MAGIC)  # footer opcode, length, body; closing magic
_MIN_UNIX_NS = 10**18  # 2001-09-09: smaller log times are not Unix-epoch nanoseconds

TOPIC_FRAME = "/frame"
TOPIC_TF = "/tf"
TOPIC_CONSOLE = "/console/events"
#: StateFrame part -> channel topic.
PART_TOPICS: dict[str, str] = {
    "robot": "/robot/state",
    "wrench": "/robot/wrench",
    "ee": "/robot/ee",
    "poses": "/reference",
    "gains": "/gains",
    "interpretation": "/interpretation",
    "power": "/power",
    "timing": "/controller/timing",
}
#: Event record type -> channel topic.
EVENT_TOPICS: dict[type[Record], str] = {
    PhaseEvent: "/controller/events/phase",
    TrialEvent: "/controller/events/trial",
    SafetyEvent: "/safety",
}
FRAME_TOPICS: tuple[str, ...] = (TOPIC_FRAME, *PART_TOPICS.values(), TOPIC_TF)

#: Packages whose versions every file records.
SOFTWARE_PACKAGES: tuple[str, ...] = (
    "phri-console",
    "numpy",
    "scipy",
    "pandas",
    "pydantic",
    "mcap",
    "zstandard",
    "eclipse-zenoh",
    "viser",
    "mujoco",
    "pin",
    "cvxpy",
    "clarabel",
)


#: How a trial ended, as its file's ``phri.outcome`` record says: run to its end (``complete``),
#: stopped by the experimenter, a safety hold or the controller (``aborted``), or cut short by a
#: lost controller or a crash of the console (``interrupted``; the data up to then is kept).
Outcome = Literal["complete", "aborted", "interrupted"]
OUTCOMES: tuple[str, ...] = ("complete", "aborted", "interrupted")
#: Name of the metadata record that says how the trial ended.
OUTCOME_RECORD = "phri.outcome"


def outcome_metadata(outcome: str, note: str = "", **extra: Any) -> dict[str, str]:
    """The ``phri.outcome`` record (JSON-encoded values): status, note, closed_ns [Unix ns] and
    any extra keys. Raises ValueError for a status not in :data:`OUTCOMES`."""
    if outcome not in OUTCOMES:
        raise ValueError(f"outcome must be one of {', '.join(OUTCOMES)}, got {outcome!r}")
    return encode_metadata({"status": outcome, "note": note, "closed_ns": time.time_ns(), **extra})


class TrialFileError(ValueError):
    """A trial file that cannot be read: missing, empty, not MCAP, unfinished or corrupt."""


class RecorderError(RuntimeError):
    """The recorder could not be created (file exists, cannot be opened, bad metadata)."""


# --------------------------------------------------------------------------------------------
# Records the recorder adds to those of data/wire/messages.py
# --------------------------------------------------------------------------------------------


class FrameHeader(Record):
    """The scalar part of a StateFrame (one per tick on /frame)."""

    t: Finite = Field(description="trial time [s]")
    cycle: int = Field(ge=-1, description="cycle index (-1 while settling or idle)")
    phase: str = Field(description="protocol phase asked of the subject")
    trial_state: TrialState
    holding: bool = Field(description="a safety hold is active")


ConsoleEventKind = Literal["phase", "prompt", "command", "questionnaire", "trial", "note"]


class ConsoleEvent(Record):
    """Something the console did or showed (on /console/events)."""

    kind: ConsoleEventKind = Field(description="phase, prompt, command, questionnaire, trial, note")
    name: str = Field(description="e.g. the phase, the prompt text's key, the command name")
    t: float | None = Field(None, description="trial time [s], when known")
    data: dict[str, Any] = Field(default_factory=dict, description="free JSON details")


def _foxglove_time() -> dict[str, Any]:
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
    }


def _foxglove_xyz(title: str, keys: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": title,
        "properties": {k: {"type": "number"} for k in keys},
    }


#: JSON schema of Foxglove's well-known ``foxglove.FrameTransform`` (fields as the Foxglove
#: schema defines them; written out here because the data package takes no Foxglove dependency).
FRAME_TRANSFORM_SCHEMA: dict[str, Any] = {
    "title": "foxglove.FrameTransform",
    "description": "A transform between two reference frames in 3D space",
    "type": "object",
    "properties": {
        "timestamp": _foxglove_time(),
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _foxglove_xyz("foxglove.Vector3", "xyz"),
        "rotation": _foxglove_xyz("foxglove.Quaternion", "xyzw"),
    },
}
#: ``foxglove.FrameTransforms``: several transforms in one message (one per tick on /tf).
FRAME_TRANSFORMS_SCHEMA: dict[str, Any] = {
    "title": "foxglove.FrameTransforms",
    "description": "An array of FrameTransform messages",
    "type": "object",
    "properties": {"transforms": {"type": "array", "items": FRAME_TRANSFORM_SCHEMA}},
}
TF_FRAMES = {"base": "base", "ee": "ee", "reference": "reference", "desired": "desired"}


@dataclass(frozen=True)
class ChannelSpec:
    """A channel's schema: name, encoding (``jsonschema``) and the schema bytes."""

    schema_name: str
    schema: bytes
    schema_encoding: str = "jsonschema"
    message_encoding: str = "json"


@functools.cache
def spec_for_model(model: type[BaseModel]) -> ChannelSpec:
    """The channel spec of a pydantic record (its JSON schema), cached per class."""
    name = schema_name(model)
    return ChannelSpec(name, json.dumps(model.model_json_schema(), separators=(",", ":")).encode())


TF_SPEC = ChannelSpec(
    "foxglove.FrameTransforms", json.dumps(FRAME_TRANSFORMS_SCHEMA, separators=(",", ":")).encode()
)


def software_versions() -> dict[str, str]:
    """Versions of Python and of the packages in :data:`SOFTWARE_PACKAGES` ('absent' if not
    installed), read with importlib.metadata (nothing is imported)."""
    out = {"python": platform.python_version()}
    for pkg in SOFTWARE_PACKAGES:
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "absent"
    return out


def _json_default(obj: Any) -> Any:
    if isinstance(obj, BaseModel):
        return obj.model_dump(mode="json")
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return obj.as_posix()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def encode_metadata(metadata: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata is str -> str: every value JSON-encoded (pydantic models dumped)."""
    out = {}
    for key, value in metadata.items():
        if not isinstance(key, str) or not key:
            raise RecorderError(f"metadata keys must be non-empty strings, got {key!r}")
        try:
            out[key] = json.dumps(value, default=_json_default, allow_nan=False, sort_keys=True)
        except (TypeError, ValueError) as exc:
            raise RecorderError(f"metadata {key!r}: not JSON-serializable: {exc}") from None
    return out


def decode_metadata(data: Mapping[str, str]) -> dict[str, Any]:
    """Inverse of :func:`encode_metadata` (values that are not JSON stay strings)."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def trial_metadata(
    subject: str,
    session: str,
    run: int,
    strategy: Any,
    protocol: Any,
    *,
    virtual_subject: Any = None,
    loop: Any = None,
    trial_id: int | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """The ``phri.trial`` metadata of a trial, in the keys the reader and exporter use.

    strategy: a ``data.config.StrategyConfig`` (its name and every parameter are stored) or a
    name; protocol: a ``ProtocolConfig`` or a name; virtual_subject: ``SubjectParams`` (with its
    seed) or None for a human; loop: ``LoopConfig``. Extra keys are stored as given.
    """
    strategy_name = getattr(strategy, "name", strategy)
    protocol_name = getattr(protocol, "name", protocol)
    md: dict[str, Any] = {
        "subject": validate_subject_id(subject),
        "session": validate_session_id(session),
        "run": int(run),
        "strategy": str(strategy_name),
        "strategy_config": strategy if isinstance(strategy, BaseModel) else None,
        "protocol": str(protocol_name),
        "protocol_config": protocol if isinstance(protocol, BaseModel) else None,
        "virtual_subject": virtual_subject,
        "seed": getattr(virtual_subject, "seed", None),
        "loop": loop,
        "trial_id": trial_id,
    }
    md.update(extra)
    return md


# --------------------------------------------------------------------------------------------
# File checks
# --------------------------------------------------------------------------------------------

FileState = Literal["finished", "unfinished", "empty", "not_mcap", "missing"]


def check_file(path: str | Path) -> FileState:
    """What a file is, from its first and last bytes only: ``finished`` (MCAP with a footer),
    ``unfinished`` (MCAP magic but no footer: the writer died), ``empty``, ``not_mcap`` or
    ``missing``."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size == 0:
            return "empty"
        with p.open("rb") as f:
            head = f.read(len(MCAP_MAGIC))
            if head != MCAP_MAGIC:
                return "not_mcap"
            if size < len(MCAP_MAGIC) + _FOOTER_TAIL:
                return "unfinished"
            f.seek(-_FOOTER_TAIL, io.SEEK_END)
            tail = f.read(_FOOTER_TAIL)
    except FileNotFoundError:
        return "missing"
    opcode, length = struct.unpack_from("<BQ", tail)
    if opcode == 0x02 and length == 20 and tail[-len(MCAP_MAGIC) :] == MCAP_MAGIC:
        return "finished"
    return "unfinished"


def file_in_use(path: str | Path) -> bool:
    """Whether a recorder (in any process) holds `path` open for writing."""
    if fcntl is None:
        return False
    try:
        with open(path, "rb") as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    except OSError:
        return False
    return False


def describe_state(path: str | Path, state: FileState) -> str:
    """A one-line explanation of a file state that is not ``finished``."""
    return {
        "finished": f"{path}: a finished MCAP file",
        "unfinished": f"{path}: MCAP file was never finished (no footer: the recording was "
        "interrupted); recover it with data.trialfiles.recovery.recover_file (the console does so "
        "on start)",
        "empty": f"{path}: file is empty (zero bytes), not a trial recording",
        "not_mcap": f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)",
        "missing": f"{path}: no such file",
    }[state]


# --------------------------------------------------------------------------------------------
# The recorder
# --------------------------------------------------------------------------------------------

_CLOSE = object()


@dataclass
class RecorderStats:
    """Counters of a recorder: messages queued, written, dropped (queue full), rejected (not
    serializable), per-topic counts, bytes on disk and the number of flush+fsync."""

    queued: int = 0
    written: int = 0
    dropped: int = 0
    rejected: int = 0
    syncs: int = 0
    bytes: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    error: str | None = None


class TrialRecorder:
    """Records one trial to one MCAP file without ever blocking the caller.

    ``write`` / ``write_frame`` / ``write_event`` / ``console_event`` may be called from any
    thread: they only put the message on a bounded queue (a full queue counts a drop, visible
    as a sequence gap on read). A dedicated writer thread owns the mcap ``Writer``: it registers
    channels lazily, serializes, writes zstd chunks, and flushes + fsyncs every
    ``flush_interval`` seconds and at :meth:`mark_phase`. :meth:`close` writes the summary and
    footer.

    The file is created exclusively (an existing file is never overwritten) and locked (flock)
    while open. A write error (disk full, I/O error) is kept in :attr:`error` and passed to
    ``on_error`` (called from the writer thread); the recorder then stops accepting messages and
    what was flushed before stays readable through :mod:`data.trialfiles.recovery`.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, Any],
        attachments: Sequence[tuple[str, str, bytes]] = (),
        *,
        queue_size: int = 20000,
        flush_interval: float = 0.5,
        chunk_size: int = 1 << 20,
        on_error: Callable[[BaseException], None] | None = None,
    ) -> None:
        if not 0 < flush_interval <= 1.0:
            raise RecorderError(f"flush_interval must be in (0, 1] s, got {flush_interval}")
        if queue_size < 1:
            raise RecorderError(f"queue_size must be >= 1, got {queue_size}")
        self.path = Path(path)
        for key, check in (("subject", validate_subject_id), ("session", validate_session_id)):
            if key in metadata:
                try:
                    check(metadata[key])
                except ValueError as exc:
                    raise RecorderError(f"metadata {key!r}: {exc}") from None
        self._metadata = encode_metadata(metadata)
        self._attachments = []
        for i, att in enumerate(attachments):
            try:
                name, media_type, data = att
            except (TypeError, ValueError):
                raise RecorderError(
                    f"attachment {i}: expected (name, media_type, bytes), got {att!r:.60}"
                ) from None
            if not isinstance(name, str) or not isinstance(media_type, str):
                raise RecorderError(f"attachment {i}: name and media type must be strings")
            if not isinstance(data, bytes | bytearray | memoryview):
                raise RecorderError(f"attachment {name!r}: data must be bytes")
            self._attachments.append((name, media_type, bytes(data)))
        self._flush_interval = flush_interval
        self._chunk_size = chunk_size
        self._on_error = on_error
        try:
            self._file: IO[bytes] = open(self.path, "xb")  # noqa: SIM115 - owned by the thread
        except FileExistsError:
            raise RecorderError(f"{self.path}: file exists; a run is never overwritten") from None
        except OSError as exc:
            raise RecorderError(f"{self.path}: cannot create: {exc.strerror or exc}") from None
        if fcntl is not None:
            fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self._specs: dict[str, ChannelSpec] = {}
        self._topic_models: dict[str, type] = {}
        self._seq: dict[str, itertools.count[int]] = {}
        self._spec_lock = threading.Lock()
        self._count_lock = threading.Lock()
        self._stats = RecorderStats()
        self._error: BaseException | None = None
        self._accepting = True
        self._closed = False
        self._started_ns = time.time_ns()
        try:
            self._open_writer()
        except BaseException as exc:
            self._release()
            with contextlib.suppress(OSError):
                self.path.unlink()
            raise RecorderError(f"{self.path}: cannot start the recording: {exc}") from exc
        self._thread = threading.Thread(
            target=self._run, name=f"recorder:{self.path.name}", daemon=True
        )
        self._thread.start()

    # ------------------------------------------------------------ caller side

    @property
    def error(self) -> BaseException | None:
        """The write error that stopped the recorder, or None."""
        return self._error

    @property
    def accepting(self) -> bool:
        """Whether messages are still accepted (not closed, no error)."""
        return self._accepting

    def register_channel(
        self, topic: str, schema_name: str, schema: Mapping[str, Any] | bytes
    ) -> None:
        """Declare the JSON schema of a topic whose messages will be given as dict/bytes/str.
        (Pydantic records need no declaration: their class gives the schema.)"""
        data = schema if isinstance(schema, bytes) else json.dumps(schema).encode()
        self._declare(topic, ChannelSpec(schema_name, data), dict)

    def _declare(self, topic: str, spec: ChannelSpec, model: type) -> None:
        with self._spec_lock:
            old = self._specs.get(topic)
            if old is not None and old.schema_name != spec.schema_name:
                raise ValueError(
                    f"topic {topic!r} already carries {old.schema_name}, not {spec.schema_name}"
                )
            self._specs[topic] = spec
            self._topic_models[topic] = model

    def _put(self, item: tuple[Any, ...]) -> bool:
        if not self._accepting:
            return False
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._count_lock:
                self._stats.dropped += 1
            return False
        return True

    @staticmethod
    def _check_time(log_time_ns: int) -> int:
        if not isinstance(log_time_ns, int) or log_time_ns < _MIN_UNIX_NS:
            raise ValueError(
                f"log_time_ns must be Unix epoch nanoseconds (one epoch for the whole file), "
                f"got {log_time_ns!r}"
            )
        return log_time_ns

    def write(
        self,
        topic: str,
        message: BaseModel | Mapping[str, Any] | bytes | str,
        log_time_ns: int | None = None,
        *,
        sequence: int | None = None,
    ) -> bool:
        """Queue one message; returns False if it was not accepted (queue full: counted as a
        drop; or the recorder is closed or failed). Never blocks.

        message: a pydantic record (its class gives the schema) or JSON as dict/bytes/str on a
        topic declared with :meth:`register_channel`. log_time_ns: Unix ns; default the
        record's ``t_ns`` or now. sequence: default the record's ``seq`` or a per-topic counter.
        Do not mutate a message after handing it over (it is serialized later, in the writer
        thread).
        """
        if isinstance(message, BaseModel):
            model = type(message)
            if self._topic_models.get(topic) is not model:
                self._declare(topic, spec_for_model(model), model)
            if log_time_ns is None:
                log_time_ns = getattr(message, "t_ns", None) or time.time_ns()
            if sequence is None:
                sequence = getattr(message, "seq", None)
        else:
            if topic not in self._specs:
                raise ValueError(
                    f"topic {topic!r} has no schema: write a pydantic record or call "
                    "register_channel first"
                )
            if log_time_ns is None:
                log_time_ns = time.time_ns()
        self._check_time(log_time_ns)
        if sequence is None:
            sequence = self._next_seq(topic)
        return self._put(("msg", topic, message, log_time_ns, sequence))

    def _next_seq(self, topic: str) -> int:
        """The recorder's own per-topic counter (next() on itertools.count is atomic)."""
        counter = self._seq.get(topic)
        if counter is None:
            counter = self._seq.setdefault(topic, itertools.count())
        return next(counter)

    def write_frame(self, frame: StateFrame, log_time_ns: int | None = None) -> bool:
        """Queue one StateFrame; the writer splits it into the per-tick channels and /tf, all
        with the frame's seq and log time (default its t_ns). False if not accepted."""
        t = self._check_time(frame.t_ns if log_time_ns is None else log_time_ns)
        return self._put(("frame", frame, t))

    def write_event(self, event: PhaseEvent | TrialEvent | SafetyEvent) -> bool:
        """Queue a controller event on its channel (:data:`EVENT_TOPICS`)."""
        topic = EVENT_TOPICS.get(type(event))
        if topic is None:
            raise TypeError(f"not a controller event: {type(event).__name__}")
        return self.write(topic, event)

    def console_event(
        self,
        kind: ConsoleEventKind,
        name: str,
        t: float | None = None,
        log_time_ns: int | None = None,
        **data: Any,
    ) -> bool:
        """Queue a console event on /console/events: a phase shown, a prompt, a command sent,
        a questionnaire submitted (data: free JSON details)."""
        now = log_time_ns or time.time_ns()
        seq = self._next_seq(TOPIC_CONSOLE)
        ev = ConsoleEvent(t_ns=now, seq=seq, kind=kind, name=name, t=t, data=data)
        return self.write(TOPIC_CONSOLE, ev, now, sequence=seq)

    def mark_phase(
        self, phase: str, t: float | None = None, log_time_ns: int | None = None, **data: Any
    ) -> bool:
        """Record a phase change of the trial (console event kind 'phase', log time default
        now) and make the writer flush and fsync right after it."""
        ok = self.console_event("phase", phase, t, log_time_ns, **data)
        self._put(("sync",))
        return ok

    def stats(self) -> RecorderStats:
        """A snapshot of the counters."""
        with self._count_lock:
            s = RecorderStats(**{**self._stats.__dict__, "per_topic": dict(self._stats.per_topic)})
        s.queued = self._queue.qsize()
        s.error = None if self._error is None else repr(self._error)
        return s

    def close(
        self,
        outcome: Outcome | None = None,
        note: str = "",
        timeout: float = 30.0,
    ) -> RecorderStats:
        """Write everything queued, then (with `outcome`: ``complete``, ``aborted`` or
        ``interrupted``) a ``phri.outcome`` metadata record saying how the trial ended, with
        `note`, then the summary and footer; fsync; release the file. `timeout` [s] bounds the
        wait for the writer thread. Idempotent. After a write error, closes without a footer
        (the file stays recoverable). An unknown outcome raises ValueError and leaves the
        recorder open.
        """
        if not self._closed:
            record = None if outcome is None else outcome_metadata(outcome, note)
            self._closed = True
            self._accepting = False
            if self._thread.is_alive():
                try:
                    if record is not None:
                        self._queue.put(("outcome", record), timeout=timeout)
                    self._queue.put(_CLOSE, timeout=timeout)
                except queue.Full:
                    log.error("%s: recorder queue stuck; closing without footer", self.path)
                self._thread.join(timeout)
            if self._thread.is_alive():
                log.error("%s: writer thread did not finish within %.0f s", self.path, timeout)
        return self.stats()

    def __enter__(self) -> TrialRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------ writer thread

    def _run(self) -> None:
        next_sync = time.monotonic() + self._flush_interval
        get = self._queue.get
        while True:
            try:
                item = get(timeout=max(0.0, next_sync - time.monotonic()))
            except queue.Empty:
                item = None
            try:
                if item is _CLOSE:
                    self._finish()
                    return
                if item is not None:
                    if item[0] == "sync":
                        next_sync = 0.0
                    elif item[0] == "outcome":
                        # The last chunk first: the outcome closes the data.
                        self._writer.flush()  # type: ignore[no-untyped-call]  # mcap leaves Writer.flush unannotated
                        self._writer.add_metadata(OUTCOME_RECORD, item[1])
                    else:
                        self._handle(item)
                if time.monotonic() >= next_sync:
                    self._sync()
                    next_sync = time.monotonic() + self._flush_interval
            except BaseException as exc:  # noqa: BLE001
                self._fail(exc)
                return

    def _open_writer(self) -> None:
        """Header, metadata and attachments, flushed and fsynced before the thread starts (so
        the file is a recoverable MCAP file from the first moment, and errors surface here)."""
        self._writer = Writer(
            self._file, chunk_size=self._chunk_size, compression=CompressionType.ZSTD
        )
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[tuple[str, bytes], int] = {}
        self._writer.start(profile="", library=f"phri-console/{_version()}")
        self._writer.add_metadata("phri.trial", self._metadata)
        self._writer.add_metadata("phri.software", software_versions())
        self._writer.add_metadata(
            "phri.recording",
            {
                "format_version": str(FORMAT_VERSION),
                "epoch": "unix_ns",
                "started_ns": str(self._started_ns),
                "flush_interval_s": str(self._flush_interval),
            },
        )
        for name, media_type, data in self._attachments:
            self._writer.add_attachment(self._started_ns, self._started_ns, name, media_type, data)
        self._sync()

    def _channel(self, topic: str, spec: ChannelSpec) -> int:
        cid = self._channel_ids.get(topic)
        if cid is None:
            key = (spec.schema_name, spec.schema)
            sid = self._schema_ids.get(key)
            if sid is None:
                sid = self._writer.register_schema(
                    spec.schema_name, spec.schema_encoding, spec.schema
                )
                self._schema_ids[key] = sid
            cid = self._writer.register_channel(topic, spec.message_encoding, sid)
            self._channel_ids[topic] = cid
        return cid

    def _add(self, topic: str, spec: ChannelSpec, data: bytes, t: int, seq: int) -> None:
        self._writer.add_message(self._channel(topic, spec), t, data, t, seq)
        with self._count_lock:
            self._stats.written += 1
            self._stats.per_topic[topic] = self._stats.per_topic.get(topic, 0) + 1

    def _handle(self, item: tuple[Any, ...]) -> None:
        if item[0] == "frame":
            _, frame, t = item
            try:
                encoded = _split_frame(frame)
            except (TypeError, ValueError) as exc:
                self._reject(f"frame seq {getattr(frame, 'seq', '?')}: {exc}")
                return
            for topic, spec, data in encoded:
                self._add(topic, spec, data, t, frame.seq)
            return
        _, topic, message, t, seq = item
        spec = self._specs[topic]
        try:
            if isinstance(message, BaseModel):
                data = message.model_dump_json().encode()
            elif isinstance(message, bytes | bytearray | memoryview):
                data = bytes(message)
                json.loads(data)
            elif isinstance(message, str):
                json.loads(message)
                data = message.encode()
            else:
                data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        except (TypeError, ValueError, RecursionError) as exc:  # one bad message: skip it
            self._reject(f"{topic}: message not JSON-serializable: {exc}")
            return
        self._add(topic, spec, data, t, seq)

    def _reject(self, why: str) -> None:
        with self._count_lock:
            self._stats.rejected += 1
        log.warning("%s: %s", self.path, why)

    def _sync(self) -> None:
        self._writer.flush()  # type: ignore[no-untyped-call]  # mcap leaves Writer.flush unannotated
        os.fsync(self._file.fileno())
        with self._count_lock:
            self._stats.syncs += 1
            self._stats.bytes = self._file.tell()

    def _finish(self) -> None:
        self._writer.finish()  # type: ignore[no-untyped-call]  # mcap leaves Writer.finish unannotated
        self._file.flush()
        os.fsync(self._file.fileno())
        with self._count_lock:
            self._stats.bytes = self._file.tell()
        self._release()

    def _release(self) -> None:
        try:
            if fcntl is not None:
                fcntl.flock(self._file.fileno(), fcntl.LOCK_UN)
        except (OSError, ValueError):
            pass
        try:
            self._file.close()
        except OSError:
            pass

    def _fail(self, exc: BaseException) -> None:
        self._error = exc
        self._accepting = False
        log.error("%s: recording stopped: %r", self.path, exc)
        # Drop what is queued; the file keeps what was flushed before (unfinished: recoverable).
        try:
            while True:
                self._queue.get_nowait()
        except queue.Empty:
            pass
        try:
            # A failed close may raise the same disk error again; the data on disk stays valid.
            self._file.close()
        except OSError:
            pass
        self._release()
        if self._on_error is not None:
            try:
                self._on_error(exc)
            except Exception:  # noqa: BLE001 - a faulty callback must not hide the error
                log.exception("recorder on_error callback failed")


def _version() -> str:
    try:
        return importlib.metadata.version("phri-console")
    except importlib.metadata.PackageNotFoundError:
        return "0"


def _tf(
    parent: str, child: str, t_ns: int, p: Sequence[float], quat: Sequence[float] | None
) -> dict[str, object]:
    w, x, y, z = quat if quat is not None else (1.0, 0.0, 0.0, 0.0)
    return {
        "timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": p[0], "y": p[1], "z": p[2]},
        "rotation": {"x": x, "y": y, "z": z, "w": w},
    }


def _split_frame(frame: StateFrame) -> list[tuple[str, ChannelSpec, bytes]]:
    """The messages of one frame: header, one per part, and the /tf transforms."""
    header = FrameHeader(
        t_ns=frame.t_ns,
        seq=frame.seq,
        t=frame.t,
        cycle=frame.cycle,
        phase=frame.phase,
        trial_state=frame.trial_state,
        holding=frame.holding,
    )
    out = [(TOPIC_FRAME, spec_for_model(FrameHeader), header.model_dump_json().encode())]
    for name, model in FRAME_PARTS.items():
        part = getattr(frame, name)
        if part is not None:
            out.append((PART_TOPICS[name], spec_for_model(model), part.model_dump_json().encode()))
    base = TF_FRAMES["base"]
    tf = {
        "transforms": [
            _tf(base, TF_FRAMES["ee"], frame.t_ns, frame.ee.p, frame.ee.quat),
            _tf(base, TF_FRAMES["reference"], frame.t_ns, frame.poses.p_r, frame.poses.quat_r),
            _tf(base, TF_FRAMES["desired"], frame.t_ns, frame.poses.p_d, frame.poses.quat_d),
        ]
    }
    out.append((TOPIC_TF, TF_SPEC, json.dumps(tf, separators=(",", ":"), allow_nan=False).encode()))
    return out


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MessageRecord:
    """One message as read: times [Unix ns], MCAP sequence number and the decoded JSON."""

    log_time: int
    publish_time: int
    sequence: int
    data: dict[str, Any]


@dataclass
class ChannelData:
    """One channel: its schema (name and parsed JSON schema) and its messages in file order."""

    topic: str
    schema_name: str
    schema: dict[str, Any]
    messages: list[MessageRecord] = field(default_factory=list)


@dataclass(frozen=True)
class SequenceStats:
    """Sequence accounting of one channel: ``gaps`` missing sequence numbers in
    ``gap_events`` jumps, ``out_of_order`` and ``duplicates`` numbers not increasing."""

    count: int
    first: int | None
    last: int | None
    gaps: int
    gap_events: int
    out_of_order: int
    duplicates: int


def sequence_stats(seqs: Sequence[int]) -> SequenceStats:
    """Gap statistics of one channel's sequence numbers, in file order."""
    if not seqs:
        return SequenceStats(0, None, None, 0, 0, 0, 0)
    s = np.asarray(seqs, dtype=np.int64)
    d = np.diff(s)
    return SequenceStats(
        count=len(s),
        first=int(s[0]),
        last=int(s[-1]),
        gaps=int((d[d > 1] - 1).sum()),
        gap_events=int((d > 1).sum()),
        out_of_order=int((d < 0).sum()),
        duplicates=int((d == 0).sum()),
    )


@dataclass
class TrialData:
    """A trial file read back.

    metadata: every metadata record by name, values JSON-decoded (``trial`` is ``phri.trial``).
    attachments: name -> (media type, bytes). channels: topic -> :class:`ChannelData` in file
    order. timeseries: one row per frame (columns of data/timeseries.py + t_ns, seq,
    trial_state), rebuilt through ``data.wire.messages`` (``StateFrame`` then ``to_row``).
    events: every event channel, one row per event (see :func:`events_frame`).
    sequences: per-topic :class:`SequenceStats`. incomplete_frames: frame seqs that lacked a part.
    """

    path: str
    metadata: dict[str, dict[str, Any]]
    attachments: dict[str, tuple[str, bytes]]
    channels: dict[str, ChannelData]
    timeseries: pd.DataFrame
    events: pd.DataFrame
    sequences: dict[str, SequenceStats]
    incomplete_frames: int
    message_count: int
    validated: bool

    @property
    def trial(self) -> dict[str, Any]:
        """The ``phri.trial`` metadata (subject, session, run, strategy, protocol, ...)."""
        return self.metadata.get("phri.trial", {})

    @property
    def outcome(self) -> str:
        """How the trial ended: ``complete``, ``aborted`` or ``interrupted`` as its
        ``phri.outcome`` record says (written at close, or at recovery from the ledger);
        without one, ``interrupted`` for a recovered file and ``unknown`` otherwise."""
        status = self.metadata.get(OUTCOME_RECORD, {}).get("status")
        if status:
            return str(status)
        return "interrupted" if "phri.recovery" in self.metadata else "unknown"

    @property
    def gaps(self) -> int:
        """Missing sequence numbers over all frame channels (the /frame channel's count)."""
        st = self.sequences.get(TOPIC_FRAME)
        return st.gaps if st else 0

    def frames(self) -> list[StateFrame]:
        """The StateFrames of the trial, rebuilt from the per-part channels."""
        return list(_iter_frames(self.channels)[0])


def read_trial(
    source: str | Path | bytes | IO[bytes], *, validate: bool = False, name: str | None = None
) -> TrialData:
    """Read a finished trial MCAP file: metadata, attachments, messages, time series, events.

    source: a path, the file's bytes, or a binary stream (e.g. a member of an export zip).
    validate: check every message against the JSON schema stored in the file (needs the
    ``jsonschema`` package). Raises :class:`TrialFileError` naming the file for an empty,
    non-MCAP, unfinished or corrupt file, or a message that does not match its schema.
    """
    label = name or (str(source) if isinstance(source, str | Path) else "<stream>")
    stream: IO[bytes]
    if isinstance(source, str | Path):
        state = check_file(source)
        if state != "finished":
            raise TrialFileError(describe_state(source, state))
        stream = open(source, "rb")  # noqa: SIM115 - closed below
    elif isinstance(source, bytes | bytearray):
        stream = io.BytesIO(source)
    else:
        stream = source
    try:
        return _read(stream, label, validate)
    finally:
        if isinstance(source, str | Path):
            stream.close()


def read_console_events(path: str | Path) -> list[ConsoleEvent]:
    """The console events (/console/events) of a finished trial file, in log-time order.

    Reads through the file's index, so only the chunks holding console events are decompressed
    (cheap next to :func:`read_trial`). Raises :class:`TrialFileError` naming the file for a
    missing, empty, non-MCAP, unfinished or corrupt file, or an event that is not a
    :class:`ConsoleEvent`.
    """
    state = check_file(path)
    if state != "finished":
        raise TrialFileError(describe_state(path, state))
    out: list[ConsoleEvent] = []
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            for _, _, msg in reader.iter_messages(topics=[TOPIC_CONSOLE], log_time_order=True):
                out.append(ConsoleEvent.model_validate_json(msg.data))
    except ValidationError as exc:
        raise TrialFileError(f"{path}: {TOPIC_CONSOLE}: not a console event: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - zstd, struct, CRC errors all mean corrupt
        raise TrialFileError(f"{path}: corrupt MCAP file: {type(exc).__name__}: {exc}") from None
    return out


def _read(stream: IO[bytes], label: str, validate: bool) -> TrialData:
    head = stream.read(len(MCAP_MAGIC))
    if not head:
        raise TrialFileError(describe_state(label, "empty"))
    if head != MCAP_MAGIC:
        raise TrialFileError(describe_state(label, "not_mcap"))
    stream.seek(0)
    schemas: dict[int, Schema] = {}
    chan_by_id: dict[int, Channel] = {}
    channels: dict[str, ChannelData] = {}
    metadata: dict[str, dict[str, Any]] = {}
    attachments: dict[str, tuple[str, bytes]] = {}
    statistics: Statistics | None = None
    footer = False
    count = 0
    try:
        for rec in StreamReader(stream, validate_crcs=True).records:
            if isinstance(rec, Message):
                ch = chan_by_id[rec.channel_id]
                channels[ch.topic].messages.append(
                    MessageRecord(
                        rec.log_time, rec.publish_time, rec.sequence, json.loads(rec.data)
                    )
                )
                count += 1
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                if rec.id in chan_by_id:
                    continue
                chan_by_id[rec.id] = rec
                sch = schemas.get(rec.schema_id)
                if rec.topic in channels:
                    raise TrialFileError(f"{label}: topic {rec.topic} registered twice")
                channels[rec.topic] = ChannelData(
                    rec.topic,
                    sch.name if sch else "",
                    json.loads(sch.data) if sch and sch.data else {},
                )
            elif isinstance(rec, Metadata):
                metadata[rec.name] = decode_metadata(rec.metadata)
            elif isinstance(rec, Attachment):
                attachments[rec.name] = (rec.media_type, bytes(rec.data))
            elif isinstance(rec, Statistics):
                statistics = rec
            elif isinstance(rec, Footer):
                footer = True
    except TrialFileError:
        raise
    except EndOfFile:
        raise TrialFileError(describe_state(label, "unfinished")) from None
    except Exception as exc:  # noqa: BLE001 - zstd, struct, CRC, JSON errors all mean corrupt
        raise TrialFileError(f"{label}: corrupt MCAP file: {type(exc).__name__}: {exc}") from None
    if not footer:
        raise TrialFileError(describe_state(label, "unfinished"))
    if statistics is not None and statistics.message_count != count:
        raise TrialFileError(
            f"{label}: the summary counts {statistics.message_count} messages but {count} were read"
        )
    if validate:
        _validate(channels, label)
    frames, incomplete = _iter_frames(channels)
    rows = [to_row(f, with_meta=True) for f in frames]
    ts = pd.DataFrame(rows, columns=[*COLUMN_NAMES, "t_ns", "seq", "trial_state"])
    t0 = _trial_zero_ns(ts, channels)
    return TrialData(
        path=label,
        metadata=metadata,
        attachments=attachments,
        channels=channels,
        timeseries=ts,
        events=events_frame(channels, t0, _end_ns(ts, channels)),
        sequences={
            t: sequence_stats([m.sequence for m in c.messages]) for t, c in channels.items()
        },
        incomplete_frames=incomplete,
        message_count=count,
        validated=validate,
    )


def _validate(channels: Mapping[str, ChannelData], label: str) -> None:
    try:
        import jsonschema
    except ImportError:  # pragma: no cover - declared dependency
        raise TrialFileError("validate=True needs the 'jsonschema' package") from None
    for topic, ch in channels.items():
        if not ch.schema:
            raise TrialFileError(f"{label}: channel {topic} has no JSON schema")
        cls = jsonschema.validators.validator_for(ch.schema)
        try:
            cls.check_schema(ch.schema)
        except jsonschema.SchemaError as exc:
            raise TrialFileError(
                f"{label}: channel {topic}: invalid schema: {exc.message}"
            ) from None
        validator = cls(ch.schema)
        for i, m in enumerate(ch.messages):
            err = jsonschema.exceptions.best_match(validator.iter_errors(m.data))
            if err is not None:
                where = "/".join(str(p) for p in err.absolute_path) or "(root)"
                raise TrialFileError(
                    f"{label}: {topic} message {i} (seq {m.sequence}) does not match its schema "
                    f"{ch.schema_name} at {where}: {err.message}"
                )


def _iter_frames(channels: Mapping[str, ChannelData]) -> tuple[list[StateFrame], int]:
    """Join /frame and the part channels by sequence number into StateFrames."""
    head = channels.get(TOPIC_FRAME)
    if head is None:
        return [], 0
    parts: dict[str, dict[int, dict[str, Any]]] = {}
    for name, topic in PART_TOPICS.items():
        ch = channels.get(topic)
        if ch is not None:
            parts[name] = {m.sequence: m.data for m in ch.messages}
    required = [n for n in FRAME_PARTS if n != "timing"]
    frames: list[StateFrame] = []
    incomplete = 0
    for m in head.messages:
        raw = dict(m.data)
        missing = False
        for name in FRAME_PARTS:
            d = parts.get(name, {}).get(m.sequence)
            if d is None and name in required:
                missing = True
                break
            raw[name] = d
        if missing:
            incomplete += 1
            continue
        try:
            frames.append(StateFrame.model_validate(raw))
        except ValidationError:
            incomplete += 1
    return frames, incomplete


def _trial_zero_ns(ts: pd.DataFrame, channels: Mapping[str, ChannelData]) -> int:
    """Unix ns of trial time 0: from the first frame (t_ns - t), else the first message."""
    if len(ts):
        return int(ts["t_ns"].iloc[0]) - int(round(float(ts["t"].iloc[0]) * 1e9))
    times = [c.messages[0].log_time for c in channels.values() if c.messages]
    return min(times) if times else 0


def _end_ns(ts: pd.DataFrame, channels: Mapping[str, ChannelData]) -> int:
    if len(ts):
        return int(ts["t_ns"].iloc[-1])
    times = [c.messages[-1].log_time for c in channels.values() if c.messages]
    return max(times) if times else 0


#: Columns of the events table (and of the exported ``*_events.tsv``).
EVENT_COLUMNS: list[tuple[str, str, str]] = [
    ("onset", "s", "time of the event since trial time 0"),
    (
        "duration",
        "s",
        "until the next event of the same trial_type for phase and trial events, else 0",
    ),
    (
        "trial_type",
        "",
        "phase (controller), trial (controller trial state), safety, or "
        "console_<kind> (phase, prompt, command, questionnaire, trial, note)",
    ),
    ("value", "", "the phase, the new trial state, the safety kind, or the console event name"),
    ("cycle", "", "cycle index of a phase event (-1 while settling), else n/a"),
    ("source", "", "the MCAP topic"),
    ("t_ns", "ns", "Unix epoch time of the event"),
    ("detail", "", "the other fields of the event as JSON"),
]


def events_frame(channels: Mapping[str, ChannelData], t0_ns: int, end_ns: int) -> pd.DataFrame:
    """All events of a trial as one table sorted by time (:data:`EVENT_COLUMNS`)."""
    topics = {
        EVENT_TOPICS[PhaseEvent]: ("phase", "phase"),
        EVENT_TOPICS[TrialEvent]: ("trial", "state"),
        EVENT_TOPICS[SafetyEvent]: ("safety", "kind"),
        TOPIC_CONSOLE: (None, "name"),
    }
    rows = []
    for topic, (ttype, value_key) in topics.items():
        ch = channels.get(topic)
        if ch is None:
            continue
        for m in ch.messages:
            d = m.data
            kind = ttype or f"console_{d.get('kind', 'note')}"
            skip = {"t_ns", "seq", "type", value_key} | ({"kind"} if ttype is None else set())
            rows.append(
                {
                    "onset": (m.log_time - t0_ns) / 1e9,
                    "trial_type": kind,
                    "value": d.get(value_key),
                    "cycle": d.get("cycle") if ttype == "phase" else None,
                    "source": topic,
                    "t_ns": m.log_time,
                    "detail": json.dumps(
                        {k: v for k, v in d.items() if k not in skip}, sort_keys=True
                    ),
                }
            )
    cols = [c[0] for c in EVENT_COLUMNS]
    if not rows:
        return pd.DataFrame(columns=cols)
    df = pd.DataFrame(rows).sort_values("t_ns", kind="stable").reset_index(drop=True)
    df["duration"] = 0.0
    for ttype in ("phase", "trial", "console_phase"):
        idx = df.index[df["trial_type"] == ttype]
        if len(idx):
            t = df.loc[idx, "t_ns"].to_numpy()
            nxt = np.append(t[1:], max(end_ns, t[-1]))
            df.loc[idx, "duration"] = (nxt - t) / 1e9
    df["cycle"] = df["cycle"].astype("Int64")
    return df[cols]
