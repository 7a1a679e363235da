"""PNF paths from recorded wrist positions: read, transform, smooth, resample, validate.

The pipeline (section 4.D of the paper) turns a recorded wrist trajectory into the closed,
periodic reference path the controller follows:

1. :func:`load_wrist_csv` reads wrist positions in the camera frame (units m, cm or mm);
2. :class:`CameraTransform` maps them into the robot base frame (z up, metres);
3. :class:`Placement` optionally scales the motion about its centre and moves that centre
   (to fit a human's reach into the arm's workspace);
4. a Savitzky-Golay filter (:class:`SmoothingParams`) removes pose-estimation noise;
5. the smoothed trajectory is closed smoothly and resampled into ``N`` points equally spaced
   by arc length (:func:`resample_closed`);
6. the result is validated (finite, enough points, inside the :class:`~data.config.Workspace`,
   no jumps) and returned as a :class:`~data.config.PointsPath` with its provenance.

:func:`build_pnf_path` runs steps 2-6 and is what the console and the CLI call;
:func:`pnf_path_from_file` adds step 1. Every user-facing failure is a :class:`PnfError`
whose message says what is wrong and where. No Zenoh, no viser: numpy, scipy, pydantic only.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from scipy.interpolate import CubicSpline
from scipy.signal import savgol_filter
from scipy.spatial.transform import Rotation

from data.config import ConfigError, PointsPath, Workspace, format_validation_error

Units = Literal["m", "cm", "mm"]
UNIT_SCALE: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_UNIT_NAMES = {"m": "metres", "cm": "centimetres", "mm": "millimetres"}

#: fewest wrist positions a recording must have (a Savitzky-Golay window needs room).
MIN_RAW_POINTS = 20
#: default number of points of the resampled reference path.
DEFAULT_POINTS = 200
#: default Savitzky-Golay window [samples] and polynomial order (1 s at 30 fps).
DEFAULT_WINDOW = 31
DEFAULT_ORDER = 3
#: largest allowed distance between two consecutive raw samples [m] (tracking glitches).
DEFAULT_MAX_JUMP = 0.10
#: largest allowed spacing between two resampled path points [m].
DEFAULT_MAX_SPACING = 0.02
#: shortest path worth following [m].
MIN_PATH_LENGTH = 0.05

_TIME_NAMES = {"t", "time", "timestamp", "stamp", "sec", "secs", "seconds", "time_s", "t_s"}
_TIME_MS_NAMES = {"t_ms", "time_ms", "timestamp_ms", "stamp_ms"}


class PnfError(ValueError):
    """A PNF input or result that cannot be used; the message says what and where."""


# --------------------------------------------------------------------------------------------
# Camera -> base transform
# --------------------------------------------------------------------------------------------

Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = tuple[Finite, Finite, Finite]


class CameraTransform(BaseModel):
    """Rigid transform from the camera frame to the robot base frame: ``p_b = R p_c + t``.

    ``rotation`` is the 3x3 matrix whose columns are the camera axes expressed in the base
    frame; ``translation`` is the camera origin in the base frame [m]. Build one with
    :meth:`from_matrix`, :meth:`from_xyz_rpy`, :meth:`from_xyz_quat` or :meth:`parse`.
    Roll-pitch-yaw are fixed-axis x-y-z angles (ROS convention, ``R = Rz(yaw) Ry(pitch)
    Rx(roll)``); quaternions are ``(x, y, z, w)``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    rotation: tuple[Vec3, Vec3, Vec3] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    translation: Vec3 = (0.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _orthonormal(self) -> CameraTransform:
        R = np.asarray(self.rotation, dtype=float)
        dev = float(np.max(np.abs(R.T @ R - np.eye(3))))
        if dev > 1e-3:
            raise ValueError(
                f"rotation is not orthonormal (R^T R differs from identity by {dev:.3g}); "
                "give a proper rotation matrix"
            )
        if np.linalg.det(R) < 0:
            raise ValueError("rotation has determinant -1 (a reflection, not a rotation)")
        return self

    # -- constructors ---------------------------------------------------------------------

    @classmethod
    def identity(cls) -> CameraTransform:
        """The transform for points already in the base frame."""
        return cls()

    @classmethod
    def from_matrix(cls, matrix: Sequence[Sequence[float]] | np.ndarray) -> CameraTransform:
        """From a 4x4 homogeneous matrix (last row 0 0 0 1) or a 3x4 ``[R | t]``."""
        try:
            m = np.asarray(matrix, dtype=float)
        except (TypeError, ValueError):
            raise PnfError("transform matrix: not a matrix of numbers") from None
        if m.shape not in ((4, 4), (3, 4)):
            raise PnfError(f"transform matrix: expected 4x4 (or 3x4), got shape {m.shape}")
        if not np.all(np.isfinite(m)):
            raise PnfError("transform matrix: contains NaN or infinity")
        if m.shape == (4, 4) and not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
            raise PnfError(f"transform matrix: last row must be 0 0 0 1, got {m[3].tolist()}")
        return cls._make(m[:3, :3], m[:3, 3])

    @classmethod
    def from_xyz_rpy(
        cls, xyz: Sequence[float], rpy: Sequence[float], *, degrees: bool = False
    ) -> CameraTransform:
        """From the camera position [m] and fixed-axis roll, pitch, yaw [rad, or deg]."""
        xyz_a, rpy_a = _vec3(xyz, "xyz"), _vec3(rpy, "rpy")
        R = Rotation.from_euler("xyz", rpy_a, degrees=degrees).as_matrix()
        return cls._make(R, xyz_a)

    @classmethod
    def from_xyz_quat(cls, xyz: Sequence[float], quat_xyzw: Sequence[float]) -> CameraTransform:
        """From the camera position [m] and a unit quaternion ``(x, y, z, w)``."""
        xyz_a = _vec3(xyz, "xyz")
        try:
            q = np.asarray(quat_xyzw, dtype=float).reshape(4)
        except (TypeError, ValueError):
            raise PnfError("quat: expected 4 numbers (x, y, z, w)") from None
        n = float(np.linalg.norm(q))
        if not np.isfinite(n) or abs(n - 1.0) > 1e-2:
            raise PnfError(f"quat: not a unit quaternion (norm {n:.4g}); give (x, y, z, w)")
        return cls._make(Rotation.from_quat(q / n).as_matrix(), xyz_a)

    @classmethod
    def _make(cls, R: np.ndarray, t: np.ndarray) -> CameraTransform:
        try:
            return cls(
                rotation=tuple(tuple(float(v) for v in row) for row in R),
                translation=tuple(float(v) for v in t),
            )
        except ValidationError as exc:
            raise PnfError(format_validation_error(exc, "transform")) from None

    @classmethod
    def parse(cls, spec: object) -> CameraTransform:
        """A transform from a spec: None (identity), a CameraTransform, a 4x4 matrix, a mapping
        or a string.

        Mappings (as read from YAML/JSON) hold one of: ``matrix`` (4x4); ``rotation`` (3x3) and
        ``translation``; ``xyz`` with ``rpy`` [rad], ``rpy_deg`` [deg] or ``quat`` (x,y,z,w).
        Strings are a YAML/JSON file name, or comma-separated numbers: 6
        ``x,y,z,roll,pitch,yaw`` (m, degrees), 7 ``x,y,z,qx,qy,qz,qw`` or 16 (4x4, row-major).
        """
        if spec is None:
            return cls.identity()
        if isinstance(spec, CameraTransform):
            return spec
        if isinstance(spec, Path):
            return cls._from_file(spec)
        if isinstance(spec, str):
            return cls._from_string(spec)
        if isinstance(spec, Mapping):
            return cls._from_mapping(spec)
        if isinstance(spec, np.ndarray | list | tuple):
            return cls.from_matrix(spec)
        raise PnfError(f"transform: cannot use a {type(spec).__name__} as a transform")

    @classmethod
    def _from_string(cls, text: str) -> CameraTransform:
        s = text.strip()
        if re.fullmatch(r"[\s,;+\-0-9.eE]+", s):
            try:
                vals = [float(v) for v in re.split(r"[\s,;]+", s) if v]
            except ValueError:
                raise PnfError(f"transform {text!r}: not a list of numbers") from None
            if len(vals) == 6:
                return cls.from_xyz_rpy(vals[:3], vals[3:], degrees=True)
            if len(vals) == 7:
                return cls.from_xyz_quat(vals[:3], vals[3:])
            if len(vals) == 16:
                return cls.from_matrix(np.reshape(vals, (4, 4)))
            raise PnfError(
                f"transform {text!r}: {len(vals)} numbers; give 6 (x,y,z,roll,pitch,yaw in m "
                "and degrees), 7 (x,y,z,qx,qy,qz,qw) or 16 (4x4 row-major), or a YAML/JSON file"
            )
        return cls._from_file(Path(s))

    @classmethod
    def _from_file(cls, path: Path) -> CameraTransform:
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, ValueError) as exc:  # ValueError: undecodable, or a NUL in the name
            raise PnfError(f"transform file {path}: cannot read: {exc}") from None
        try:
            raw = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise PnfError(f"transform file {path}: not valid YAML/JSON: {exc}") from None
        except RecursionError:
            raise PnfError(f"transform file {path}: not valid YAML/JSON: too deep") from None
        if (
            isinstance(raw, Mapping)
            and "transform" in raw
            and isinstance(raw["transform"], Mapping)
        ):
            raw = raw["transform"]
        try:
            return cls.parse(raw)
        except PnfError as exc:
            raise PnfError(f"transform file {path}: {exc}") from None

    @classmethod
    def _from_mapping(cls, spec: Mapping) -> CameraTransform:
        keys = set(spec)
        if "matrix" in keys:
            return cls.from_matrix(spec["matrix"])
        if "rotation" in keys:
            return cls.from_matrix(
                np.column_stack(
                    [
                        _mat3(spec["rotation"]),
                        _vec3(spec.get("translation", spec.get("xyz", (0, 0, 0))), "translation"),
                    ]
                )
            )
        if "xyz" in keys or keys & {"rpy", "rpy_deg", "quat", "quat_xyzw"}:
            xyz = spec.get("xyz", (0.0, 0.0, 0.0))
            if "rpy" in keys:
                return cls.from_xyz_rpy(xyz, spec["rpy"])
            if "rpy_deg" in keys:
                return cls.from_xyz_rpy(xyz, spec["rpy_deg"], degrees=True)
            if "quat" in keys or "quat_xyzw" in keys:
                return cls.from_xyz_quat(xyz, spec.get("quat", spec.get("quat_xyzw")))
            return cls.from_xyz_rpy(xyz, (0.0, 0.0, 0.0))
        raise PnfError(
            f"transform: unknown keys {sorted(map(str, keys))}; use 'matrix', "
            "'rotation'+'translation', or 'xyz' with 'rpy', 'rpy_deg' or 'quat'"
        )

    # -- use ------------------------------------------------------------------------------

    @property
    def R(self) -> np.ndarray:  # noqa: N802 (the math name)
        """Rotation matrix (camera axes as columns, in the base frame)."""
        return np.asarray(self.rotation, dtype=float)

    @property
    def t(self) -> np.ndarray:
        """Camera origin in the base frame [m]."""
        return np.asarray(self.translation, dtype=float)

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix."""
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = self.R, self.t
        return m

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map (n, 3) camera-frame points [m] into the base frame."""
        return np.asarray(points, dtype=float) @ self.R.T + self.t

    def rotate(self, vectors: np.ndarray) -> np.ndarray:
        """Rotate (n, 3) camera-frame vectors (no translation)."""
        return np.asarray(vectors, dtype=float) @ self.R.T

    def describe(self) -> dict[str, list[float]]:
        """Human-readable form for provenance: xyz [m], rpy_deg and the 4x4 matrix."""
        rpy = Rotation.from_matrix(self.R).as_euler("xyz", degrees=True)
        return {
            "xyz": [round(float(v), 6) for v in self.t],
            "rpy_deg": [round(float(v), 4) for v in rpy],
            "matrix": [[round(float(v), 9) for v in row] for row in self.matrix()],
        }


