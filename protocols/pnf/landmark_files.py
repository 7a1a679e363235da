"""MediaPipe Pose landmark recordings: CSV (long or wide) and JSON files, per-landmark depth files;
validated, with errors naming the file, line and field."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from protocols.pnf.settings import (
    PnfError,
)
from protocols.pnf.tables import Table, looks_like_data, number_hint, read_source, split_table

#: MediaPipe Pose landmark names, by index.
LANDMARK_NAMES: tuple[str, ...] = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
    "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip",
    "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel",
    "right_heel", "left_foot_index", "right_foot_index",
)  # fmt: skip
N_LANDMARKS = 33
WRIST = {"left": 15, "right": 16}
HIP = {"left": 23, "right": 24}
_INDEX = {n: i for i, n in enumerate(LANDMARK_NAMES)}

Coords = Literal["image", "pixel", "world"]
Arm = Literal["left", "right"]

DEFAULT_VISIBILITY = 0.5
DEFAULT_MAX_REPROJECTION = 10.0  # px
#: gaps (dropped frames in a row) longer than this get a warning [s].
LONG_GAP = 0.5

_T_S = {"t", "time", "timestamp", "time_s", "t_s", "timestamp_s", "seconds"}
_T_MS = {"t_ms", "time_ms", "timestamp_ms", "ms"}
_FIELDS = {"x": "x", "y": "y", "z": "z", "visibility": "v", "vis": "v", "v": "v", "depth": "d"}
_FIELDS_IGNORED = {"presence"}


def landmark_label(i: int) -> str:
    """'left_wrist (15)'."""
    return f"{LANDMARK_NAMES[i]} ({i})" if 0 <= i < N_LANDMARKS else f"landmark {i}"


# --------------------------------------------------------------------------------------------
# Recordings
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LandmarkRecording:
    """One camera's landmark track: F frames x 33 landmarks."""

    source: str  #: file name
    sha256: str  #: of the file's bytes
    t: np.ndarray  #: (F,) frame times [s], increasing
    xyz: np.ndarray  #: (F, 33, 3); NaN in frames without a detected pose
    visibility: np.ndarray  #: (F, 33) in [0, 1]; 0 where nothing was detected
    detected: np.ndarray  #: (F,) bool, a pose was found in the frame
    coords: str  #: "image" (normalized 0-1), "pixel" or "world" (metres)
    image_size: tuple[int, int] | None = None  #: (width, height) [px] when the file says
    depth: np.ndarray | None = None  #: (F, 33) depth along the optical axis [m] or None
    layout: str = ""  #: "csv-long", "csv-wide", "json", "video"

    @property
    def n_frames(self) -> int:
        """Number of frames, detected or not."""
        return len(self.t)


def load_landmarks(
    source: str | Path | bytes,
    *,
    coords: Coords | None = None,
    fps: float | None = None,
    image_size: tuple[int, int] | None = None,
    name: str | None = None,
) -> LandmarkRecording:
    """Read a MediaPipe Pose landmark file (CSV long, CSV wide or JSON; see the README).

    ``coords`` says what x, y, z are (default: the file's ``coordinates`` entry, else
    ``image``); ``fps`` gives frame times when the file only numbers its frames;
    ``image_size`` (width, height) is the size of the images the landmarks came from, checked
    against a calibration. ``name`` replaces the file name in messages (uploads).
    """
    text, fname, digest = read_source(source)
    label = name or fname
    if coords is not None and coords not in ("image", "pixel", "world"):
        raise PnfError(f"coords {coords!r}: use image, pixel or world")
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise PnfError(f"fps {fps!r}: must be a positive number")
    stripped = text.lstrip()
    if not stripped:
        raise PnfError(f"{label}: the file is empty")
    try:
        if stripped[0] in "{[":
            rec = _parse_json(text, label, coords, fps)
        else:
            rec = _parse_csv(text, label, coords, fps)
    except PnfError as exc:
        msg = str(exc)
        raise PnfError(msg if msg.startswith(label) else f"{label}: {msg}") from None
    if image_size is not None:
        rec = _replace(rec, image_size=parse_image_size(image_size, f"{label}: image size"))
    rec = _replace(rec, sha256=digest)
    _check_coordinates(rec)
    return rec


