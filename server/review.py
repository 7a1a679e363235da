"""Trial review: a recorded trial read back from its MCAP file for the dashboard's time slider.

The trial is read with :func:`data.trialfiles.reader.read_trial` (the file, not the console's
memory); the charts show the ``window`` seconds up to the slider's time and the 3D scene the
instant at it. Time is trial time [s] (the ``t`` column), from the first recorded frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from data.timeseries import vector
from data.trialfiles.reader import TrialData, read_trial
from ui.plots import SERIES_KEYS
from ui.scene import ScenePose


def _vec(ts: pd.DataFrame, prefix: str) -> np.ndarray:
    return ts[vector(prefix)].to_numpy(dtype=float)


@dataclass
class TrialReview:
    """One recorded trial, ready to scrub."""

    label: str
    data: TrialData
    t: np.ndarray
    series: dict[str, np.ndarray]
    p: np.ndarray
    p_r: np.ndarray
    p_d: np.ndarray
    f: np.ndarray
    assist: np.ndarray
    path: np.ndarray | None
    links: list[tuple[tuple[float, float, float], ...] | None]
    link_poses: list[tuple[tuple[float, ...], ...] | None]

    @classmethod
    def open(cls, path: str | Path, label: str = "") -> TrialReview:
        """Read a finished trial file (TrialFileError names the file when it cannot)."""
        td = read_trial(path)
        ts = td.timeseries
        if len(ts) < 2:
            from data.trialfiles.layout import TrialFileError

            raise TrialFileError(f"{path}: fewer than 2 recorded frames; nothing to review")
        t = ts["t"].to_numpy(dtype=float)
        p, p_r, p_d, f = (_vec(ts, k) for k in ("p", "p_r", "p_d", "f"))
        K, D = _vec(ts, "K"), _vec(ts, "D")
        series = {
            "error": ts["error"].to_numpy(dtype=float),
            "dev": np.linalg.norm(p_r - p_d, axis=1),
            "f_norm": np.linalg.norm(f, axis=1),
            "f_x": f[:, 0],
            "f_y": f[:, 1],
            "f_z": f[:, 2],
            "K_x": K[:, 0],
            "K_y": K[:, 1],
            "K_z": K[:, 2],
            "D_x": D[:, 0],
            "D_y": D[:, 1],
            "D_z": D[:, 2],
            "p_in": ts["p_in"].to_numpy(dtype=float),
            "p_out": ts["p_out"].to_numpy(dtype=float),
        }
        assert set(series) == set(SERIES_KEYS)
        proto = td.trial.get("protocol_config") or {}
        path_pts = None
        pth = proto.get("path") if isinstance(proto, dict) else None
        if isinstance(pth, dict):
            if pth.get("kind") == "line":
                path_pts = np.array([pth["start"], pth["end"]], dtype=float)
            elif pth.get("kind") == "points":
                path_pts = np.asarray(pth["points"], dtype=float)
        assist = ts["assist"].to_numpy(dtype=float) >= 0.5
        by_seq: dict[int, tuple] = {}
        poses_by_seq: dict[int, tuple] = {}
        robot = td.channels.get("/robot/state")
        if robot is not None:
            for m in robot.messages:
                pts = m.data.get("links") or []
                if len(pts) >= 2:
                    by_seq[m.sequence] = tuple(tuple(map(float, q)) for q in pts)
                poses = m.data.get("link_poses") or []
                if poses:
                    poses_by_seq[m.sequence] = tuple(tuple(map(float, q)) for q in poses)
        seqs = [int(s) for s in ts["seq"]] if "seq" in ts else []
        links = [by_seq.get(s) for s in seqs] if seqs else [None] * len(ts)
        link_poses = [poses_by_seq.get(s) for s in seqs] if seqs else [None] * len(ts)
        return cls(
            label or Path(path).name,
            td,
            t,
            series,
            p,
            p_r,
            p_d,
            f,
            assist,
            path_pts,
            links,
            link_poses,
        )

    @property
    def duration(self) -> float:
        """Recorded span of trial time [s]."""
        return float(self.t[-1] - self.t[0])

    @property
    def start(self) -> float:
        """Trial time of the first recorded frame [s]."""
        return float(self.t[0])

    def index(self, t: float) -> int:
        """Row at slider time t (seconds from the first frame)."""
        i = int(np.searchsorted(self.t, self.start + t, side="right")) - 1
        return min(max(i, 0), len(self.t) - 1)

    def pose(self, t: float) -> ScenePose:
        """The scene at slider time t."""
        i = self.index(t)

        def tup(a: np.ndarray) -> tuple[float, float, float]:
            return (float(a[i, 0]), float(a[i, 1]), float(a[i, 2]))

        return ScenePose(
            p=tup(self.p),
            p_r=tup(self.p_r),
            p_d=tup(self.p_d),
            f=tup(self.f),
            assist=bool(self.assist[i]),
            links=self.links[i],
            link_poses=self.link_poses[i],
        )

    def window(self, t: float, seconds: float = 10.0, points: int = 400) -> dict[str, np.ndarray]:
        """Chart data of the `seconds` up to slider time t (trial time on the x axis)."""
        i = self.index(t) + 1
        j = int(np.searchsorted(self.t, self.t[i - 1] - seconds, side="left"))
        j = min(j, max(0, i - 2))
        step = max(1, (i - j) // points)
        sl = slice(j, i, step)
        return {"t": self.t[sl], **{k: v[sl] for k, v in self.series.items()}}

    def summary(self) -> str:
        """One line about the file."""
        tr = self.data.trial
        return (
            f"{tr.get('subject')} {tr.get('session')} run {tr.get('run')}: "
            f"{str(tr.get('strategy', '')).upper()} on {tr.get('protocol')}, "
            f"{len(self.t)} frames, {self.duration:.1f} s, {self.data.gaps} gaps"
        )
