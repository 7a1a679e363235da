"""Periodic reference paths and the reference generator (section 4.B of the paper).

A path is a closed curve p(s), s in [0, 1) one cycle. A straight line is travelled start -> end ->
start with a cosine time law (at rest at both ends); a point path is a periodic cubic spline through
the points, travelled at constant speed along its arc length. The reference runs on the trial clock
("timed", the default) or follows the path point nearest to the end effector ("nearest", only ever
advancing). Either way the reference velocity used to interpret the human's force (eq. 4) is the
one at the path point nearest to the end effector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from data.config import LinePath, PointsPath, ProtocolConfig

if TYPE_CHECKING:
    from scipy.interpolate import CubicSpline

TABLE_SIZE = 2000  # samples of the nearest-point look-up table per cycle
NEAREST_WINDOW = 0.15  # cycles searched around the current phase
TRANSIT_SPEED = 0.1  # m/s, peak-ish speed of the move to the path start while settling
#: Time scale [s] that weighs a velocity mismatch against a position mismatch when the nearest
#: point is sought on the stroke the end effector moves along: a path point whose velocity differs
#: from the end effector's by 0.1 m/s counts as 2 cm further away.
STROKE_TIME = 0.2
#: Tie-break weight [m² per cycle²] of the phase distance to the reference when the nearest point
#: is sought on the reference's stroke: a phase 0.1 cycle away counts as 1 mm further away, which
#: only decides between points at (nearly) the same place.
PHASE_TIE = 1e-4


class ReferencePath:
    """A closed path p(s) with its first and second derivatives in s, s in [0, 1)."""

    def __init__(self, path: LinePath | PointsPath) -> None:
        self.spec = path
        if isinstance(path, LinePath):
            self._a = np.asarray(path.start, dtype=float)
            self._b = np.asarray(path.end, dtype=float)
            self._d = self._b - self._a
            self._spline: CubicSpline | None = None
        else:
            # Imported here: only point paths need scipy, and a line trial's worker process does
            # without its start-up cost.
            from scipy.interpolate import CubicSpline

            pts = np.asarray(path.points, dtype=float)
            closed = np.vstack([pts, pts[:1]])
            seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
            if np.any(seg <= 0):
                raise ValueError("path has repeated consecutive points")
            u = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()
            self._spline = CubicSpline(u, closed, bc_type="periodic")
        s = np.linspace(0.0, 1.0, TABLE_SIZE, endpoint=False)
        self.table_s = s
        if self._spline is None:
            w = 2.0 * math.pi
            self.table_p = self._a + np.outer((1.0 - np.cos(w * s)) / 2.0, self._b - self._a)
            self.table_dp = np.outer(w * np.sin(w * s) / 2.0, self._b - self._a)
        else:
            self.table_p = self._spline(s)
            self.table_dp = self._spline(s, 1)
        # The tables three cycles long (the cycle before, this one, the one after), coordinates
        # as rows, so that the search window around any phase is one contiguous slice of all
        # three coordinates: a view, where gathering the window's indices cost a copy per
        # coordinate and tick.
        self._tiled_s = np.tile(s, 3)
        #: The tiled phases unwrapped (the cycle before runs from -1, the one after to 2).
        self._unwrapped_s = self._tiled_s + np.repeat([-1.0, 0.0, 1.0], TABLE_SIZE)
        self._tiled_p = np.ascontiguousarray(np.tile(self.table_p.T, 3))
        self._tiled_v: dict[float, np.ndarray] = {}

    def position(self, s: float) -> np.ndarray:
        """p(s) [m]."""
        return self.evaluate(s)[0]

    def evaluate(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """p(s), dp/ds, d2p/ds2."""
        s = s % 1.0
        if self._spline is None:
            w = 2.0 * math.pi
            d = self._d
            return (
                self._a + d * (1.0 - math.cos(w * s)) / 2.0,
                d * (w * math.sin(w * s) / 2.0),
                d * (w * w * math.cos(w * s) / 2.0),
            )
        return self._spline(s), self._spline(s, 1), self._spline(s, 2)

    def derivative(self, s: float) -> np.ndarray:
        """dp/ds at s alone (what :meth:`evaluate` gives second, the same numbers)."""
        s = s % 1.0
        if self._spline is None:
            w = 2.0 * math.pi
            dp: np.ndarray = self._d * (w * math.sin(w * s) / 2.0)
            return dp
        tangent: np.ndarray = self._spline(s, 1)
        return tangent

    def nearest(
        self,
        p: np.ndarray,
        s_guess: float,
        window: float = NEAREST_WINDOW,
        velocity: np.ndarray | None = None,
        period: float = 1.0,
    ) -> float:
        """The phase in [s_guess - window, s_guess + window] whose point is nearest to p.

        Where the path passes the same place twice (the two strokes of the back-and-forth line,
        p(s) = p(1 − s)), position alone cannot tell the strokes apart. Ties go to the phase
        nearest s_guess (the reference's own stroke). Given the end effector's ``velocity``
        [m/s] (and the cycle's ``period`` [s]), the point nearest in position and velocity,
        ``|p(s) − p|² + τ² |ṗ(s) − v|²`` (τ = STROKE_TIME), gives the stroke the end effector
        moves along, and of the two strokes the one further along the path is returned: a
        leading hand that has turned the arm before the reference turns is on the next stroke
        already, while a lagging hand that still pulls the arm along the previous stroke after
        the reference turned acts against the reference's new stroke.
        """
        n = len(self.table_s)
        half = int(window * n) + 2
        s_guess = s_guess % 1.0
        if 2 * half + 1 >= n:
            lo, hi = n, 2 * n  # the window covers the whole cycle: one cycle of the tables
            table_s = self._tiled_s[lo:hi]
            ds = (table_s - s_guess + 0.5) % 1.0 - 0.5  # signed phase distance
        else:
            centre = int(round(s_guess * n))
            lo, hi = n + centre - half, n + centre + half + 1
            table_s = self._tiled_s[lo:hi]
            # Signed phase distance: within half a cycle of s_guess the unwrapped phases need
            # no modulo (numpy's float remainder costs 15 times a subtraction here).
            ds = self._unwrapped_s[lo:hi] - s_guess
        # Squared distances summed coordinate by coordinate, ((x² + y²) + z²): numpy's sum over a
        # row of three adds in that order, and a reduction over rows of three costs ≈ 0.1 µs a
        # row. The slice holds a few phases beyond the window on either side: they count as
        # infinitely far.
        # Each coordinate's difference and square in one operation on the (3, window) block.
        sq = self._tiled_p[:, lo:hi] - np.reshape(p, (3, 1))
        sq *= sq
        d2 = (sq[0] + sq[1]) + sq[2]
        d2[np.abs(ds) > window] = np.inf
        i = int((d2 + PHASE_TIE * ds * ds).argmin())  # the method skips np.argmin's wrapper
        if velocity is not None:
            sq = self._path_velocity(period)[:, lo:hi] - np.reshape(velocity, (3, 1))
            sq *= sq
            j = int((d2 + STROKE_TIME**2 * ((sq[0] + sq[1]) + sq[2])).argmin())
            i = max(i, j, key=lambda k: ds[k])
        return float(table_s[i])

    def _path_velocity(self, period: float) -> np.ndarray:
        """The tiled dp/ds table divided by the cycle's period [m/s], (3, 3 × TABLE_SIZE),
        computed once a period (the same division the search made on every tick, so the same
        numbers)."""
        table = self._tiled_v.get(period)
        if table is None:
            tiled = np.tile(self.table_dp.T, 3) / period
            table = self._tiled_v[period] = np.ascontiguousarray(tiled)
        return table

    def nearest_ahead(self, p: np.ndarray, s_now: float, ahead: float) -> float:
        """The phase in [s_now, s_now + ahead] nearest to p, as an unwrapped phase >= s_now."""
        ds = (self.table_s - s_now) % 1.0
        mask = ds <= ahead
        d2 = np.sum((self.table_p[mask] - p) ** 2, axis=1)
        return s_now + float(ds[mask][int(np.argmin(d2))])


@dataclass(frozen=True)
class ReferenceSample:
    """The reference at one tick: position, velocity, acceleration [m, m/s, m/s^2], the path's
    velocity at the point nearest the end effector (for eq. 4), the cycle and the phase name."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    v_nearest: np.ndarray
    cycle: int
    phase: str


def minimum_jerk(x: float) -> tuple[float, float, float]:
    """Minimum-jerk blend 10x^3 - 15x^4 + 6x^5 and its two derivatives, x clipped to [0, 1]."""
    x = min(max(x, 0.0), 1.0)
    return (
        x**3 * (10 - 15 * x + 6 * x * x),
        30 * x * x * (1 - x) ** 2,
        60 * x * (1 - x) * (1 - 2 * x),
    )


class ReferenceGenerator:
    """The reference of a trial: a transit to the path start while settling, then the cycles."""

    def __init__(self, protocol: ProtocolConfig) -> None:
        if protocol.origin != "base":
            raise ValueError(
                f"protocol {protocol.name} is given relative to the robot's home pose: place it "
                "on the arm first (controller.arms.Arm.placement)"
            )
        self.protocol = protocol
        self.path = ReferencePath(protocol.path)
        self.period = protocol.period
        self._start = self.path.position(0.0)
        self._p0 = self._start
        self.settle = protocol.settle
        self._s_unwrapped = 0.0

    def begin(self, p_ee: np.ndarray) -> None:
        """Start a trial from end-effector position p_ee: plan the transit to the path start."""
        self._p0 = np.asarray(p_ee, dtype=float).copy()
        dist = float(np.linalg.norm(self._start - self._p0))
        self.settle = max(self.protocol.settle, 1.875 * dist / TRANSIT_SPEED)
        self._s_unwrapped = 0.0

    @property
    def duration(self) -> float:
        """Settling plus all cycles [s]."""
        return self.settle + self.period * len(self.protocol.cycles)

    def cycle_at(self, t: float) -> tuple[int, str]:
        """Cycle index and phase name at trial time t: settle (-1), a cycle's mode, or hold."""
        if t < self.settle:
            return -1, "settle"
        k = int((t - self.settle) // self.period)
        if k >= len(self.protocol.cycles):
            return len(self.protocol.cycles), "hold"
        return k, self.protocol.cycles[k]

    def timed(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The timed reference at trial time t: p, v, a (the path start before and after)."""
        if t < self.settle:
            x, dx, ddx = minimum_jerk(t / self.settle) if self.settle > 0 else (1.0, 0.0, 0.0)
            d = self._start - self._p0
            T = max(self.settle, 1e-9)
            return self._p0 + d * x, d * dx / T, d * ddx / T**2
        if t >= self.duration:
            return self._start.copy(), np.zeros(3), np.zeros(3)
        s = (t - self.settle) / self.period
        p, dp, ddp = self.path.evaluate(s)
        return p, dp / self.period, ddp / self.period**2

    def sample(self, t: float, p_ee: np.ndarray, v_ee: np.ndarray | None = None) -> ReferenceSample:
        """The reference at trial time t for end-effector position p_ee [m] (and velocity
        v_ee [m/s], which picks the stroke of the nearest point; see ReferencePath.nearest)."""
        cycle, phase = self.cycle_at(t)
        if phase in ("settle", "hold"):
            p, v, a = self.timed(t)
            return ReferenceSample(p, v, a, v.copy(), cycle, phase)
        s_timed = (t - self.settle) / self.period
        if self.protocol.reference_mode == "nearest":
            # Advance at most twice the nominal rate this tick, never backwards.
            ahead = 2.0 * 0.01 / self.period + 1.0 / TABLE_SIZE
            self._s_unwrapped = self.path.nearest_ahead(p_ee, self._s_unwrapped, ahead)
            s = self._s_unwrapped
            if s >= len(self.protocol.cycles):
                p = self._start.copy()
                return ReferenceSample(p, np.zeros(3), np.zeros(3), np.zeros(3), int(s), "hold")
            p, dp, ddp = self.path.evaluate(s)
            v, a = dp / self.period, ddp / self.period**2
            cycle = min(int(s), len(self.protocol.cycles) - 1)
            phase = self.protocol.cycles[cycle]
            return ReferenceSample(p, v, a, v.copy(), cycle, phase)
        p, dp, ddp = self.path.evaluate(s_timed)
        s_near = self.path.nearest(p_ee, s_timed % 1.0, velocity=v_ee, period=self.period)
        v_near = self.path.derivative(s_near) / self.period
        return ReferenceSample(p, dp / self.period, ddp / self.period**2, v_near, cycle, phase)
