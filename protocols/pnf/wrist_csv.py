"""Wrist positions from a CSV file (camera frame; m, cm or mm); errors name line and column."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .settings import (
    MIN_RAW_POINTS,
    TIME_MS_NAMES,
    TIME_NAMES,
    UNIT_NAMES,
    UNIT_SCALE,
    PnfError,
    Units,
)
from .tables import (
    Table,
    axis_of,
    is_number,
    looks_like_data,
    number_hint,
    read_source,
    split_table,
)

# Wrist CSV
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class WristCsv:
    """Wrist positions read from a CSV file, converted to metres (camera frame)."""

    points: np.ndarray  #: (n, 3) [m]
    time: np.ndarray | None  #: (n,) [s] when the file has a time column
    lines: np.ndarray  #: (n,) 1-based line number of each sample in the file
    columns: tuple[str, ...]  #: names of the columns used (t?, x, y, z)
    units: str
    source: str  #: file name or "<text>"
    sha256: str  #: of the bytes read


def read_wrist_csv(
    source: str | Path | bytes,
    *,
    units: Units = "m",
    columns: Sequence[str | int] | None = None,
    min_points: int = MIN_RAW_POINTS,
) -> WristCsv:
    """Read a wrist CSV (see :func:`load_wrist_csv`) with its time column and line numbers."""
    if units not in UNIT_SCALE:
        raise PnfError(f"units {units!r}: use one of m, cm, mm")
    text, name, digest = read_source(source)
    table = split_table(text, name)
    rows = table.rows
    if not rows:
        raise PnfError(f"{name}: no data (the file is empty or holds only comments)")

    first_line, first = rows[0]
    has_header = any(c and not is_number(c) for c in first)
    if has_header and looks_like_data(first):
        shown = ", ".join(repr(c) for c in first[:6]) + (", ..." if len(first) > 6 else "")
        raise PnfError(
            f"{name}: line {first_line} holds numbers but not in columns this reader can "
            f"split ({table.layout}; cells {shown}): separate the columns with ',' (decimal "
            "point '.') or with ';' or tabs (decimal point or comma)"
        )
    header = [c.lower() for c in first] if has_header else None
    data = rows[1:] if has_header else rows
    ncols = len(first)

    t_idx, idx, used = _pick_columns(name, header, ncols, first_line, columns, table)

    if has_header and not data:
        raise PnfError(
            f"{name}: only a header (line {first_line}), no data rows; at least {min_points} "
            "wrist positions are needed"
        )
    if len(data) < min_points:
        raise PnfError(
            f"{name}: only {len(data)} data row(s); at least {min_points} wrist positions are "
            "needed"
        )
    pts = np.empty((len(data), 3))
    tt = np.empty(len(data)) if t_idx is not None else None
    line_no = np.empty(len(data), dtype=int)
    labels = used[-3:]
    t_label = used[0] if t_idx is not None else ""
    expect_xyz = f"a position in {UNIT_NAMES[units]}"
    expect_t = f"a time in {'milliseconds' if t_label in TIME_MS_NAMES else 'seconds'}"
    for k, (ln, cells) in enumerate(data):
        if len(cells) != ncols:
            what = "the header has" if has_header else f"line {first_line} has"
            raise PnfError(
                f"{name}: wrong column count: line {ln} has {len(cells)} value(s), {what} {ncols}"
                + table.column_count_hint(len(cells), ncols, cells)
            )
        line_no[k] = ln
        for j, (col, lab) in enumerate(zip(idx, labels, strict=True)):
            pts[k, j] = _number(name, ln, lab, cells[col], expect_xyz)
        if tt is not None:
            tt[k] = _number(name, ln, t_label, cells[t_idx], expect_t)

    if tt is not None:
        if t_label in TIME_MS_NAMES:
            tt = tt / 1000.0
        bad = np.flatnonzero(np.diff(tt) <= 0)
        if bad.size:
            k = int(bad[0])
            raise PnfError(
                f"{name}: time does not increase: line {line_no[k + 1]} has {t_label}="
                f"{data[k + 1][1][t_idx]} after {data[k][1][t_idx]} on line {line_no[k]}"
            )

    _check_units(name, pts, units)
    return WristCsv(
        points=pts * UNIT_SCALE[units],
        time=tt,
        lines=line_no,
        columns=tuple(used),
        units=units,
        source=name,
        sha256=digest,
    )


def _pick_columns(
    name: str,
    header: list[str] | None,
    ncols: int,
    first_line: int,
    columns: Sequence[str | int] | None,
    table: Table,
) -> tuple[int | None, list[int], list[str]]:
    """(time index or None, x/y/z indices, names used)."""
    if columns is not None:
        cols = list(columns)
        if len(cols) not in (3, 4):
            raise PnfError(f"columns: give 3 (x, y, z) or 4 (t, x, y, z) columns, got {len(cols)}")
        found: list[int] = []
        for c in cols:
            if isinstance(c, int) and not isinstance(c, bool):
                if not 0 <= c < ncols:
                    raise PnfError(f"{name}: column index {c} out of range (file has {ncols})")
                found.append(c)
            elif header is None:
                raise PnfError(f"{name}: column {c!r} given by name but the file has no header")
            elif str(c).lower() not in header:
                raise PnfError(
                    f"{name}: no column named {c!r}; the header has: {', '.join(header)}"
                )
            else:
                found.append(header.index(str(c).lower()))
        names = [header[i] if header else f"column {i + 1}" for i in found]
        if len(found) == 4:
            return found[0], found[1:], names
        return None, found, names

    if header is None:
        if ncols == 3:
            return None, [0, 1, 2], ["x", "y", "z"]
        if ncols == 4:
            return 0, [1, 2, 3], ["t", "x", "y", "z"]
        raise PnfError(
            f"{name}: wrong column count: line {first_line} has {ncols} value(s); a wrist CSV "
            "without a header has 3 columns (x,y,z) or 4 (t,x,y,z)"
            + table.column_count_hint(ncols, 4, table.rows[0][1])
        )

    axes: dict[str, list[int]] = {"x": [], "y": [], "z": []}
    t_idx: int | None = None
    for i, h in enumerate(header):
        if h in TIME_NAMES or h in TIME_MS_NAMES:
            t_idx = i if t_idx is None else t_idx
            continue
        a = axis_of(h)
        if a:
            axes[a].append(i)
    for a, found_a in axes.items():
        if not found_a:
            raise PnfError(
                f"{name}: no {a} column in the header (line {first_line}: "
                f"{', '.join(header)}; {table.layout}); name the file's columns t,x,y,z or x,y,z "
                "(or pick others with `phri pnf --columns`)"
            )
        if len(found_a) > 1:
            raise PnfError(
                f"{name}: several columns look like {a}: "
                f"{', '.join(header[i] for i in found_a)}; rename the others in the file (or pick "
                "the columns with `phri pnf --columns`)"
            )
    idx = [axes["x"][0], axes["y"][0], axes["z"][0]]
    names = [header[i] for i in idx]
    if t_idx is not None:
        return t_idx, idx, [header[t_idx], *names]
    return None, idx, names


def _number(name: str, line: int, column: str, cell: str, expected: str = "a number") -> float:
    if cell == "":
        raise PnfError(f"{name}: line {line}, column {column!r}: empty value; expected {expected}")
    try:
        v = float(cell)
    except ValueError:
        shown = cell if len(cell) <= 20 else cell[:20] + "..."
        raise PnfError(
            f"{name}: line {line}, column {column!r}: {shown!r} is not a number"
            f"{number_hint(cell)}; expected {expected}"
        ) from None
    if math.isnan(v):
        raise PnfError(f"{name}: line {line}, column {column!r}: value is NaN; expected {expected}")
    if math.isinf(v):
        raise PnfError(
            f"{name}: line {line}, column {column!r}: value is infinite; expected {expected}"
        )
    return v


def _check_units(name: str, values: np.ndarray, units: str) -> None:
    """Refuse values whose size does not fit the declared unit (camera-frame positions).

    Wrist positions seen by a camera lie within a few metres of it and move by more than a
    centimetre: a peak above 5 m or a motion below 1 cm means the unit is wrong.
    """

    def plausible(v: np.ndarray, u: str) -> bool:
        m = v * UNIT_SCALE[u]
        return float(np.max(np.abs(m))) <= 5.0 and float(np.max(np.ptp(m, axis=0))) >= 0.01

    if plausible(values, units):
        return
    names = UNIT_NAMES
    guess = next((u for u in ("mm", "cm", "m") if u != units and plausible(values, u)), None)
    hint = f"; this looks like {names[guess]}: use units '{guess}'" if guess else ""
    metres = values * UNIT_SCALE[units]
    peak = float(np.max(np.abs(metres)))
    if peak > 5.0:
        raise PnfError(
            f"{name}: values up to {peak / UNIT_SCALE[units]:g} {units} ({peak:.4g} m) are "
            f"implausible for wrist positions in {names[units]}{hint}"
        )
    extent = float(np.max(np.ptp(metres, axis=0)))
    raise PnfError(
        f"{name}: read in {names[units]}, the wrist moves only {extent * 1000:.3g} mm{hint}"
    )


def load_wrist_csv(
    path_or_text: str | Path | bytes,
    *,
    units: Units = "m",
    columns: Sequence[str | int] | None = None,
    min_points: int = MIN_RAW_POINTS,
) -> np.ndarray:
    """Wrist positions in the camera frame as an (n, 3) array in metres.

    Accepted layouts (comma, semicolon, tab or whitespace separated; ``#`` lines and blank
    lines are skipped):

    - no header, 3 columns ``x,y,z`` or 4 columns ``t,x,y,z``;
    - a header naming the columns: a time column ``t``/``time``/``timestamp`` [s] or
      ``t_ms``/``timestamp_ms`` [ms] (optional) and one column per axis named ``x``, ``y``,
      ``z`` or ending/starting with the axis (``wrist_x``, ``x_m``, ``x [mm]``); other columns
      are ignored;
    - any layout with ``columns=`` naming (by header name or 0-based index) 3 columns
      ``x,y,z`` or 4 ``t,x,y,z``.

    ``path_or_text`` is a path, the file's bytes, or its text (a str containing a newline or a
    comma). ``units`` scales the values to metres. Raises :class:`PnfError` naming the line and
    column for text or NaN where a number should be, for a wrong column count, fewer than
    ``min_points`` rows, a time column that does not increase, or values implausible for the
    declared units (e.g. millimetres given as metres).
    """
    return read_wrist_csv(path_or_text, units=units, columns=columns, min_points=min_points).points


# --------------------------------------------------------------------------------------------
