"""Landmark CSVs: the long layout (one row per landmark) and the wide layout (one row per
frame), and the column and cell parsing they share with depth CSVs."""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Sequence

import numpy as np

from protocols.pnf.settings import PnfError
from protocols.pnf.tables import Table, looks_like_data, number_hint, split_table

from .landmark_recording import (
    LANDMARK_INDEX,
    LANDMARK_NAMES,
    N_LANDMARKS,
    Coords,
    LandmarkRecording,
    check_ids,
    check_times,
    landmark_label,
)

_T_S = {"t", "time", "timestamp", "time_s", "t_s", "timestamp_s", "seconds"}
_T_MS = {"t_ms", "time_ms", "timestamp_ms", "ms"}
_FIELDS = {"x": "x", "y": "y", "z": "z", "visibility": "v", "vis": "v", "v": "v", "depth": "d"}
_FIELDS_IGNORED = {"presence"}


def _expected(column: str) -> str:
    """What a landmark or depth CSV column holds, for messages."""
    if column in _T_MS:
        return "a time in milliseconds"
    if column in _T_S:
        return "a time in seconds"
    if column in ("frame", "frame_index"):
        return "a frame number"
    field = re.split(r"[_.]", column)[-1]
    if field in ("visibility", "vis", "v", "presence"):
        return "a visibility from 0 to 1"
    if field == "depth":
        return "a depth in metres"
    if field in ("x", "y", "z"):
        return f"the landmark's {field} coordinate"
    return "a number"


def cell_number(cell: str, line: int, column: str) -> float:
    """The finite number in ``cell`` (at ``line``, ``column``); errors say what was expected."""
    where = f"line {line}, column {column!r}"
    if cell == "":
        raise PnfError(f"{where}: empty value; expected {_expected(column)}")
    try:
        v = float(cell)
    except ValueError:
        raise PnfError(
            f"{where}: {cell[:20]!r} is not a number{number_hint(cell)}; expected "
            f"{_expected(column)}"
        ) from None
    if not math.isfinite(v):
        raise PnfError(f"{where}: value is {cell!r}; expected {_expected(column)}")
    return v


def time_column(header: list[str]) -> tuple[int | None, float]:
    """(index, factor to seconds) of the time column, or (None, 1)."""
    for i, h in enumerate(header):
        if h in _T_MS:
            return i, 1e-3
    for i, h in enumerate(header):
        if h in _T_S:
            return i, 1.0
    return None, 1.0


def landmark_id(cell: str, line: int) -> int:
    """A landmark index from ``cell``: a number or a MediaPipe Pose landmark name."""
    c = cell.strip().lower()
    if c in LANDMARK_INDEX:
        return LANDMARK_INDEX[c]
    try:
        v = float(c)
    except ValueError:
        raise PnfError(
            f"line {line}, column 'landmark': {cell!r} is neither a landmark index (0-32) nor a "
            "MediaPipe Pose landmark name"
        ) from None
    if not math.isfinite(v) or v != int(v) or v < 0:
        raise PnfError(f"line {line}, column 'landmark': {cell!r} is not a landmark index")
    return int(v)


def csv_header(table: Table, what: str) -> list[str]:
    """The lower-cased header of a landmark or depth CSV that has at least one data row."""
    if not table.rows:
        raise PnfError(f"no data: the file holds only comments or blank lines; {what}")
    first_line, first = table.rows[0]
    if looks_like_data(first):
        raise PnfError(
            f"line {first_line} holds numbers, not column names ({table.layout}); {what}"
        )
    if len(table.rows) < 2:
        raise PnfError(f"only a header (line {first_line}), no data rows; {what}")
    return [c.lower() for c in first]


def header_list(header: Sequence[str], table: Table) -> str:
    """The header's first columns and the table layout, for messages."""
    shown = ", ".join(header[:8]) + (f", ... ({len(header)} in all)" if len(header) > 8 else "")
    return f"the header (line {table.first_line}) has {shown}; {table.layout}"


def data_rows(table: Table, ncols: int) -> Iterator[tuple[int, list[str]]]:
    """The rows after the header, each checked to have the header's ``ncols`` cells."""
    for ln, cells in table.rows[1:]:
        if len(cells) != ncols:
            raise PnfError(
                f"wrong column count: line {ln} has {len(cells)} values, the header has {ncols}"
                + table.column_count_hint(len(cells), ncols, cells)
            )
        yield ln, cells


