"""PNF path import settings: units and limits, the error type, the camera-to-base transform, the
smoothing and placement parameters."""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from data.config import format_validation_error

Units = Literal["m", "cm", "mm"]
UNIT_SCALE: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
UNIT_NAMES = {"m": "metres", "cm": "centimetres", "mm": "millimetres"}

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

TIME_NAMES = {"t", "time", "timestamp", "stamp", "sec", "secs", "seconds", "time_s", "t_s"}
TIME_MS_NAMES = {"t_ms", "time_ms", "timestamp_ms", "stamp_ms"}


#: Camera -> base transform of the shipped D2 sample (protocols/paths/pnf_d2_wrist.csv, made by
#: protocols/pnf/sample_d2.py); the console's PNF panel offers it as its default.
SAMPLE_TRANSFORM: dict[str, list[float]] = {
    "xyz": [2.30, 0.0, 0.64],
    "rpy_deg": [-100.0, 0.0, 90.0],
}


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
        from scipy.spatial.transform import Rotation  # here: loading a protocol needs none

        xyz_a, rpy_a = _vec3(xyz, "xyz"), _vec3(rpy, "rpy")
        R = Rotation.from_euler("xyz", rpy_a, degrees=degrees).as_matrix()
        return cls._make(R, xyz_a)

    @classmethod
    def from_xyz_quat(cls, xyz: Sequence[float], quat_xyzw: Sequence[float]) -> CameraTransform:
        """From the camera position [m] and a unit quaternion ``(x, y, z, w)``."""
        from scipy.spatial.transform import Rotation  # here: loading a protocol needs none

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
        from scipy.spatial.transform import Rotation  # here: loading a protocol needs none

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