def _vec3(v: object, name: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise PnfError(f"{name}: expected 3 numbers, got {v!r}") from None
    if not np.all(np.isfinite(a)):
        raise PnfError(f"{name}: contains NaN or infinity")
    return a


def _mat3(v: object) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float).reshape(3, 3)
    except (TypeError, ValueError):
        raise PnfError("rotation: expected a 3x3 matrix") from None
    return a


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------


class _Params(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SmoothingParams(_Params):
    """Savitzky-Golay smoothing: a polynomial of ``order`` fit over ``window`` samples."""

    window: int = Field(DEFAULT_WINDOW, ge=3, le=1001, description="window length [samples], odd")
    order: int = Field(DEFAULT_ORDER, ge=0, le=10, description="polynomial order, below window")

    @model_validator(mode="after")
    def _check(self) -> SmoothingParams:
        if self.window % 2 == 0:
            raise ValueError(f"window ({self.window}) must be odd")
        if self.order >= self.window:
            raise ValueError(f"order ({self.order}) must be below the window ({self.window})")
        return self

    @classmethod
    def make(cls, window: int = DEFAULT_WINDOW, order: int = DEFAULT_ORDER) -> SmoothingParams:
        """Validated parameters; a bad value raises :class:`PnfError` naming it."""
        try:
            return cls(window=window, order=order)
        except ValidationError as exc:
            raise PnfError(format_validation_error(exc, "smoothing")) from None


class Placement(_Params):
    """Fit a recorded motion into the arm's workspace (base frame, after the transform).

    The motion is scaled by ``scale`` about its centre (the middle of its bounding box), or to
    a largest extent of ``fit_extent`` metres, and its centre is moved to ``target_center``
    (kept where it is when not given). The identity by default.
    """

    scale: float = Field(1.0, gt=0.05, le=10.0, allow_inf_nan=False, description="scale factor")
    fit_extent: float | None = Field(
        None, gt=0.02, le=1.5, allow_inf_nan=False, description="scale to this largest extent [m]"
    )
    target_center: Vec3 | None = Field(None, description="centre of the path, base frame [m]")

    @model_validator(mode="after")
    def _exclusive(self) -> Placement:
        if self.fit_extent is not None and self.scale != 1.0:
            raise ValueError("give either scale or fit_extent, not both")
        return self

    @classmethod
    def make(
        cls,
        scale: float = 1.0,
        fit_extent: float | None = None,
        target_center: Sequence[float] | None = None,
    ) -> Placement:
        """Validated placement; a bad value raises :class:`PnfError` naming it."""
        try:
            return cls(
                scale=scale,
                fit_extent=fit_extent,
                target_center=None if target_center is None else tuple(target_center),
            )
        except ValidationError as exc:
            raise PnfError(format_validation_error(exc, "placement")) from None

    @property
    def is_identity(self) -> bool:
        """Whether the placement leaves the points unchanged."""
        return self.scale == 1.0 and self.fit_extent is None and self.target_center is None

    def apply(self, points: np.ndarray) -> tuple[np.ndarray, float]:
        """Placed points and the scale factor used."""
        lo, hi = points.min(axis=0), points.max(axis=0)
        c = (lo + hi) / 2.0
        scale = self.scale
        if self.fit_extent is not None:
            extent = float(np.max(hi - lo))
            if extent <= 1e-9:
                raise PnfError("placement: the motion has no extent to fit")
            scale = self.fit_extent / extent
        target = c if self.target_center is None else np.asarray(self.target_center)
        return target + scale * (points - c), scale


# --------------------------------------------------------------------------------------------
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


def _read_source(src: str | Path | bytes) -> tuple[str, str, str]:
    """(text, name, sha256) of a path, bytes or text. A str with a newline or comma is text."""
    if isinstance(src, bytes | bytearray):
        data, name = bytes(src), "<upload>"
    elif isinstance(src, str) and ("\n" in src or "," in src):
        data, name = src.encode("utf-8", errors="surrogatepass"), "<text>"
    elif isinstance(src, str | Path):
        path = Path(src)
        name = str(path)
        try:
            data = path.read_bytes()
        except (OSError, ValueError) as exc:
            raise PnfError(
                f"{name}: cannot read: {getattr(exc, 'strerror', None) or exc}"
            ) from None
    else:
        raise PnfError(f"cannot read wrist positions from a {type(src).__name__}")
    digest = hashlib.sha256(data).hexdigest()
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise PnfError(f"{name}: not a UTF-8 text file") from None
    return text, name, digest


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _axis_of(name: str) -> str | None:
    """'x' for names like x, X, x_m, wrist_x, wrist.x, 'x [mm]'; else None."""
    base = re.sub(r"[\[(].*?[\])]", "", name.lower()).strip()
    tokens = [t for t in re.split(r"[\s_.\-/:]+", base) if t]
    if not tokens:
        return None
    for cand in (tokens[-1], tokens[0]):
        if cand in ("x", "y", "z"):
            return cand
    return None


#: Column separators, strongest first. Where ';' or a tab separates the columns, a ',' can only
#: be a decimal mark (spreadsheets in many locales export '0,12;0,34'), so they win over ','.
#: Hand-written rather than csv.Sniffer or pandas' sep=None: both choose ',' for a header-less
#: '0,12;0,34;1,90' file and neither notices a decimal comma; reading one line at a time also
#: keeps the line numbers that every error message names.
_SEPARATORS = (";", "\t", ",")
_SEPARATOR_NAMES = {";": "';'", "\t": "tabs", ",": "','", None: "spaces"}
_COMMA_NUMBER = re.compile(r"[+-]?(?:\d+,\d*|,\d+)(?:[eE][+-]?\d+)?")
_POINT_NUMBER = re.compile(r"[+-]?(?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?")
#: digits with separators and signs only: a data line, not a header of column names.
_NUMBERISH = re.compile(r"[\s\d.,;:|+\-eE]*\d[\s\d.,;:|+\-eE]*")


@dataclass(frozen=True)
class Table:
    """A delimited text file split into cells: ``rows`` are (1-based line number, cells) of the
    non-blank, non-comment lines; numbers written with a decimal comma are given with a point.
    """

    rows: list[tuple[int, list[str]]]
    separator: str | None  #: ';', tab or ','; None: runs of white space
    decimal_comma: bool  #: the file writes its numbers with ',' as the decimal mark
    first_line: int  #: the line the separator was taken from

    @property
    def layout(self) -> str:
        """How the file was read, for messages: "line 1 separates its columns with ';'"."""
        if self.separator is None and self.rows and len(self.rows[0][1]) == 1:
            return (
                f"line {self.first_line} is one column: no separator (',', ';', tab or space) "
                "was found in it"
            )
        mark = " (numbers with a decimal comma)" if self.decimal_comma else ""
        return (
            f"line {self.first_line} separates its columns with "
            f"{_SEPARATOR_NAMES[self.separator]}{mark}"
        )

    def column_count_hint(self, got: int, want: int, cells: Sequence[str] = ()) -> str:
        """What to say after "line N has `got` values, the header has `want`" (``cells``: the
        line's)."""
        hint = f"; {self.layout}"
        other = next(
            (d for d in _SEPARATORS if d != self.separator and any(d in c for c in cells)), None
        )
        if other is not None and other != ",":
            hint += f", but this line holds {_SEPARATOR_NAMES[other]}: separate every line alike"
        elif self.separator == "," and got > want:
            hint += (
                ": if the numbers use ',' as their decimal mark, separate the columns with ';' "
                "or tabs"
            )
        return hint


def _sniff_separator(first: str) -> str | None:
    sep = next((d for d in _SEPARATORS if d in first), None)
    tokens = first.split()
    if sep == "," and len(tokens) > 1 and all(_COMMA_NUMBER.fullmatch(t) for t in tokens):
        return None  # '0,12 0,34 1,90': spaces separate, ',' is the decimal mark
    return sep


def split_table(text: str, name: str = "<text>") -> Table:
    """Split delimited text (',', ';', tab or white space; '#' comments and blank lines skipped)
    into a :class:`Table`. The separator is the first of ';', tab, ',' found on the first line;
    a number with a decimal comma ('0,5') is read as '0.5' (where ',' separates the columns,
    only a quoted cell can hold one). A file mixing '0.5' and '0,5' is refused
    (:class:`PnfError` naming both lines)."""
    lines = text.splitlines()
    first_no, first = next(
        (
            (i, ln)
            for i, ln in enumerate(lines, 1)
            if ln.strip() and not ln.lstrip().startswith("#")
        ),
        (0, ""),
    )
    delim = _sniff_separator(first.strip())
    rows: list[tuple[int, list[str]]] = []
    comma_at: tuple[int, str] | None = None
    point_at: tuple[int, str] | None = None
    for i, line in enumerate(lines, start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if delim is None:
            cells = s.split()
        else:
            # csv handles quoted cells; one line at a time keeps the line numbers exact.
            try:
                cells = next(csv.reader(io.StringIO(s), delimiter=delim))
            except (csv.Error, StopIteration):
                raise PnfError(f"{name}: line {i}: cannot split into columns") from None
        cells = [c.strip().strip('"').strip("'").strip() for c in cells]
        for j, c in enumerate(cells):
            if _COMMA_NUMBER.fullmatch(c):
                comma_at = comma_at or (i, c)
                cells[j] = c.replace(",", ".")
            elif point_at is None and _POINT_NUMBER.fullmatch(c):
                point_at = (i, c)
        rows.append((i, cells))
    if comma_at and point_at:
        where = (
            f"line {comma_at[0]} has {comma_at[1]!r} and {point_at[1]!r}"
            if comma_at[0] == point_at[0]
            else f"line {comma_at[0]} has {comma_at[1]!r}, line {point_at[0]} has {point_at[1]!r}"
        )
        raise PnfError(
            f"{name}: mixed decimal marks: {where}; write every number with the same decimal mark"
        )
    return Table(
        rows=rows, separator=delim, decimal_comma=comma_at is not None, first_line=first_no
    )


def looks_like_data(cells: Sequence[str]) -> bool:
    """Whether a would-be header row holds only numbers and separators (no column names)."""
    filled = [c for c in cells if c]
    return bool(filled) and all(_NUMBERISH.fullmatch(c) for c in filled)


def number_hint(cell: str) -> str:
    """A hint for a cell that is not a number: a stray separator or thousands separators."""
    for sep in (";", "\t"):
        if sep in cell:
            what = "a tab" if sep == "\t" else f"a {sep!r}"
            return (
                f" (it holds {what}: does this line separate its columns differently from the "
                "first line?)"
            )
    if re.fullmatch(r"[+-]?\d{1,3}(?:[.,]\d{3})+(?:[.,]\d+)?", cell):
        return " (write numbers without thousands separators, e.g. 1234.5)"
    return ""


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
    text, name, digest = _read_source(source)
    table = split_table(text, name)
    rows = table.rows
    if not rows:
        raise PnfError(f"{name}: no data (the file is empty or holds only comments)")

    first_line, first = rows[0]
    has_header = any(c and not _is_number(c) for c in first)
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
    expect_xyz = f"a position in {_UNIT_NAMES[units]}"
    expect_t = f"a time in {'milliseconds' if t_label in _TIME_MS_NAMES else 'seconds'}"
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
        if t_label in _TIME_MS_NAMES:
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
        if h in _TIME_NAMES or h in _TIME_MS_NAMES:
            t_idx = i if t_idx is None else t_idx
            continue
        a = _axis_of(h)
        if a:
            axes[a].append(i)
    for a, found_a in axes.items():
        if not found_a:
            raise PnfError(
                f"{name}: no {a} column in the header (line {first_line}: "
                f"{', '.join(header)}; {table.layout}); name the columns t,x,y,z or x,y,z, or "
                "choose them with columns="
            )
        if len(found_a) > 1:
            raise PnfError(
                f"{name}: several columns look like {a}: "
                f"{', '.join(header[i] for i in found_a)}; choose with columns="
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
    names = _UNIT_NAMES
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
# Smoothing and resampling
# --------------------------------------------------------------------------------------------


def smooth(points: np.ndarray, params: SmoothingParams, *, closed: bool = False) -> np.ndarray:
    """Savitzky-Golay smoothing of an (n, 3) trajectory along time.

    ``closed`` wraps the filter around (for a recording that ends where it starts); else the
    edges are fit by polynomial (scipy's ``mode='interp'``). The window must not exceed n.
    """
    n = len(points)
    if params.window > n:
        raise PnfError(
            f"smoothing window ({params.window} samples) is longer than the recording "
            f"({n} samples); use a window of at most {n if n % 2 else n - 1}"
        )
    mode = "wrap" if closed else "interp"
    return savgol_filter(points, params.window, params.order, axis=0, mode=mode)


def _drop_repeats(points: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    """Remove consecutive points closer than eps [m] (an arc-length parameter needs motion)."""
    keep = np.ones(len(points), dtype=bool)
    last = points[0]
    for i in range(1, len(points)):
        if np.linalg.norm(points[i] - last) < eps:
            keep[i] = False
        else:
            last = points[i]
    return points[keep]


def close_loop(points: np.ndarray, blend: float = 0.25) -> tuple[np.ndarray, float]:
    """Bend the end of an open trajectory onto its start; returns (closed points, gap [m]).

    The offset ``p_0 - p_end`` is added with a smoothstep weight rising from 0 to 1 over the
    last ``blend`` fraction of the arc length, so the path meets its start without a kink at
    the blend's beginning. The returned points no longer repeat the start at the end.
    """
    gap = float(np.linalg.norm(points[-1] - points[0]))
    if gap < 1e-7:
        return points[:-1].copy(), gap
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    L = s[-1]
    u = np.clip((s - (1.0 - blend) * L) / (blend * L), 0.0, 1.0)
    w = u * u * (3.0 - 2.0 * u)
    out = points + w[:, None] * (points[0] - points[-1])
    return out[:-1], gap


def resample_closed(points: np.ndarray, n: int) -> np.ndarray:
    """Resample a closed loop (last point joined back to the first) into n points equally
    spaced by arc length, through a periodic cubic spline (C2 everywhere, also at the joint).

    The first output point is the first input point.
    """
    pts = _drop_repeats(np.asarray(points, dtype=float))
    if len(pts) > 1 and np.linalg.norm(pts[-1] - pts[0]) < 1e-7:
        pts = pts[:-1]
    if len(pts) < 4:
        raise PnfError("the path has fewer than 4 distinct points; it cannot be resampled")
    loop = np.vstack([pts, pts[:1]])
    chord = np.linalg.norm(np.diff(loop, axis=0), axis=1)
    u = np.concatenate([[0.0], np.cumsum(chord)])
    spline = CubicSpline(u, loop, bc_type="periodic", axis=0)
    # Arc length of the spline itself (not of the chords), on a dense sampling.
    m = max(20 * n, 10 * len(pts))
    ud = np.linspace(0.0, u[-1], m + 1)
    pd = spline(ud)
    sd = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pd, axis=0), axis=1))])
    target = np.arange(n) * (sd[-1] / n)
    return spline(np.interp(target, sd, ud))