def _replace(rec: LandmarkRecording, **kw: object) -> LandmarkRecording:
    d = dict(rec.__dict__)
    d.update(kw)
    return LandmarkRecording(**d)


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


def _num(cell: str, line: int, column: str) -> float:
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


def _time_column(header: list[str]) -> tuple[int | None, float]:
    """(index, factor to seconds) of the time column, or (None, 1)."""
    for i, h in enumerate(header):
        if h in _T_MS:
            return i, 1e-3
    for i, h in enumerate(header):
        if h in _T_S:
            return i, 1.0
    return None, 1.0


def _landmark_id(cell: str, line: int) -> int:
    c = cell.strip().lower()
    if c in _INDEX:
        return _INDEX[c]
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


def _check_ids(
    frames: Sequence[tuple[str, set[int]]], extra: Callable[[int], str] = lambda k: ""
) -> None:
    """Every frame must hold landmarks 0-32: name a wrong count or the missing ones."""
    for label, ids in frames:
        big = [i for i in ids if i >= N_LANDMARKS]
        if big:
            raise PnfError(
                f"wrong landmark count: {label} has landmark {max(big)}; MediaPipe Pose gives "
                f"{N_LANDMARKS} landmarks (0-32) per frame"
            )
    counts = {len(ids) for _, ids in frames}
    if len(counts) == 1 and (c := counts.pop()) != N_LANDMARKS:
        if all(ids == set(range(c)) for _, ids in frames):
            raise PnfError(
                f"wrong landmark count: every frame has {c} landmarks; MediaPipe Pose gives "
                f"{N_LANDMARKS} (is this another pose model's output?)"
            )
    for k, (label, ids) in enumerate(frames):
        if len(ids) != N_LANDMARKS:
            missing = [landmark_label(i) for i in range(N_LANDMARKS) if i not in ids]
            shown = ", ".join(missing[:6]) + (", ..." if len(missing) > 6 else "")
            raise PnfError(
                f"missing landmarks: {label} lacks {len(missing)} of {N_LANDMARKS}: {shown}"
                f"{extra(k)}"
            )


def _check_times(t: np.ndarray, labels: Sequence[str]) -> None:
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = int(bad[0])
        raise PnfError(
            f"timestamps do not increase: {labels[k + 1]} at {t[k + 1] * 1000:.1f} ms comes "
            f"after {labels[k]} at {t[k] * 1000:.1f} ms"
        )


def _csv_header(table: Table, what: str) -> list[str]:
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


def _header_list(header: Sequence[str], table: Table) -> str:
    shown = ", ".join(header[:8]) + (f", ... ({len(header)} in all)" if len(header) > 8 else "")
    return f"the header (line {table.first_line}) has {shown}; {table.layout}"


def _data_rows(table: Table, ncols: int) -> Iterator[tuple[int, list[str]]]:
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
        return _num(cells[t_col], ln, header[t_col]) * t_factor
    assert f_col is not None and fps is not None  # checked with the header
    return _num(cells[f_col], ln, header[f_col]) / fps


