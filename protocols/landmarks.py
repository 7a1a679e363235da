"""PNF paths from MediaPipe Pose landmark recordings (section 4.D of the paper).

MediaPipe Pose gives 33 body landmarks per frame (x, y, z, visibility). This module reads
such recordings, gets the wrist and hip of one arm in 3D, takes the wrist relative to the
hip, and hands the result to the same pipeline as wrist CSVs (:func:`protocols.pnf.build_pnf_path`).

Where the 3D comes from, by what the files hold:

- **two calibrated cameras** (``coords`` ``image`` or ``pixel``, two files and a stereo
  calibration): the wrist and hip of both views are undistorted and triangulated with
  ``cv2.triangulatePoints`` in the frame of camera 1; frames whose reprojection error exceeds
  a limit, or that land behind a camera, are dropped;
- **one camera with depth** (``image``/``pixel`` plus a ``depth`` value per landmark, in the
  landmark file or a separate depth file, and the camera's intrinsics): back-projected along
  the undistorted ray, depth being the distance along the optical axis [m];
- **MediaPipe world coordinates** (``coords="world"``, one file): metric 3D around the hips
  centre, no calibration needed.

Frames in which the chosen wrist or hip is less visible than ``visibility`` (in any view) are
dropped, the remaining ones are counted, and the gaps are filled by linear interpolation on
the recording's frame clock (so the Savitzky-Golay filter sees uniform samples). The wrist is
expressed relative to the hip and placed at the hip's mean position, i.e. the hip is held
fixed: ``p_cam = mean(hip) + (wrist - hip)``. Then camera -> base transform, placement
(scale about the path centre and move it, see :class:`protocols.pnf.Placement`), smoothing,
resampling, validation.

File layouts are documented in ``protocols/paths/README.md``. Errors are
:class:`protocols.pnf.PnfError` naming the file and what is wrong.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import yaml

from data.config import Workspace
from protocols.pnf import (
    DEFAULT_MAX_JUMP,
    DEFAULT_ORDER,
    DEFAULT_POINTS,
    DEFAULT_WINDOW,
    MIN_RAW_POINTS,
    CameraTransform,
    Placement,
    PnfError,
    PnfResult,
    SmoothingParams,
    Table,
    _read_source,
    build_pnf_path,
    looks_like_data,
    number_hint,
    source_text,
    split_table,
)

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
    text, fname, digest = _read_source(source)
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
        rec = _replace(rec, image_size=_size(image_size, f"{label}: image size"))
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
        size = _size(top["image_size"], "'image_size'")
    elif "image_width" in top and "image_height" in top:
        size = _size((top["image_width"], top["image_height"]), "'image_width'/'image_height'")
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


def _size(v: object, what: str) -> tuple[int, int]:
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
    text, fname, _ = _read_source(source)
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


# --------------------------------------------------------------------------------------------
# Calibration
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraIntrinsics:
    """One camera: matrix K [px], distortion D (OpenCV order), image size (width, height)."""

    K: np.ndarray
    D: np.ndarray
    image_size: tuple[int, int]
    source: str = ""


@dataclass(frozen=True)
class StereoCalibration:
    """Two cameras as OpenCV's ``stereoCalibrate`` gives them: intrinsics of each and the
    pose of camera 2 in camera 1, ``X2 = R X1 + T`` with T in metres."""

    cam1: CameraIntrinsics
    cam2: CameraIntrinsics
    R: np.ndarray
    T: np.ndarray
    source: str = ""

    @property
    def baseline(self) -> float:
        """Distance between the two camera centres [m]."""
        return float(np.linalg.norm(self.T))


_ALIASES = {
    "K1": ("k1", "m1", "cameramatrix1", "camera_matrix_1", "camera_matrix1", "k_left"),
    "D1": ("d1", "dist1", "distcoeffs1", "dist_coeffs_1", "dist_coeffs1", "d_left"),
    "K2": ("k2", "m2", "cameramatrix2", "camera_matrix_2", "camera_matrix2", "k_right"),
    "D2": ("d2", "dist2", "distcoeffs2", "dist_coeffs_2", "dist_coeffs2", "d_right"),
    "K": ("k", "m", "cameramatrix", "camera_matrix"),
    "D": ("d", "dist", "distcoeffs", "dist_coeffs", "distortion_coefficients"),
    "R": ("r",),
    "T": ("t",),
    "size": ("image_size", "imagesize", "size", "image_resolution", "resolution"),
    "width": ("image_width", "width"),
    "height": ("image_height", "height"),
}


def _calib_entries(text: str, name: str) -> dict[str, object]:
    """Lower-cased top-level entries of an OpenCV FileStorage or plain YAML/JSON calibration."""
    if "opencv-matrix" in text or text.lstrip().startswith("%YAML"):
        # OpenCV's own YAML/JSON (!!opencv-matrix, type_id) is read by OpenCV itself.
        try:
            fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
        except cv2.error as exc:
            raise PnfError(f"{name}: OpenCV cannot read this calibration: {exc.err}") from None
        try:
            root = fs.root()
            out: dict[str, object] = {}
            for key in root.keys():
                node = fs.getNode(key)
                if node.isSeq():
                    out[key.lower()] = [node.at(i).real() for i in range(node.size())]
                elif node.isReal() or node.isInt():
                    out[key.lower()] = node.real()
                elif node.isMap():
                    m = node.mat()
                    if m is not None:
                        out[key.lower()] = m
                elif node.isString():
                    out[key.lower()] = node.string()
            return out
        finally:
            fs.release()
    try:
        raw = json.loads(text) if text.lstrip().startswith("{") else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise PnfError(f"{name}: not valid YAML/JSON: {exc}") from None
    except RecursionError:
        raise PnfError(f"{name}: not valid YAML/JSON: nested too deeply") from None
    if not isinstance(raw, Mapping):
        raise PnfError(f"{name}: a calibration is a mapping of K1, D1, K2, D2, R, T, image_size")
    out = {}
    for k, v in raw.items():
        if isinstance(v, Mapping) and "data" in v:  # OpenCV-like {rows, cols, data}
            data = np.asarray(v["data"], dtype=float)
            rows, cols = int(v.get("rows", 1)), int(v.get("cols", data.size))
            v = data.reshape(rows, cols)
        out[str(k).lower()] = v
    return out


def _entry(entries: Mapping[str, object], key: str) -> object | None:
    for alias in _ALIASES[key]:
        if alias in entries:
            return entries[alias]
    return None


def _matrix(v: object, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise PnfError(f"{what}: not a matrix of numbers") from None
    if a.size != math.prod(shape):
        raise PnfError(f"{what}: expected {'x'.join(map(str, shape))}, got {a.size} numbers")
    a = a.reshape(shape)
    if not np.all(np.isfinite(a)):
        raise PnfError(f"{what}: contains NaN or infinity")
    return a


def _intrinsics(
    K: object, D: object, size: tuple[int, int], name: str, which: str
) -> CameraIntrinsics:
    Km = _matrix(K, (3, 3), f"{name}: K{which}")
    if Km[0, 0] <= 0 or Km[1, 1] <= 0 or not np.allclose(Km[2], [0, 0, 1]) or Km[1, 0] != 0:
        raise PnfError(f"{name}: K{which} is not a camera matrix [[fx,s,cx],[0,fy,cy],[0,0,1]]")
    Dm = np.zeros(5) if D is None else np.asarray(D, dtype=float).ravel()
    if Dm.size not in (0, 4, 5, 8, 12, 14) or not np.all(np.isfinite(Dm)):
        raise PnfError(f"{name}: D{which} must hold 4, 5, 8, 12 or 14 finite coefficients")
    if Dm.size == 0:
        Dm = np.zeros(5)
    w, h = size
    cx, cy = Km[0, 2], Km[1, 2]
    if not (0 < cx < w and 0 < cy < h):
        raise PnfError(
            f"{name}: calibration does not match its image size: camera {which or ''} principal "
            f"point ({cx:.0f}, {cy:.0f}) px lies outside the {w}x{h} image"
        )
    return CameraIntrinsics(K=Km, D=Dm, image_size=size, source=name)


def load_calibration(source: str | Path | bytes) -> StereoCalibration | CameraIntrinsics:
    """A stereo calibration (K1, D1, K2, D2, R, T, image_size) or one camera's intrinsics
    (K, D, image_size) from OpenCV FileStorage YAML/JSON or plain YAML/JSON; see the README.

    Sizes are (width, height) [px]; T is in metres; R may be a 3x3 matrix or a Rodrigues vector.
    """
    text, name, _ = _read_source(source)
    entries = _calib_entries(text, name)
    size_v = _entry(entries, "size")
    if size_v is None and _entry(entries, "width") is not None:
        size_v = (_entry(entries, "width"), _entry(entries, "height"))
    if size_v is None:
        raise PnfError(
            f"{name}: no image_size: give the (width, height) in pixels of the images the "
            "calibration was made for"
        )
    size = _size(size_v, f"{name}: image_size")
    k1 = _entry(entries, "K1")
    if k1 is None:
        K = _entry(entries, "K")
        if K is None:
            raise PnfError(
                f"{name}: no camera matrix: a stereo calibration has K1, D1, K2, D2, R, T"
            )
        return _intrinsics(K, _entry(entries, "D"), size, name, "")
    missing = [k for k in ("K2", "R", "T") if _entry(entries, k) is None]
    if missing:
        raise PnfError(f"{name}: stereo calibration lacks {', '.join(missing)}")
    c1 = _intrinsics(k1, _entry(entries, "D1"), size, name, "1")
    c2 = _intrinsics(_entry(entries, "K2"), _entry(entries, "D2"), size, name, "2")
    Rv = np.asarray(_entry(entries, "R"), dtype=float)
    if Rv.size == 3:
        Rv = cv2.Rodrigues(Rv.reshape(3, 1))[0]
    R = _matrix(Rv, (3, 3), f"{name}: R")
    if np.max(np.abs(R.T @ R - np.eye(3))) > 1e-3 or np.linalg.det(R) < 0:
        raise PnfError(f"{name}: R is not a rotation matrix (orthonormal, determinant +1)")
    T = _matrix(_entry(entries, "T"), (3,), f"{name}: T")
    b = float(np.linalg.norm(T))
    if b < 1e-3:
        raise PnfError(f"{name}: T is zero: the two cameras must be apart")
    if b > 5.0:
        raise PnfError(
            f"{name}: baseline |T| = {b:g}: T must be in metres (this looks like millimetres)"
        )
    return StereoCalibration(cam1=c1, cam2=c2, R=R, T=T, source=name)


# --------------------------------------------------------------------------------------------
# 3D wrist and hip
# --------------------------------------------------------------------------------------------


@dataclass
class HipRelativeWrist:
    """The wrist relative to the (held fixed) hip, in the frame of camera 1, on a uniform clock."""

    t: np.ndarray  #: (n,) [s]
    points: np.ndarray  #: (n, 3) mean(hip) + (wrist - hip) [m]
    hip: np.ndarray  #: (3,) mean hip position [m]
    counts: dict[str, object] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def _pixels(rec: LandmarkRecording, idx: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(F, 2) pixel coordinates of landmark(s) idx."""
    uv = rec.xyz[:, idx, :2]
    if rec.coords == "image":
        uv = uv * np.asarray(size, dtype=float)
    return uv