# --------------------------------------------------------------------------------------------
# The pipeline
# --------------------------------------------------------------------------------------------


@dataclass
class PnfReport:
    """What the pipeline did, with counts and warnings (for the console and the CLI)."""

    n_input: int  #: samples given
    n_kept: int  #: samples used after removing repeats
    n_points: int  #: points of the resampled path
    length: float  #: path length [m]
    spacing: float  #: distance between consecutive path points [m]
    closing_gap: float  #: distance from the recording's last to its first sample [m]
    max_raw_jump: float  #: largest step between two raw samples [m]
    residual_rms: float  #: RMS distance raw -> smoothed [m]
    smoothing: str  #: e.g. "savgol window 31 order 3 (wrap)"
    scale: float  #: placement scale used
    bbox_min: tuple[float, float, float]
    bbox_max: tuple[float, float, float]
    center: tuple[float, float, float]
    min_radius: float  #: closest approach to the workspace centre (shoulder) [m]
    max_radius: float  #: farthest point from the workspace centre [m]
    warnings: list[str] = field(default_factory=list)
    extra: dict[str, object] = field(default_factory=dict)  #: source-specific counts

    def summary(self) -> str:
        """A few lines a user can read."""
        f = lambda v: "(" + ", ".join(f"{c:.3f}" for c in v) + ")"  # noqa: E731
        lines = [f"{k}: {v}" for k, v in self.extra.items() if not isinstance(v, dict | list)]
        lines += [
            f"samples: {self.n_input} in, {self.n_kept} used",
            f"smoothing: {self.smoothing}; raw-to-smoothed RMS {self.residual_rms * 1000:.1f} mm",
            f"path: {self.n_points} points, length {self.length:.3f} m, "
            f"spacing {self.spacing * 1000:.1f} mm, closing gap {self.closing_gap * 1000:.1f} mm",
            f"extent: {f(self.bbox_min)} .. {f(self.bbox_max)} m, centre {f(self.center)} m",
            f"distance from shoulder: {self.min_radius:.3f} .. {self.max_radius:.3f} m",
        ]
        if self.scale != 1.0:
            lines.append(f"placement scale: {self.scale:.3f}")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    def as_dict(self) -> dict[str, object]:
        """Plain types, for YAML provenance."""
        d = {k: v for k, v in self.__dict__.items() if k != "extra"}
        for k in (
            "length",
            "spacing",
            "closing_gap",
            "max_raw_jump",
            "residual_rms",
            "scale",
            "min_radius",
            "max_radius",
        ):
            d[k] = round(float(d[k]), 6)
        for k in ("bbox_min", "bbox_max", "center"):
            d[k] = [round(float(c), 6) for c in d[k]]
        d.update(self.extra)
        return d


