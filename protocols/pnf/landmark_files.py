"""MediaPipe Pose landmark files (CSV long or wide, JSON): read by the layout's reader,
validated, with errors naming the file, line and field."""

from __future__ import annotations

import math
from pathlib import Path

from protocols.pnf.settings import PnfError
from protocols.pnf.tables import read_source

from .landmark_csv import parse_csv
from .landmark_json import parse_json
from .landmark_recording import (
    Coords,
    LandmarkRecording,
    check_coordinates,
    parse_image_size,
    replace_recording,
)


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
            rec = parse_json(text, label, coords, fps)
        else:
            rec = parse_csv(text, label, coords, fps)
    except PnfError as exc:
        msg = str(exc)
        raise PnfError(msg if msg.startswith(label) else f"{label}: {msg}") from None
    if image_size is not None:
        rec = replace_recording(
            rec, image_size=parse_image_size(image_size, f"{label}: image size")
        )
    rec = replace_recording(rec, sha256=digest)
    check_coordinates(rec)
    return rec
