"""Depth CSVs: per-landmark depths [m] along the optical axis, attached to a landmark
recording."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from protocols.pnf.settings import PnfError
from protocols.pnf.tables import read_source, split_table

from .landmark_csv import cell_number, csv_header, data_rows, header_list, landmark_id, time_column
from .landmark_recording import N_LANDMARKS, LandmarkRecording, replace_recording


def load_depth_file(source: str | Path | bytes, rec: LandmarkRecording) -> LandmarkRecording:
    """Attach depths [m] from a depth CSV (``frame``/``timestamp_ms``/``t``, ``landmark``,
    ``depth``) to ``rec``; frames are matched by time (within 1 ms) or frame number."""
    text, fname, _ = read_source(source)
    expected = "a depth file has the columns frame or timestamp_ms (or t), landmark, depth"
    if not text.strip():
        raise PnfError(f"{fname}: the file is empty; {expected}")
    table = split_table(text, fname)
    try:
        header = csv_header(table, expected)
    except PnfError as exc:
        raise PnfError(f"{fname}: {exc}") from None
    col = {h: i for i, h in enumerate(header)}
    lm_col = next((col[h] for h in ("landmark", "landmark_id", "landmark_index") if h in col), None)
    t_col, factor = time_column(header)
    if lm_col is None or "depth" not in col or (t_col is None and "frame" not in col):
        raise PnfError(f"{fname}: {expected}; {header_list(header, table)}")
    depth = np.full((rec.n_frames, N_LANDMARKS), np.nan)
    try:
        for ln, cells in data_rows(table, len(header)):
            i = landmark_id(cells[lm_col], ln)
            if i >= N_LANDMARKS:
                raise PnfError(f"line {ln}: landmark {i} out of range 0-32")
            d = cell_number(cells[col["depth"]], ln, "depth") if cells[col["depth"]] else math.nan
            if t_col is not None:
                tv = cell_number(cells[t_col], ln, header[t_col]) * factor
                f = int(np.argmin(np.abs(rec.t - tv)))
                if abs(rec.t[f] - tv) > 1e-3:
                    continue  # a frame the landmark file does not have (no pose detected)
            else:
                f = int(cell_number(cells[col["frame"]], ln, "frame"))
                if not 0 <= f < rec.n_frames:
                    continue
            depth[f, i] = d
    except PnfError as exc:
        raise PnfError(f"{fname}: {exc}") from None
    return replace_recording(rec, depth=depth)