@dataclass
class PnfResult:
    """The pipeline's output: raw and smoothed samples (base frame), the path and a report."""

    raw: np.ndarray  #: (n, 3) samples in the base frame after placement [m]
    smoothed: np.ndarray  #: (n, 3) smoothed samples [m]
    resampled: np.ndarray  #: (N, 3) the path points [m]
    path: PointsPath
    report: PnfReport
    params: dict[str, object]  #: parameters used, for provenance


def build_pnf_path(
    raw_points: np.ndarray,
    transform: CameraTransform | None = None,
    smoothing: SmoothingParams | None = None,
    resample_n: int = DEFAULT_POINTS,
    workspace: Workspace | None = None,
    *,
    placement: Placement | None = None,
    max_jump: float = DEFAULT_MAX_JUMP,
    max_spacing: float = DEFAULT_MAX_SPACING,
    source: str = "",
    sample_names: Sequence[str] | None = None,
    extra_report: Mapping[str, object] | None = None,
) -> PnfResult:
    """Camera-frame wrist samples [m] -> validated closed :class:`PointsPath` in the base frame.

    Steps: ``transform`` (None: the points are in the base frame already), ``placement``
    (None: unchanged), raw jump check (> ``max_jump`` m between consecutive samples is an
    error), Savitzky-Golay ``smoothing`` (None: the defaults, window 31, order 3; wrapped when
    the recording returns to its start), smooth loop closure, resampling into ``resample_n``
    points equally spaced by arc length, then validation: finite, at least 8 points, spacing
    at most ``max_spacing`` m, every point inside ``workspace``. ``source`` is the provenance
    text stored in the path; ``sample_names`` (e.g. "line 12") name samples in errors.
    """
    transform = transform or CameraTransform.identity()
    smoothing = smoothing or SmoothingParams()
    workspace = workspace or Workspace()
    placement = placement or Placement()
    warnings: list[str] = []

    try:
        pts = np.asarray(raw_points, dtype=float)
    except (TypeError, ValueError):
        raise PnfError("wrist positions: not an array of numbers") from None
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise PnfError(f"wrist positions: expected an (n, 3) array, got shape {pts.shape}")
    n_in = len(pts)
    if n_in < MIN_RAW_POINTS:
        raise PnfError(f"only {n_in} wrist positions; at least {MIN_RAW_POINTS} are needed")
    bad = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
    if bad.size:
        raise PnfError(f"{_name(sample_names, int(bad[0]))} is not finite (NaN or infinity)")
    if not isinstance(resample_n, int) or not 8 <= resample_n <= 5000:
        raise PnfError(f"points: {resample_n!r}; the path needs between 8 and 5000 points")

    base = transform.apply(pts)
    base, scale = placement.apply(base)

    steps = np.linalg.norm(np.diff(base, axis=0), axis=1)
    max_raw_jump = float(steps.max()) if steps.size else 0.0
    if max_raw_jump > max_jump:
        k = int(np.argmax(steps))
        raise PnfError(
            f"the wrist jumps {max_raw_jump:.3f} m from {_name(sample_names, k)} to "
            f"{_name(sample_names, k + 1)} (limit {max_jump} m): a tracking glitch? "
            "remove it or raise the jump limit"
        )

    moving = steps[steps > 1e-9]
    median_step = float(np.median(moving)) if moving.size else 0.0
    gap = float(np.linalg.norm(base[-1] - base[0]))
    closed = median_step > 0 and gap <= 3.0 * median_step
    smoothed = smooth(base, smoothing, closed=closed)
    residual = float(np.sqrt(np.mean(np.sum((smoothed - base) ** 2, axis=1))))

    open_path = _drop_repeats(smoothed)
    n_kept = len(open_path)
    seg = np.linalg.norm(np.diff(open_path, axis=0), axis=1)
    if seg.sum() < MIN_PATH_LENGTH:
        raise PnfError(
            f"the smoothed path is only {seg.sum() * 1000:.1f} mm long; at least "
            f"{MIN_PATH_LENGTH * 1000:.0f} mm of motion is needed"
        )
    loop, closing_gap = close_loop(open_path)
    if closing_gap > 0.02:
        warnings.append(
            f"the recording ends {closing_gap:.3f} m from where it starts; its last quarter "
            "was bent toward the start to close the loop"
        )
    resampled = resample_closed(loop, resample_n)
    if not np.all(np.isfinite(resampled)):
        raise PnfError("resampling produced non-finite points (degenerate path)")

    ring = np.vstack([resampled, resampled[:1]])
    gaps = np.linalg.norm(np.diff(ring, axis=0), axis=1)
    length = float(gaps.sum())
    spacing = float(gaps.max())
    if spacing > max_spacing:
        need = math.ceil(length / max_spacing)
        raise PnfError(
            f"{resample_n} points are {spacing * 1000:.1f} mm apart on this "
            f"{length:.2f} m path (limit {max_spacing * 1000:.0f} mm); use at least {need} points"
        )

    centre = np.asarray(workspace.center)
    radius = np.linalg.norm(resampled - centre, axis=1)
    outside = [i for i, p in enumerate(resampled) if not workspace.contains(tuple(p))]
    if outside:
        i = outside[0]
        p = resampled[i]
        why = (
            f"z {p[2]:.3f} m is below the floor {workspace.min_z} m"
            if p[2] < workspace.min_z
            else f"{radius[i]:.3f} m from the shoulder, allowed {workspace.min_radius}-"
            f"{workspace.max_radius} m"
        )
        raise PnfError(
            f"the path leaves the robot workspace: {len(outside)} of {resample_n} points are "
            f"outside, first point {i} at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m ({why}); "
            f"path spans {radius.min():.3f}-{radius.max():.3f} m from the shoulder and z "
            f"{resampled[:, 2].min():.3f}-{resampled[:, 2].max():.3f} m. Check the transform "
            "and units, or scale/move the path (scale, fit extent, target centre)"
        )

    lo, hi = resampled.min(axis=0), resampled.max(axis=0)
    try:
        path = PointsPath(points=[tuple(map(float, p)) for p in resampled], source=source)
    except ValidationError as exc:
        raise PnfError(format_validation_error(exc, "path")) from None
    report = PnfReport(
        n_input=n_in,
        n_kept=n_kept,
        n_points=resample_n,
        length=length,
        spacing=spacing,
        closing_gap=closing_gap,
        max_raw_jump=max_raw_jump,
        residual_rms=residual,
        smoothing=f"savgol window {smoothing.window} order {smoothing.order} "
        f"({'wrap' if closed else 'interp'})",
        scale=scale,
        bbox_min=tuple(float(v) for v in lo),
        bbox_max=tuple(float(v) for v in hi),
        center=tuple(float(v) for v in (lo + hi) / 2),
        min_radius=float(radius.min()),
        max_radius=float(radius.max()),
        warnings=warnings,
        extra=dict(extra_report or {}),
    )
    params: dict[str, object] = {
        "transform": transform.describe(),
        "placement": placement.model_dump(),
        "smoothing": smoothing.model_dump(),
        "points": resample_n,
        "max_jump_m": max_jump,
        "max_spacing_m": max_spacing,
        "workspace": workspace.model_dump(),
    }
    return PnfResult(
        raw=base, smoothed=smoothed, resampled=resampled, path=path, report=report, params=params
    )


