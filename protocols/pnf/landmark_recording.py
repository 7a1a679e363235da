"""MediaPipe Pose landmark recordings: the landmark names, the :class:`LandmarkRecording` every
reader returns, and the checks the readers share (landmark ids, frame times, coordinates)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from protocols.pnf.settings import PnfError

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
#: landmark index by MediaPipe Pose name.
LANDMARK_INDEX = {n: i for i, n in enumerate(LANDMARK_NAMES)}

Coords = Literal["image", "pixel", "world"]
Arm = Literal["left", "right"]

DEFAULT_VISIBILITY = 0.5
DEFAULT_MAX_REPROJECTION = 10.0  # px
#: gaps (dropped frames in a row) longer than this get a warning [s].
LONG_GAP = 0.5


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


def replace_recording(rec: LandmarkRecording, **kw: object) -> LandmarkRecording:
    """A copy of ``rec`` with the fields in ``kw`` replaced."""
    d = dict(rec.__dict__)
    d.update(kw)
    return LandmarkRecording(**d)


def parse_image_size(v: object, what: str) -> tuple[int, int]:
    """(width, height) [px] from a pair of positive whole numbers; ``what`` names it in errors."""
    try:
        w, h = (float(x) for x in np.asarray(v, dtype=float).reshape(2))
    except (TypeError, ValueError):
        raise PnfError(f"{what}: expected (width, height), got {v!r}") from None
    if not (w >= 1 and h >= 1 and w == int(w) and h == int(h)):
        raise PnfError(f"{what}: expected positive whole pixels, got {v!r}")
    return int(w), int(h)


def check_ids(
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


def check_times(t: np.ndarray, labels: Sequence[str]) -> None:
    """Frame times must increase; ``labels`` name the frames in the error."""
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = int(bad[0])
        raise PnfError(
            f"timestamps do not increase: {labels[k + 1]} at {t[k + 1] * 1000:.1f} ms comes "
            f"after {labels[k]} at {t[k] * 1000:.1f} ms"
        )


def check_coordinates(rec: LandmarkRecording) -> None:
    """x/y/z must fit ``rec.coords`` (image 0-1, pixels, world metres), visibility 0-1."""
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
