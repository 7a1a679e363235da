"""PNF paths from landmark recordings (or a video through MediaPipe's landmarker): the wrist
relative to the hip into the same pipeline as wrist CSVs."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from data.config import Workspace
from protocols.pnf.build import PnfResult, build_pnf_path, source_text
from protocols.pnf.settings import (
    DEFAULT_MAX_JUMP,
    DEFAULT_ORDER,
    DEFAULT_POINTS,
    DEFAULT_WINDOW,
    CameraTransform,
    Placement,
    PnfError,
    SmoothingParams,
)

from .calibration import CameraIntrinsics, StereoCalibration, load_calibration
from .landmark_depth import load_depth_file
from .landmark_files import load_landmarks
from .landmark_recording import (
    DEFAULT_MAX_REPROJECTION,
    DEFAULT_VISIBILITY,
    HIP,
    LANDMARK_NAMES,
    N_LANDMARKS,
    WRIST,
    Arm,
    Coords,
    LandmarkRecording,
)
from .wrist_3d import HipRelativeWrist, hip_relative_wrist, triangulate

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