def _name(names: Sequence[str] | None, i: int) -> str:
    if names is not None and 0 <= i < len(names):
        return names[i]
    return f"sample {i}"


def source_text(
    inputs: str,
    transform: CameraTransform,
    smoothing: SmoothingParams,
    counts: str,
    placement: Placement | None,
) -> str:
    """A path's ``source`` line: what was read, the transform, the smoothing, the counts and
    the placement (when it changes the points)."""
    d = transform.describe()
    text = (
        f"{inputs}; transform xyz={d['xyz']} rpy_deg={d['rpy_deg']}; "
        f"savgol {smoothing.window}/{smoothing.order}; {counts}"
    )
    if placement is not None and not placement.is_identity:
        text += f"; placement {placement.model_dump(exclude_none=True)}"
    return text


def pnf_path_from_file(
    csv_file: str | Path | bytes,
    transform: CameraTransform | object = None,
    *,
    units: Units = "m",
    columns: Sequence[str | int] | None = None,
    window: int = DEFAULT_WINDOW,
    order: int = DEFAULT_ORDER,
    points: int = DEFAULT_POINTS,
    workspace: Workspace | None = None,
    placement: Placement | None = None,
    max_jump: float = DEFAULT_MAX_JUMP,
    name: str | None = None,
) -> PnfResult:
    """Wrist CSV (path, bytes or text) -> :class:`PnfResult`: read, then :func:`build_pnf_path`.

    ``transform`` is anything :meth:`CameraTransform.parse` accepts. ``name`` replaces the
    file name in provenance and messages (e.g. an uploaded file's name).
    """
    tf = CameraTransform.parse(transform)
    smoothing = SmoothingParams.make(window, order)
    wrist = read_wrist_csv(csv_file, units=units, columns=columns)
    label = name or (Path(wrist.source).name if not wrist.source.startswith("<") else wrist.source)
    src = source_text(
        f"pnf csv {label} sha256:{wrist.sha256[:12]}; units {units}",
        tf,
        smoothing,
        f"{len(wrist.points)} samples -> {points} points",
        placement,
    )
    try:
        result = build_pnf_path(
            wrist.points,
            tf,
            smoothing,
            points,
            workspace,
            placement=placement,
            max_jump=max_jump,
            source=src,
            sample_names=[f"line {ln}" for ln in wrist.lines],
            extra_report={"file": label, "rows": len(wrist.points)},
        )
    except PnfError as exc:
        raise PnfError(f"{label}: {exc}") from None
    result.params.update(
        {
            "inputs": [{"file": label, "sha256": wrist.sha256, "kind": "wrist csv"}],
            "units": units,
            "columns": list(wrist.columns),
        }
    )
    return result


