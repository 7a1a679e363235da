"""The wrist relative to the hip in 3D: triangulated from two calibrated views, back-projected
with depth, or MediaPipe's world coordinates; invisible frames dropped and gaps filled."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from protocols.pnf.settings import (
    MIN_RAW_POINTS,
    PnfError,
)

from .calibration import CameraIntrinsics, StereoCalibration
from .landmark_recording import (
    DEFAULT_MAX_REPROJECTION,
    DEFAULT_VISIBILITY,
    HIP,
    LONG_GAP,
    WRIST,
    Arm,
    LandmarkRecording,
)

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
