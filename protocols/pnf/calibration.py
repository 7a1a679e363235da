"""Camera calibrations: one camera's intrinsics or a calibrated stereo pair, from YAML/JSON files
(OpenCV's names and common aliases)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from protocols.pnf.settings import (
    PnfError,
)
from protocols.pnf.tables import read_source

from .landmark_recording import parse_image_size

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
    text, name, _ = read_source(source)
    entries = _calib_entries(text, name)
    size_v = _entry(entries, "size")
    if size_v is None and _entry(entries, "width") is not None:
        size_v = (_entry(entries, "width"), _entry(entries, "height"))
    if size_v is None:
        raise PnfError(
            f"{name}: no image_size: give the (width, height) in pixels of the images the "
            "calibration was made for"
        )
    size = parse_image_size(size_v, f"{name}: image_size")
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