def _frame_time(
    cells: list[str],
    ln: int,
    header: list[str],
    t_col: int | None,
    t_factor: float,
    f_col: int | None,
    fps: float | None,
) -> float:
    """A row's time [s]: its time column, else its frame number over ``fps``."""
    if t_col is not None:
        return cell_number(cells[t_col], ln, header[t_col]) * t_factor
    assert f_col is not None and fps is not None  # checked with the header
    return cell_number(cells[f_col], ln, header[f_col]) / fps


def parse_csv(text: str, label: str, coords: Coords | None, fps: float | None) -> LandmarkRecording:
    """A landmark CSV's recording, long or wide layout as its header says."""
    table = split_table(text, label)
    header = csv_header(
        table,
        "a landmark CSV has a header line and one row per landmark (long layout) or per frame "
        "(wide layout)",
    )
    if any(h in ("landmark", "landmark_id", "landmark_index") for h in header):
        return _parse_csv_long(table, header, label, coords or "image", fps)
    return _parse_csv_wide(table, header, label, coords or "image", fps)


def _parse_csv_long(
    table: Table,
    header: list[str],
    label: str,
    coords: str,
    fps: float | None,
) -> LandmarkRecording:
    col = {h: i for i, h in enumerate(header)}
    lm_col = next(col[h] for h in ("landmark", "landmark_id", "landmark_index") if h in col)
    t_col, t_factor = time_column(header)
    f_col = col.get("frame", col.get("frame_index"))
    if t_col is None and f_col is None:
        raise PnfError(
            "no frame or timestamp column (frame, timestamp_ms or t); " + header_list(header, table)
        )
    if t_col is None and fps is None:
        raise PnfError("no timestamp column (timestamp_ms or t): give the frame rate (fps)")
    need = {"x": "x", "y": "y", "z": "z"}
    vis = next((h for h in ("visibility", "vis", "v") if h in col), None)
    missing = [h for h in need if h not in col] + ([] if vis else ["visibility"])
    if missing:
        raise PnfError(
            f"missing column(s) {', '.join(missing)}: a long landmark CSV has frame/timestamp_ms,"
            f" landmark, x, y, z, visibility; {header_list(header, table)}"
        )
    d_col = col.get("depth")

    frames: dict[str, dict] = {}
    for ln, cells in data_rows(table, len(header)):
        key = cells[f_col] if f_col is not None else cells[t_col]
        fr = frames.get(key)
        if fr is None:
            t = _frame_time(cells, ln, header, t_col, t_factor, f_col, fps)
            fr = frames[key] = {"t": t, "line": ln, "lm": {}}
        elif (
            t_col is not None and cell_number(cells[t_col], ln, header[t_col]) * t_factor != fr["t"]
        ):
            raise PnfError(f"line {ln}: frame {key} has two different timestamps")
        i = landmark_id(cells[lm_col], ln)
        if i in fr["lm"]:
            raise PnfError(
                f"line {ln}: landmark {landmark_label(i)} appears twice in frame {key} "
                f"(first on line {fr['lm'][i][0]})"
            )
        vals = [cell_number(cells[col[a]], ln, a) for a in ("x", "y", "z")]
        vals.append(cell_number(cells[col[vis]], ln, vis))
        vals.append(
            cell_number(cells[d_col], ln, "depth") if d_col is not None and cells[d_col] else np.nan
        )
        fr["lm"][i] = (ln, vals)

    keys = list(frames)
    labels = [f"frame {k} (line {frames[k]['line']})" for k in keys]
    check_ids([(lab, set(frames[k]["lm"])) for lab, k in zip(labels, keys, strict=True)])
    t = np.array([frames[k]["t"] for k in keys])
    check_times(t, labels)
    F = len(keys)
    arr = np.empty((F, N_LANDMARKS, 5))
    for f, k in enumerate(keys):
        for i, (_, vals) in frames[k]["lm"].items():
            arr[f, i] = vals
    depth = arr[:, :, 4] if d_col is not None else None
    return LandmarkRecording(
        source=label,
        sha256="",
        t=t,
        xyz=arr[:, :, :3].copy(),
        visibility=arr[:, :, 3].copy(),
        detected=np.ones(F, dtype=bool),
        coords=coords,
        depth=None if depth is None else depth.copy(),
        layout="csv-long",
    )