# --------------------------------------------------------------------------------------------
# Path files
# --------------------------------------------------------------------------------------------


def path_file_text(result: PnfResult, *, tool: str = "protocols.pnf") -> str:
    """A protocol path file: ``path`` (a PointsPath: kind, source, points) and ``provenance``
    (tool, time, inputs with sha256, parameters, counts, warnings)."""
    provenance = {
        "tool": tool,
        "created": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "parameters": {k: v for k, v in result.params.items() if k != "inputs"},
        "inputs": result.params.get("inputs", []),
        "report": result.report.as_dict(),
    }
    lines = [
        "# PNF reference path (closed, one lap per cycle), robot base frame, metres.",
        "# Written by the PNF pipeline; 'path' validates as data.config.PointsPath.",
        "path:",
        "  kind: points",
        f"  source: {_yaml_scalar(result.path.source)}",
        "  points:",
    ]
    lines += [f"    - [{p[0]:.5f}, {p[1]:.5f}, {p[2]:.5f}]" for p in result.resampled]
    prov = yaml.safe_dump({"provenance": _plain(provenance)}, sort_keys=False, width=100)
    return "\n".join(lines) + "\n" + prov


def save_path_file(result: PnfResult, out: str | Path, *, tool: str = "protocols.pnf") -> Path:
    """Write :func:`path_file_text` to ``out`` (parent folders made); returns the path."""
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(path_file_text(result, tool=tool), encoding="utf-8")
    except OSError as exc:
        raise PnfError(f"{out}: cannot write: {exc.strerror or exc}") from None
    return out