def _check_size(rec: LandmarkRecording, cam: CameraIntrinsics, which: str) -> None:
    if rec.image_size is not None and tuple(rec.image_size) != tuple(cam.image_size):
        raise PnfError(
            f"calibration does not match the image size: {rec.source} was recorded at "
            f"{rec.image_size[0]}x{rec.image_size[1]} px but the calibration{which} is for "
            f"{cam.image_size[0]}x{cam.image_size[1]} px"
        )
    if rec.coords == "pixel" and rec.detected.any():
        w, h = cam.image_size
        uv = rec.xyz[rec.detected][:, :, :2]
        umax, vmax = float(np.nanmax(uv[:, :, 0])), float(np.nanmax(uv[:, :, 1]))
        if umax > 1.25 * w or vmax > 1.25 * h:
            raise PnfError(
                f"calibration does not match the image size: {rec.source} has landmarks up to "
                f"({umax:.0f}, {vmax:.0f}) px, beyond the calibration's {w}x{h} image"
            )


def _undistort(uv: np.ndarray, cam: CameraIntrinsics) -> np.ndarray:
    """Pixels -> normalized image coordinates (distortion removed)."""
    pts = np.ascontiguousarray(uv.reshape(-1, 1, 2), dtype=np.float64)
    return cv2.undistortPoints(pts, cam.K, cam.D).reshape(-1, 2)