_WIDE_PATTERNS = (
    re.compile(r"^(?P<name>[a-z_]+?)[_.](?P<field>x|y|z|visibility|vis|v|depth|presence)$"),
    re.compile(r"^(?P<field>x|y|z|visibility|vis|v|depth|presence)[_.]?(?P<idx>\d+)$"),
    re.compile(
        r"^(?:lm|landmark)[_.]?(?P<idx>\d+)[_.](?P<field>x|y|z|visibility|vis|v|depth|presence)$"
    ),
)


def _wide_column(h: str) -> tuple[int, str] | None:
    for pat in _WIDE_PATTERNS:
        m = pat.match(h)
        if not m:
            continue
        fld = m.group("field")
        if "idx" in m.groupdict() and m.group("idx") is not None:
            return int(m.group("idx")), fld
        name = m.group("name")
        if name in LANDMARK_INDEX:
            return LANDMARK_INDEX[name], fld
    return None


def _parse_csv_wide(
    table: Table,
    header: list[str],
    label: str,
    coords: str,
    fps: float | None,
) -> LandmarkRecording:
    t_col, t_factor = time_column(header)
    f_col = next((i for i, h in enumerate(header) if h in ("frame", "frame_index")), None)
    cols: dict[int, dict[str, int]] = {}
    for j, h in enumerate(header):
        m = _wide_column(h)
        if m is None or m[1] in _FIELDS_IGNORED:
            continue
        cols.setdefault(m[0], {})[_FIELDS[m[1]]] = j
    if not cols:
        raise PnfError(
            "no landmark columns found: a landmark CSV is either long (frame, timestamp_ms, "
            "landmark, x, y, z, visibility) or wide (timestamp_ms, nose_x, nose_y, nose_z, "
            f"nose_visibility, ...); {header_list(header, table)}"
        )
    if t_col is None and (f_col is None or fps is None):
        raise PnfError(
            "no timestamp column (timestamp_ms or t)"
            + ("" if f_col is None else ": give the frame rate (fps)")
            + f"; {header_list(header, table)}"
        )
    check_ids([("the header", set(cols))])
    for i in range(N_LANDMARKS):
        lack = [f for f in ("x", "y", "z", "v") if f not in cols[i]]
        if lack:
            names = {"x": "x", "y": "y", "z": "z", "v": "visibility"}
            raise PnfError(
                f"missing landmarks: no {', '.join(names[f] for f in lack)} column for "
                f"{landmark_label(i)} (expected a column named {LANDMARK_NAMES[i]}_"
                f"{names[lack[0]]}); {header_list(header, table)}"
            )
    has_depth = any("d" in c for c in cols.values())
    F = len(table.rows) - 1
    xyz = np.full((F, N_LANDMARKS, 3), np.nan)
    vis = np.zeros((F, N_LANDMARKS))
    depth = np.full((F, N_LANDMARKS), np.nan) if has_depth else None
    det = np.zeros(F, dtype=bool)
    t = np.empty(F)
    labels = []
    all_lm = [j for c in cols.values() for f, j in c.items() if f != "d"]
    for f, (ln, cells) in enumerate(data_rows(table, len(header))):
        labels.append(f"line {ln}")
        t[f] = _frame_time(cells, ln, header, t_col, t_factor, f_col, fps)
        if all(cells[j] == "" for j in all_lm):
            continue  # no pose detected in this frame
        det[f] = True
        for i, c in cols.items():
            xyz[f, i] = [cell_number(cells[c[a]], ln, header[c[a]]) for a in ("x", "y", "z")]
            vis[f, i] = cell_number(cells[c["v"]], ln, header[c["v"]])
            if depth is not None and "d" in c and cells[c["d"]] != "":
                depth[f, i] = cell_number(cells[c["d"]], ln, header[c["d"]])
    check_times(t, labels)
    return LandmarkRecording(
        source=label,
        sha256="",
        t=t,
        xyz=xyz,
        visibility=vis,
        detected=det,
        coords=coords,
        depth=depth,
        layout="csv-wide",
    )