def load_path_file(path: str | Path, workspace: Workspace | None = None) -> PointsPath:
    """Read a path file written by :func:`save_path_file` (or a bare PointsPath mapping) and
    check every point against ``workspace``."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:  # ValueError: undecodable, or a NUL in the name
        raise PnfError(f"{path}: cannot read: {exc}") from None
    except yaml.YAMLError as exc:
        raise PnfError(f"{path}: not valid YAML: {exc}") from None
    except RecursionError:
        raise PnfError(f"{path}: not valid YAML: nested too deeply") from None
    if isinstance(raw, Mapping) and "path" in raw:
        raw = raw["path"]
    try:
        pp = PointsPath.model_validate(raw)
    except ValidationError as exc:
        raise PnfError(format_validation_error(exc, str(path))) from None
    ws = workspace or Workspace()
    for i, p in enumerate(pp.points):
        if not ws.contains(p):
            raise PnfError(f"{path}: point {i} {p} lies outside the workspace")
    return pp


def _yaml_scalar(s: str) -> str:
    return yaml.safe_dump(s, default_style='"', width=10_000).strip().removesuffix("...").strip()


def _plain(obj: object) -> object:
    """numpy scalars/arrays and tuples -> plain Python for yaml.safe_dump."""
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


__all__ = [
    "ConfigError",
    "CameraTransform",
    "PnfError",
    "PnfReport",
    "PnfResult",
    "Placement",
    "SmoothingParams",
    "WristCsv",
    "build_pnf_path",
    "close_loop",
    "load_path_file",
    "load_wrist_csv",
    "path_file_text",
    "pnf_path_from_file",
    "read_wrist_csv",
    "resample_closed",
    "save_path_file",
    "smooth",
    "source_text",
    "split_table",
]