def _parse_csv(
    text: str, label: str, coords: Coords | None, fps: float | None
) -> LandmarkRecording:
    table = split_table(text, label)
    header = _csv_header(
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
    t_col, t_factor = _time_column(header)
    f_col = col.get("frame", col.get("frame_index"))
    if t_col is None and f_col is None:
        raise PnfError(
            "no frame or timestamp column (frame, timestamp_ms or t); "
            + _header_list(header, table)
        )
    if t_col is None and fps is None:
        raise PnfError("no timestamp column (timestamp_ms or t): give the frame rate (fps)")
    need = {"x": "x", "y": "y", "z": "z"}
    vis = next((h for h in ("visibility", "vis", "v") if h in col), None)
    missing = [h for h in need if h not in col] + ([] if vis else ["visibility"])
    if missing:
        raise PnfError(
            f"missing column(s) {', '.join(missing)}: a long landmark CSV has frame/timestamp_ms,"
            f" landmark, x, y, z, visibility; {_header_list(header, table)}"
        )
    d_col = col.get("depth")

    frames: dict[str, dict] = {}
    for ln, cells in _data_rows(table, len(header)):
        key = cells[f_col] if f_col is not None else cells[t_col]
        fr = frames.get(key)
        if fr is None:
            t = _frame_time(cells, ln, header, t_col, t_factor, f_col, fps)
            fr = frames[key] = {"t": t, "line": ln, "lm": {}}
        elif t_col is not None and _num(cells[t_col], ln, header[t_col]) * t_factor != fr["t"]:
            raise PnfError(f"line {ln}: frame {key} has two different timestamps")
        i = _landmark_id(cells[lm_col], ln)
        if i in fr["lm"]:
            raise PnfError(
                f"line {ln}: landmark {landmark_label(i)} appears twice in frame {key} "
                f"(first on line {fr['lm'][i][0]})"
            )
        vals = [_num(cells[col[a]], ln, a) for a in ("x", "y", "z")]
        vals.append(_num(cells[col[vis]], ln, vis))
        vals.append(
            _num(cells[d_col], ln, "depth") if d_col is not None and cells[d_col] else np.nan
        )
        fr["lm"][i] = (ln, vals)

    keys = list(frames)
    labels = [f"frame {k} (line {frames[k]['line']})" for k in keys]
    _check_ids([(lab, set(frames[k]["lm"])) for lab, k in zip(labels, keys, strict=True)])
    t = np.array([frames[k]["t"] for k in keys])
    _check_times(t, labels)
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
        if name in _INDEX:
            return _INDEX[name], fld
    return None


def _parse_csv_wide(
    table: Table,
    header: list[str],
    label: str,
    coords: str,
    fps: float | None,
) -> LandmarkRecording:
    t_col, t_factor = _time_column(header)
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
            f"nose_visibility, ...); {_header_list(header, table)}"
        )
    if t_col is None and (f_col is None or fps is None):
        raise PnfError(
            "no timestamp column (timestamp_ms or t)"
            + ("" if f_col is None else ": give the frame rate (fps)")
            + f"; {_header_list(header, table)}"
        )
    _check_ids([("the header", set(cols))])
    for i in range(N_LANDMARKS):
        lack = [f for f in ("x", "y", "z", "v") if f not in cols[i]]
        if lack:
            names = {"x": "x", "y": "y", "z": "z", "v": "visibility"}
            raise PnfError(
                f"missing landmarks: no {', '.join(names[f] for f in lack)} column for "
                f"{landmark_label(i)} (expected a column named {LANDMARK_NAMES[i]}_"
                f"{names[lack[0]]}); {_header_list(header, table)}"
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
    for f, (ln, cells) in enumerate(_data_rows(table, len(header))):
        labels.append(f"line {ln}")
        t[f] = _frame_time(cells, ln, header, t_col, t_factor, f_col, fps)
        if all(cells[j] == "" for j in all_lm):
            continue  # no pose detected in this frame
        det[f] = True
        for i, c in cols.items():
            xyz[f, i] = [_num(cells[c[a]], ln, header[c[a]]) for a in ("x", "y", "z")]
            vis[f, i] = _num(cells[c["v"]], ln, header[c["v"]])
            if depth is not None and "d" in c and cells[c["d"]] != "":
                depth[f, i] = _num(cells[c["d"]], ln, header[c["d"]])
    _check_times(t, labels)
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


def _parse_json(
    text: str, label: str, coords: Coords | None, fps: float | None
) -> LandmarkRecording:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PnfError(f"not valid JSON: {exc}") from None
    except RecursionError:
        raise PnfError("not valid JSON: nested too deeply") from None
    top: Mapping = doc if isinstance(doc, Mapping) else {}
    frames = doc.get("frames") if isinstance(doc, Mapping) else doc
    if not isinstance(frames, list):
        raise PnfError("no 'frames' list (see the JSON layout in protocols/paths/README.md)")
    if not frames:
        raise PnfError("'frames' is empty")
    file_coords = top.get("coordinates", top.get("coords"))
    if file_coords is not None and file_coords not in ("image", "pixel", "world"):
        raise PnfError(f"'coordinates': {file_coords!r}; use image, pixel or world")
    use = coords or file_coords or "image"
    fps = fps if fps is not None else top.get("fps")
    if fps is not None and (isinstance(fps, bool) or not isinstance(fps, int | float) or fps <= 0):
        raise PnfError(f"'fps': {fps!r} is not a positive number")
    size = None
    if "image_size" in top:
        size = parse_image_size(top["image_size"], "'image_size'")
    elif "image_width" in top and "image_height" in top:
        pair = (top["image_width"], top["image_height"])
        size = parse_image_size(pair, "'image_width'/'image_height'")
    if use == "world":
        keys = ["world_landmarks", "pose_world_landmarks"]
        if file_coords == "world":
            keys += ["landmarks", "pose_landmarks"]
    else:
        keys = ["landmarks", "pose_landmarks"]

    F = len(frames)
    xyz = np.full((F, N_LANDMARKS, 3), np.nan)
    vis = np.zeros((F, N_LANDMARKS))
    depth = np.full((F, N_LANDMARKS), np.nan)
    has_depth = False
    det = np.zeros(F, dtype=bool)
    t = np.empty(F)
    labels = [f"frame {k}" for k in range(F)]
    for k, fr in enumerate(frames):
        if not isinstance(fr, Mapping):
            raise PnfError(f"frame {k}: expected an object with a timestamp and landmarks")
        t[k] = _json_time(fr, k, fps)
        key = next((kk for kk in keys if kk in fr), None)
        if key is None:
            raise PnfError(f"frame {k}: no {' or '.join(repr(kk) for kk in keys)} entry")
        lms = fr[key]
        if isinstance(lms, list) and len(lms) == 1 and isinstance(lms[0], list):
            lms = lms[0]  # one pose of MediaPipe's list of poses
        if lms is None or lms == []:
            continue  # no pose detected in this frame
        if not isinstance(lms, list):
            raise PnfError(f"frame {k}: '{key}' must be a list of landmarks")
        if len(lms) != N_LANDMARKS:
            raise PnfError(
                f"wrong landmark count: frame {k} has {len(lms)} landmarks; MediaPipe Pose gives "
                f"{N_LANDMARKS}"
            )
        det[k] = True
        for i, lm in enumerate(lms):
            v = _json_landmark(lm, k, i)
            xyz[k, i], vis[k, i] = v[:3], v[3]
            if not math.isnan(v[4]):
                depth[k, i], has_depth = v[4], True
    _check_times(t, labels)
    return LandmarkRecording(
        source=label,
        sha256="",
        t=t,
        xyz=xyz,
        visibility=vis,
        detected=det,
        coords=use,
        image_size=size,
        depth=depth if has_depth else None,
        layout="json",
    )


def _json_time(fr: Mapping, k: int, fps: float | None) -> float:
    for key, factor in (("timestamp_ms", 1e-3), ("t_ms", 1e-3), ("t", 1.0), ("time", 1.0),
                        ("timestamp", 1.0)):  # fmt: skip
        if key in fr:
            v = fr[key]
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise PnfError(f"frame {k}: '{key}' must be a number, got {v!r}")
            return float(v) * factor
    if "frame" in fr and fps:
        try:
            return float(fr["frame"]) / float(fps)
        except (TypeError, ValueError, ZeroDivisionError):
            raise PnfError(f"frame {k}: 'frame' and 'fps' must be numbers") from None
    raise PnfError(f"frame {k}: no timestamp ('timestamp_ms' or 't'), and no fps to number frames")


def _json_landmark(lm: object, k: int, i: int) -> list[float]:
    where = f"frame {k}, landmark {landmark_label(i)}"
    if lm is None:
        raise PnfError(f"missing landmarks: {where} is null")
    if isinstance(lm, Mapping):
        out = []
        for key in ("x", "y", "z", "visibility"):
            if key not in lm or lm[key] is None:
                raise PnfError(f"missing landmarks: {where} has no '{key}'")
            out.append(lm[key])
        out.append(lm.get("depth", math.nan))
    elif isinstance(lm, list) and len(lm) in (4, 5):
        out = list(lm) + ([math.nan] if len(lm) == 4 else [])
    else:
        raise PnfError(f"{where}: expected {{x, y, z, visibility}} or [x, y, z, visibility]")
    vals = []
    for j, v in enumerate(out):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise PnfError(f"{where}: {('x', 'y', 'z', 'visibility', 'depth')[j]} is {v!r}")
        if j < 4 and not math.isfinite(v):
            raise PnfError(f"{where}: {('x', 'y', 'z', 'visibility')[j]} is not finite")
        vals.append(float(v) if math.isfinite(v) else math.nan)
    return vals


def parse_image_size(v: object, what: str) -> tuple[int, int]:
    try:
        w, h = (float(x) for x in np.asarray(v, dtype=float).reshape(2))
    except (TypeError, ValueError):
        raise PnfError(f"{what}: expected (width, height), got {v!r}") from None
    if not (w >= 1 and h >= 1 and w == int(w) and h == int(h)):
        raise PnfError(f"{what}: expected positive whole pixels, got {v!r}")
    return int(w), int(h)


def _check_coordinates(rec: LandmarkRecording) -> None:
    det = rec.detected
    if not det.any():
        return
    xy = np.abs(rec.xyz[det][:, :, :2])
    peak = float(np.nanmax(xy))
    if rec.coords == "image" and peak > 3.0:
        raise PnfError(
            f"{rec.source}: x/y values up to {peak:.0f} are not normalized image coordinates "
            "(0-1); these look like pixel coordinates: use coords 'pixel'"
        )
    if rec.coords == "pixel" and peak <= 1.5:
        raise PnfError(
            f"{rec.source}: x/y values are all below 1.5, which are normalized image "
            "coordinates, not pixels: use coords 'image'"
        )
    if rec.coords == "world" and float(np.nanmax(np.abs(rec.xyz[det]))) > 3.0:
        raise PnfError(
            f"{rec.source}: world landmarks are metres around the hips; values up to "
            f"{float(np.nanmax(np.abs(rec.xyz[det]))):.0f} are not (image or pixel coordinates?)"
        )
    v = rec.visibility[det]
    if float(v.min()) < -1e-6 or float(v.max()) > 1 + 1e-6:
        raise PnfError(
            f"{rec.source}: visibility must lie in 0-1, found {v.min():.3g}-{v.max():.3g}"
        )


def load_depth_file(source: str | Path | bytes, rec: LandmarkRecording) -> LandmarkRecording:
    """Attach depths [m] from a depth CSV (``frame``/``timestamp_ms``/``t``, ``landmark``,
    ``depth``) to ``rec``; frames are matched by time (within 1 ms) or frame number."""
    text, fname, _ = read_source(source)
    expected = "a depth file has the columns frame or timestamp_ms (or t), landmark, depth"
    if not text.strip():
        raise PnfError(f"{fname}: the file is empty; {expected}")
    table = split_table(text, fname)
    try:
        header = _csv_header(table, expected)
    except PnfError as exc:
        raise PnfError(f"{fname}: {exc}") from None
    col = {h: i for i, h in enumerate(header)}
    lm_col = next((col[h] for h in ("landmark", "landmark_id", "landmark_index") if h in col), None)
    t_col, factor = _time_column(header)
    if lm_col is None or "depth" not in col or (t_col is None and "frame" not in col):
        raise PnfError(f"{fname}: {expected}; {_header_list(header, table)}")
    depth = np.full((rec.n_frames, N_LANDMARKS), np.nan)
    try:
        for ln, cells in _data_rows(table, len(header)):
            i = _landmark_id(cells[lm_col], ln)
            if i >= N_LANDMARKS:
                raise PnfError(f"line {ln}: landmark {i} out of range 0-32")
            d = _num(cells[col["depth"]], ln, "depth") if cells[col["depth"]] else math.nan
            if t_col is not None:
                tv = _num(cells[t_col], ln, header[t_col]) * factor
                f = int(np.argmin(np.abs(rec.t - tv)))
                if abs(rec.t[f] - tv) > 1e-3:
                    continue  # a frame the landmark file does not have (no pose detected)
            else:
                f = int(_num(cells[col["frame"]], ln, "frame"))
                if not 0 <= f < rec.n_frames:
                    continue
            depth[f, i] = d
    except PnfError as exc:
        raise PnfError(f"{fname}: {exc}") from None
    return _replace(rec, depth=depth)