def triangulate(
    calib: StereoCalibration, uv1: np.ndarray, uv2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """3D points [m] in camera 1 from matched pixels (n, 2) of both views, and the larger of
    the two reprojection errors [px] per point. Pixels are undistorted first."""
    n1, n2 = _undistort(uv1, calib.cam1), _undistort(uv2, calib.cam2)
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([calib.R, calib.T.reshape(3, 1)])
    Xh = cv2.triangulatePoints(P1, P2, n1.T.astype(np.float64), n2.T.astype(np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        X = (Xh[:3] / Xh[3]).T
    err = np.full(len(X), np.inf)
    ok = np.all(np.isfinite(X), axis=1)
    if ok.any():
        r1, _ = cv2.projectPoints(X[ok], np.zeros(3), np.zeros(3), calib.cam1.K, calib.cam1.D)
        rvec, _ = cv2.Rodrigues(calib.R)
        r2, _ = cv2.projectPoints(X[ok], rvec, calib.T, calib.cam2.K, calib.cam2.D)
        e1 = np.linalg.norm(r1.reshape(-1, 2) - uv1[ok], axis=1)
        e2 = np.linalg.norm(r2.reshape(-1, 2) - uv2[ok], axis=1)
        err[ok] = np.maximum(e1, e2)
        X2z = (X[ok] @ calib.R.T + calib.T)[:, 2]
        behind = (X[ok][:, 2] <= 0) | (X2z <= 0)
        e = err[ok]
        e[behind] = np.inf
        err[ok] = e
    return X, err


def _match(t1: np.ndarray, t2: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i1, i2) of frames of two clocks paired by nearest time within tol [s]."""
    j = np.clip(np.searchsorted(t2, t1), 1, len(t2) - 1) if len(t2) > 1 else np.zeros(len(t1), int)
    if len(t2) > 1:
        j = np.where(np.abs(t2[j - 1] - t1) <= np.abs(t2[j] - t1), j - 1, j)
    ok = np.abs(t2[j] - t1) <= tol
    return np.flatnonzero(ok), j[ok]


def hip_relative_wrist(
    recordings: Sequence[LandmarkRecording],
    calibration: StereoCalibration | CameraIntrinsics | None = None,
    *,
    arm: Arm = "right",
    visibility: float = DEFAULT_VISIBILITY,
    max_reprojection: float = DEFAULT_MAX_REPROJECTION,
    sync_tolerance: float | None = None,
) -> HipRelativeWrist:
    """Wrist relative to the hip in camera-1 coordinates, on a uniform clock, with counts.

    Two recordings need a :class:`StereoCalibration`; one in image/pixel coordinates needs
    depths and :class:`CameraIntrinsics` (or a stereo calibration, whose camera 1 is used);
    one in world coordinates needs nothing.
    """
    if arm not in WRIST:
        raise PnfError(f"arm {arm!r}: use left or right")
    if not 0.0 <= visibility <= 1.0:
        raise PnfError(f"visibility threshold {visibility}: must lie in 0-1")
    if not recordings or len(recordings) > 2:
        raise PnfError(f"give one or two landmark recordings, not {len(recordings)}")
    w, h = WRIST[arm], HIP[arm]
    idx = np.array([w, h])
    warnings: list[str] = []
    rec1 = recordings[0]
    counts: dict[str, object] = {"arm": arm, "frames": rec1.n_frames}

    if len(recordings) == 2:
        rec2 = recordings[1]
        if not isinstance(calibration, StereoCalibration):
            raise PnfError("two landmark files need a stereo calibration (K1, D1, K2, D2, R, T)")
        for r in (rec1, rec2):
            if r.coords == "world":
                raise PnfError(
                    f"{r.source}: stereo triangulation needs image or pixel coordinates, "
                    "not world coordinates"
                )
        _check_size(rec1, calibration.cam1, " (camera 1)")
        _check_size(rec2, calibration.cam2, " (camera 2)")
        dt = float(np.median(np.diff(rec1.t))) if rec1.n_frames > 1 else 1 / 30
        tol = sync_tolerance if sync_tolerance is not None else 0.5 * dt
        i1, i2 = _match(rec1.t, rec2.t, tol)
        counts["frames_second_view"] = rec2.n_frames
        counts["frames_paired"] = len(i1)
        if len(i1) == 0:
            raise PnfError(
                f"{rec1.source} and {rec2.source} share no frames (no timestamps within "
                f"{tol * 1000:.0f} ms of each other)"
            )
        t = rec1.t[i1]
        det = rec1.detected[i1] & rec2.detected[i2]
        v1, v2 = rec1.visibility[i1][:, idx], rec2.visibility[i2][:, idx]
        vis_min = np.minimum(v1, v2)
        visible = det & np.all(vis_min >= visibility, axis=1)
        counts["frames_detected"] = int(det.sum())
        counts["frames_visible"] = int(visible.sum())
        _require_visible(visible, vis_min, det, arm, visibility, "in both views")
        uv1 = _pixels(rec1, idx, calibration.cam1.image_size)[i1][visible]
        uv2 = _pixels(rec2, idx, calibration.cam2.image_size)[i2][visible]
        X, err = triangulate(calibration, uv1.reshape(-1, 2), uv2.reshape(-1, 2))
        X, err = X.reshape(-1, 2, 3), err.reshape(-1, 2).max(axis=1)
        good = err <= max_reprojection
        counts["frames_rejected_triangulation"] = int((~good).sum())
        if good.any():
            counts["reprojection_px_median"] = round(float(np.median(err[good])), 3)
        keep_t, wrist, hip = t[visible][good], X[good, 0], X[good, 1]
        if not good.any():
            raise PnfError(
                "triangulation failed for every visible frame (reprojection error above "
                f"{max_reprojection} px or points behind a camera): do the calibration and the "
                "two files belong together, and is camera 1 the first file?"
            )
    else:
        t = rec1.t
        det = rec1.detected
        vis_w = rec1.visibility[:, idx]
        visible = det & np.all(vis_w >= visibility, axis=1)
        counts["frames_detected"] = int(det.sum())
        counts["frames_visible"] = int(visible.sum())
        _require_visible(visible, vis_w, det, arm, visibility, "")
        if rec1.coords == "world":
            wrist, hip = rec1.xyz[visible, w], rec1.xyz[visible, h]
            keep_t = t[visible]
        else:
            cam = calibration.cam1 if isinstance(calibration, StereoCalibration) else calibration
            if cam is None:
                raise PnfError(
                    f"{rec1.source}: image coordinates from one camera need the camera's "
                    "intrinsics (a calibration file with K, D, image_size) and depths; or give "
                    "world coordinates, or two views with a stereo calibration"
                )
            if rec1.depth is None:
                raise PnfError(
                    f"{rec1.source}: one camera in image coordinates needs depth: a 'depth' "
                    "column or a depth file"
                )
            _check_size(rec1, cam, "")
            d = rec1.depth[visible][:, idx]
            has_d = np.all(np.isfinite(d) & (d > 0), axis=1)
            counts["frames_without_depth"] = int((~has_d).sum())
            if not has_d.any():
                raise PnfError(
                    f"{rec1.source}: no visible frame has a positive depth for wrist and hip"
                )
            uv = _pixels(rec1, idx, cam.image_size)[visible][has_d]
            n = _undistort(uv.reshape(-1, 2), cam).reshape(-1, 2, 2)
            dd = d[has_d]
            X = np.concatenate([n * dd[:, :, None], dd[:, :, None]], axis=2)
            wrist, hip = X[:, 0], X[:, 1]
            keep_t = t[visible][has_d]

    n_kept = len(keep_t)
    counts["frames_kept"] = n_kept
    if n_kept < MIN_RAW_POINTS:
        raise PnfError(
            f"only {n_kept} of {rec1.n_frames} frames are usable; at least {MIN_RAW_POINTS} are "
            "needed (check visibility, calibration and files)"
        )
    if n_kept < 0.5 * rec1.n_frames:
        warnings.append(f"only {n_kept} of {rec1.n_frames} frames were usable")

    hip_mean = hip.mean(axis=0)
    rel = hip_mean + (wrist - hip)
    # Uniform clock: the recording's frame interval, over the kept span; gaps interpolated.
    dt = float(np.median(np.diff(t))) if len(t) > 1 else float(np.median(np.diff(keep_t)))
    grid = keep_t[0] + dt * np.arange(int(math.floor((keep_t[-1] - keep_t[0]) / dt + 1e-6)) + 1)
    pts = np.column_stack([np.interp(grid, keep_t, rel[:, a]) for a in range(3)])
    gaps = np.diff(keep_t)
    longest = float(gaps.max()) if gaps.size else 0.0
    j = np.clip(np.searchsorted(keep_t, grid), 1, len(keep_t) - 1)
    nearest = np.minimum(np.abs(keep_t[j - 1] - grid), np.abs(keep_t[j] - grid))
    counts["frames_interpolated"] = int((nearest > dt / 4).sum())
    counts["longest_gap_s"] = round(longest, 3)
    if longest > LONG_GAP:
        warnings.append(f"a gap of {longest:.2f} s without usable frames was bridged linearly")
    return HipRelativeWrist(t=grid, points=pts, hip=hip_mean, counts=counts, warnings=warnings)


def _require_visible(
    visible: np.ndarray, vis: np.ndarray, det: np.ndarray, arm: str, thr: float, where: str
) -> None:
    if visible.any():
        return
    if not det.any():
        raise PnfError("no pose was detected in any frame")
    best = vis[det].max(axis=0)
    raise PnfError(
        f"visibility too low throughout: no frame has the {arm} wrist and {arm} hip visible "
        f"at >= {thr} {where}".rstrip()
        + f" (highest seen: wrist {best[0]:.2f}, hip {best[1]:.2f}); lower the threshold or "
        "choose the other arm"
    )


# --------------------------------------------------------------------------------------------
# The pipeline
# --------------------------------------------------------------------------------------------


def pnf_path_from_recordings(
    recordings: Sequence[LandmarkRecording],
    calibration: StereoCalibration | CameraIntrinsics | None = None,
    *,
    arm: Arm = "right",
    transform: object = None,
    placement: Placement | None = None,
    visibility: float = DEFAULT_VISIBILITY,
    window: int = DEFAULT_WINDOW,
    order: int = DEFAULT_ORDER,
    points: int = DEFAULT_POINTS,
    workspace: Workspace | None = None,
    max_reprojection: float = DEFAULT_MAX_REPROJECTION,
    sync_tolerance: float | None = None,
    max_jump: float = DEFAULT_MAX_JUMP,
    tool: str = "landmarks",
) -> PnfResult:
    """Landmark recordings -> :class:`PnfResult` through :func:`hip_relative_wrist` and
    :func:`protocols.pnf.build_pnf_path`; provenance (files, parameters, counts) included."""
    tf = CameraTransform.parse(transform)
    smoothing = SmoothingParams.make(window, order)
    hw = hip_relative_wrist(
        recordings,
        calibration,
        arm=arm,
        visibility=visibility,
        max_reprojection=max_reprojection,
        sync_tolerance=sync_tolerance,
    )
    files = ", ".join(Path(r.source).name for r in recordings)
    mode = (
        "stereo"
        if len(recordings) == 2
        else ("world" if recordings[0].coords == "world" else "depth")
    )
    src = source_text(
        f"pnf {tool} {files} ({mode}, {arm} arm, visibility >= {visibility}); "
        f"{hw.counts['frames_kept']}/{hw.counts['frames']} frames kept",
        tf,
        smoothing,
        f"{points} points",
        placement,
    )
    result = build_pnf_path(
        hw.points,
        tf,
        smoothing,
        points,
        workspace,
        placement=placement,
        max_jump=max_jump,
        source=src,
        sample_names=[f"t = {ti:.3f} s" for ti in hw.t],
        extra_report={"mode": mode, **hw.counts},
    )
    result.report.warnings[:0] = hw.warnings
    inputs = [
        {"file": Path(r.source).name, "sha256": r.sha256, "kind": f"landmarks {r.layout}",
         "coords": r.coords}
        for r in recordings
    ]  # fmt: skip
    if calibration is not None:
        inputs.append({"file": Path(calibration.source).name, "kind": "calibration"})
    result.params.update(
        {
            "inputs": inputs,
            "mode": mode,
            "arm": arm,
            "visibility_threshold": visibility,
            "max_reprojection_px": max_reprojection,
            "hip_mean_camera_m": [round(float(v), 6) for v in hw.hip],
        }
    )
    return result


def pnf_path_from_landmarks(
    landmark_files: Sequence[str | Path | bytes] | str | Path,
    *,
    calibration: str | Path | bytes | StereoCalibration | CameraIntrinsics | None = None,
    depth_file: str | Path | bytes | None = None,
    coords: Coords | None = None,
    fps: float | None = None,
    image_size: tuple[int, int] | None = None,
    names: Sequence[str] | None = None,
    **kwargs: object,
) -> PnfResult:
    """Landmark file(s) (paths or uploaded bytes) -> :class:`PnfResult`.

    One file: world coordinates, or image/pixel coordinates with depth (column or
    ``depth_file``) and a calibration with the camera's intrinsics. Two files (camera 1
    first): image/pixel coordinates and a stereo calibration. ``names`` name uploaded files.
    Other keyword arguments go to :func:`pnf_path_from_recordings` (arm, transform,
    placement, visibility, window, order, points, workspace, ...).
    """
    files = (
        [landmark_files] if isinstance(landmark_files, str | Path | bytes) else list(landmark_files)
    )
    if not 1 <= len(files) <= 2:
        raise PnfError(f"give one or two landmark files, not {len(files)}")
    recs = [
        load_landmarks(
            f, coords=coords, fps=fps, image_size=image_size,
            name=names[k] if names and k < len(names) else None,
        )
        for k, f in enumerate(files)
    ]  # fmt: skip
    if depth_file is not None:
        if len(recs) != 1:
            raise PnfError("a depth file goes with one landmark file (one camera)")
        recs[0] = load_depth_file(depth_file, recs[0])
    calib = calibration
    if isinstance(calibration, str | Path | bytes):
        calib = load_calibration(calibration)
    return pnf_path_from_recordings(recs, calib, **kwargs)


# --------------------------------------------------------------------------------------------
# Video (needs the mediapipe package and a pose landmarker model file)
# --------------------------------------------------------------------------------------------


def landmarks_from_video(
    video: str | Path,
    model: str | Path,
    *,
    coords: Literal["image", "world"] = "image",
    progress: Callable[[int, int], None] | None = None,
) -> LandmarkRecording:
    """Run MediaPipe's PoseLandmarker (Tasks API, VIDEO mode) over a video file.

    ``model`` is a pose landmarker ``.task`` file (none ships in the mediapipe wheel).
    Untested here: mediapipe is not installed on the project's machines; the pipeline behind
    it is tested from landmark files. ``progress(frame, total)`` is called per frame.
    """
    model, video = Path(model), Path(video)
    if not model.is_file():
        raise PnfError(
            f"pose landmarker model file {model} not found: download a MediaPipe pose "
            "landmarker .task model and pass it with --model"
        )
    if not video.is_file():
        raise PnfError(f"video {video} not found")
    try:
        import mediapipe as mp  # lazy: optional, heavy, absent on CI
    except ImportError:
        raise PnfError(
            "running the pose landmarker needs the 'mediapipe' package, which is not installed "
            "(pip install mediapipe); or export landmarks yourself and use 'phri pnf import'"
        ) from None
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise PnfError(f"{video}: OpenCV cannot open this video")
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    vision = mp.tasks.vision
    options = vision.PoseLandmarkerOptions(
        base_options=mp.tasks.BaseOptions(model_asset_path=str(model)),
        running_mode=vision.RunningMode.VIDEO,
        num_poses=1,
    )
    ts, xyz, vis, det = [], [], [], []
    try:
        with vision.PoseLandmarker.create_from_options(options) as landmarker:
            k = 0
            while True:
                ok, frame = cap.read()
                if not ok:
                    break
                t_ms = int(round(k * 1000.0 / fps))
                image = mp.Image(
                    image_format=mp.ImageFormat.SRGB, data=cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                )
                res = landmarker.detect_for_video(image, t_ms)
                poses = res.pose_world_landmarks if coords == "world" else res.pose_landmarks
                if poses:
                    lm = poses[0]
                    xyz.append([[p.x, p.y, p.z] for p in lm])
                    vis.append([p.visibility for p in lm])
                    det.append(True)
                else:
                    xyz.append(np.full((N_LANDMARKS, 3), np.nan))
                    vis.append(np.zeros(N_LANDMARKS))
                    det.append(False)
                ts.append(t_ms / 1000.0)
                k += 1
                if progress:
                    progress(k, total)
    finally:
        cap.release()
    if not ts:
        raise PnfError(f"{video}: no frames could be read")
    return LandmarkRecording(
        source=str(video),
        sha256="",
        t=np.asarray(ts),
        xyz=np.asarray(xyz, dtype=float),
        visibility=np.asarray(vis, dtype=float),
        detected=np.asarray(det),
        coords=coords,
        image_size=size,
        layout="video",
    )


__all__ = [
    "HIP",
    "LANDMARK_NAMES",
    "N_LANDMARKS",
    "WRIST",
    "CameraIntrinsics",
    "HipRelativeWrist",
    "LandmarkRecording",
    "StereoCalibration",
    "hip_relative_wrist",
    "landmarks_from_video",
    "load_calibration",
    "load_depth_file",
    "load_landmarks",
    "pnf_path_from_landmarks",
    "pnf_path_from_recordings",
    "triangulate",
]
