"""The LSL streams of a trial in the export, as BIDS physiological recordings.

Each stream recorded with the trial (:mod:`data.trialfiles.lsl_channels`) becomes, next to the
trial's ``*_beh.tsv``::

    <stem>_recording-<label>_physio.tsv.gz   no header (BIDS); columns as the sidecar lists
    <stem>_recording-<label>_physio.json     SamplingFrequency, StartTime, Columns, and per
                                             column its description and units; the stream's
                                             LSL description

``label`` is the stream's name with everything but letters and digits left out. The first
column, ``time``, is each sample's time [s] on the trial clock (the ``t`` of ``*_beh.tsv``:
its Unix time from the LSL timestamp and clock offsets, minus the trial's time zero); then one
column per channel, named by the stream's channel labels (``ch<i>`` without them).
``StartTime`` is the first sample's time on that clock, as BIDS asks.
"""

from __future__ import annotations

import gzip
import re
from typing import Any

import pandas as pd

from data.trialfiles.lsl_channels import LslRecording, lsl_recordings
from data.trialfiles.reader import TrialData

from .tlx_table import NA


def trial_zero_s(td: TrialData) -> float:
    """[s, Unix] the trial's time zero (its first frame's t_ns minus its t)."""
    ts = td.timeseries
    if len(ts):
        return float(ts["t_ns"].iloc[0]) / 1e9 - float(ts["t"].iloc[0])
    times = [c.messages[0].log_time for c in td.channels.values() if c.messages]
    return min(times) / 1e9 if times else 0.0


def recording_label(name: str) -> str:
    """A BIDS label for a stream name (letters and digits only; ValueError if none)."""
    label = re.sub(r"[^A-Za-z0-9]", "", name)
    if not label:
        raise ValueError(f"LSL stream {name!r}: no letter or digit to name its recording by")
    return label


def _columns(rec: LslRecording) -> list[str]:
    n = rec.samples.shape[1]
    labels = [lab.strip() for lab in rec.labels] if len(rec.labels) == n else []
    names = labels if labels and all(labels) and len(set(labels)) == n else []
    return ["time", *(names or [f"ch{i}" for i in range(1, n + 1)])]


def physio_files(td: TrialData) -> list[tuple[str, bytes, dict[str, Any]]]:
    """(suffix, gzipped TSV, sidecar) per LSL stream of the trial; the suffix is
    ``_recording-<label>_physio`` (add ``.tsv.gz`` / ``.json``)."""
    zero = trial_zero_s(td)
    out = []
    for name, rec in sorted(lsl_recordings(td.channels, td.metadata).items()):
        cols = _columns(rec)
        table = pd.DataFrame(rec.samples, columns=cols[1:])
        table.insert(0, "time", rec.t_unix - zero)
        body = table.to_csv(
            sep="\t", index=False, header=False, na_rep=NA, lineterminator="\n"
        ).encode()
        units = rec.units if len(rec.units) == len(cols) - 1 else [""] * (len(cols) - 1)
        desc = rec.description
        rate = float(desc.get("nominal_srate", 0.0)) / max(rec.decimation, 1)
        sidecar: dict[str, Any] = {
            "SamplingFrequency": rate if rate > 0 else NA,
            "StartTime": float(table["time"].iloc[0]) if len(table) else 0.0,
            "Columns": cols,
            "time": {
                "Description": "sample time on the trial clock (t of *_beh.tsv), from the "
                "LSL timestamp and LSL's clock offset",
                "Units": "s",
            },
            **{
                c: {"Description": f"channel {i} of LSL stream {name}", "Units": u or NA}
                for i, (c, u) in enumerate(zip(cols[1:], units, strict=True), 1)
            },
            "RecordingName": name,
            "LSLStream": {k: v for k, v in desc.items() if k != "xml"},
            "LSLStreamXML": desc.get("xml", ""),
            "Decimation": rec.decimation,
            "MissingSamples": rec.missing,
        }
        out.append(
            (f"_recording-{recording_label(name)}_physio", gzip.compress(body, mtime=0), sidecar)
        )
    return out
