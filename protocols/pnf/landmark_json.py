"""Landmark JSON files: a ``frames`` list (or a bare list of frames) of MediaPipe Pose
landmarks, with optional ``fps``, ``coordinates`` and image size."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping

import numpy as np

from protocols.pnf.settings import PnfError

from .landmark_recording import (
    N_LANDMARKS,
    Coords,
    LandmarkRecording,
    check_times,
    landmark_label,
    parse_image_size,
)


def parse_json(
    text: str, label: str, coords: Coords | None, fps: float | None
) -> LandmarkRecording:
    """A landmark JSON file's recording; ``coords`` and ``fps`` override the file's own."""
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
    check_times(t, labels)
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
