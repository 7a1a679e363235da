"""From raw wrist positions to a closed reference path: transform, place, smooth (Savitzky-Golay),
close, resample by arc length, validate (the pipeline of section 4.D)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import ValidationError
from scipy.interpolate import CubicSpline
from scipy.signal import savgol_filter

from data.config import PointsPath, Workspace, format_validation_error

from .settings import (
    DEFAULT_MAX_JUMP,
    DEFAULT_MAX_SPACING,
    DEFAULT_ORDER,
    DEFAULT_POINTS,
    DEFAULT_WINDOW,
    MIN_PATH_LENGTH,
    MIN_RAW_POINTS,
    CameraTransform,
    Placement,
    PnfError,
    SmoothingParams,
    Units,
)
from .wrist_csv import read_wrist_csv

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
