"""Lab Streaming Layer streams in a trial file: their channels, metadata and how to read them.

Each LSL stream recorded with a trial (EMG, EEG, motion capture, ...) gets one channel::

    /lsl/<stream name>     phri.LslChunk      samples in chunks, with their LSL timestamps

and one metadata record ``lsl.<stream name>`` holding the stream's description (name, type,
channel count, nominal rate, format, source id, host and the full XML ``info``, where XDF's
channel labels and units live).

A chunk holds ``timestamps`` [s, the sending machine's LSL clock], ``samples`` (one row per
timestamp, one value per channel; a non-finite value is null) and the two offsets that put the
timestamps on the recording clock (Unix epoch, as every other log time of the file)::

    t_unix [s] = timestamp + time_correction + lsl_to_unix

``time_correction`` is LSL's estimate of the sender's clock offset to this machine's LSL clock
(``inlet.time_correction()``), ``lsl_to_unix`` the offset of this machine's LSL clock to Unix
time, measured when the chunk was written. A chunk's MCAP log time is its first sample's
Unix time. ``first_index`` counts samples since the stream was first read in this trial, so a
gap in it (a stream that vanished and came back) shows in the file.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

TOPIC_PREFIX = "/lsl/"
METADATA_PREFIX = "lsl."
SCHEMA_NAME = "phri.LslChunk"

#: JSON schema of one chunk message on /lsl/<stream name>.
CHUNK_SCHEMA: dict[str, Any] = {
    "title": SCHEMA_NAME,
    "description": "samples of one Lab Streaming Layer stream, in a chunk",
    "type": "object",
    "properties": {
        "stream": {"type": "string", "description": "the stream's name"},
        "first_index": {
            "type": "integer",
            "minimum": 0,
            "description": "index of the chunk's first sample since the stream was first read",
        },
        "timestamps": {
            "type": "array",
            "items": {"type": "number"},
            "description": "LSL timestamps of the samples [s, sender's LSL clock]",
        },
        "samples": {
            "type": "array",
            "items": {"type": "array", "items": {"type": ["number", "string", "null"]}},
            "description": "one row per timestamp, one value per channel",
        },
        "time_correction": {
            "type": "number",
            "description": "sender's LSL clock to this machine's LSL clock [s] (LSL's estimate)",
        },
        "lsl_to_unix": {
            "type": "number",
            "description": "this machine's LSL clock to Unix time [s]",
        },
        "decimation": {
            "type": "integer",
            "minimum": 1,
            "description": "1: every sample kept; k: one sample in k kept (rate bound)",
        },
    },
    "required": ["stream", "first_index", "timestamps", "samples", "time_correction"],
}

_UNSAFE = re.compile(r"[^A-Za-z0-9_.\-]+")


def stream_topic(name: str) -> str:
    """The channel topic of a stream: ``/lsl/<name>`` (characters other than letters, digits,
    ``_ . -`` become ``_``). ValueError for an empty name."""
    clean = _UNSAFE.sub("_", name.strip())
    if not clean.strip("_"):
        raise ValueError(f"an LSL stream name must hold a letter or digit, got {name!r}")
    return TOPIC_PREFIX + clean


def metadata_name(name: str) -> str:
    """The metadata record of a stream's description: ``lsl.<name>`` (as its topic)."""
    return METADATA_PREFIX + stream_topic(name)[len(TOPIC_PREFIX) :]


def finite_row(values: Any) -> list[Any]:
    """One sample as JSON values: non-finite floats become None, strings stay."""
    return [v if isinstance(v, str) or math.isfinite(v) else None for v in values]


@dataclass
class LslRecording:
    """One stream of a trial file: its description and its samples on the recording clock."""

    name: str
    description: dict[str, Any]
    #: [s] Unix time of each sample (timestamp + time_correction + lsl_to_unix).
    t_unix: np.ndarray
    #: [s] the samples' LSL timestamps as sent.
    timestamps: np.ndarray
    #: samples x channels (float, NaN where a value was null; str for a string stream).
    samples: np.ndarray
    #: index of each sample since the stream was first read in the trial.
    index: np.ndarray
    decimation: int = 1
    labels: list[str] = field(default_factory=list)
    units: list[str] = field(default_factory=list)

    @property
    def missing(self) -> int:
        """Samples missing from the index sequence (a stream that vanished, or a drop)."""
        if self.index.size < 2:
            return 0
        return int(self.index[-1] - self.index[0] + 1 - self.index.size)


def lsl_recordings(
    channels: Mapping[str, Any], metadata: Mapping[str, Mapping[str, Any]]
) -> dict[str, LslRecording]:
    """The LSL streams of a read trial file (``TrialData.channels`` and ``.metadata``), by
    stream name, samples in log-time order."""
    out: dict[str, LslRecording] = {}
    for topic, ch in channels.items():
        if not topic.startswith(TOPIC_PREFIX) or ch.schema_name != SCHEMA_NAME:
            continue
        msgs = sorted(ch.messages, key=lambda m: m.log_time)
        name = msgs[0].data["stream"] if msgs else topic[len(TOPIC_PREFIX) :]
        desc = dict(metadata.get(METADATA_PREFIX + topic[len(TOPIC_PREFIX) :], {}))
        ts: list[float] = []
        tu: list[float] = []
        idx: list[int] = []
        rows: list[list[Any]] = []
        decimation = 1
        for m in msgs:
            d = m.data
            offset = float(d["time_correction"]) + float(d.get("lsl_to_unix", 0.0))
            step = int(d.get("decimation", 1))
            decimation = max(decimation, step)
            for i, (t, row) in enumerate(zip(d["timestamps"], d["samples"], strict=True)):
                ts.append(float(t))
                tu.append(float(t) + offset)
                idx.append(int(d["first_index"]) + i * step)
                rows.append(row)
        width = int(desc.get("channel_count", len(rows[0]) if rows else 0))
        text = desc.get("channel_format") == "string"
        arr = np.array(
            [[(np.nan if not text else "") if v is None else v for v in r] for r in rows],
            dtype=object if text else float,
        ).reshape(-1, width)
        out[name] = LslRecording(
            name=name,
            description=desc,
            t_unix=np.array(tu),
            timestamps=np.array(ts),
            samples=arr,
            index=np.array(idx, dtype=np.int64),
            decimation=decimation,
            labels=list(desc.get("labels", [])),
            units=list(desc.get("units", [])),
        )
    return out
