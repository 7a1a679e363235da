"""Human interpretation (section 3.A, eq. 4): force direction, normalized magnitude, mode."""

from __future__ import annotations

import numpy as np

from data.config import InterpretationConfig

from .strategies.base import Interpretation, Mode
from .vectors import clip, norm

#: Reference speed [m/s] below which the path gives no direction at all (cos θ is 0).
REST_SPEED = 1e-6


class Interpreter:
    """Turns the force and the reference velocity into cos(theta), f_n and assist/resist.

    The mode changes only on a decisive tick: the reference point moves faster than
    ``min_reference_speed`` and the force along the path, |f · v̂_r|, exceeds
    ``decision_force``.
    Otherwise the mode of the previous tick is held, so that neither sensor noise and the hand's
    bias across the path nor the turnarounds of a back-and-forth path (where the reference is
    nearly at rest and a leading hand reverses its force first) flip it. Inside the deadband
    (|f| small) cos θ and f_n are zero. A change of mode also needs ``mode_dwell`` seconds of
    decisive ticks that all call for it: a brief reversal of the force (a hand adjusting its
    grip, a tremor) does not switch the mode and step the target stiffness.
    """

    def __init__(self, config: InterpretationConfig, dt: float = 0.01) -> None:
        self.config = config
        self.dt = dt
        self.mode: Mode = "assist"
        self._pending = 0.0  # time of consecutive decisive ticks that called for the other mode

    def reset(self) -> None:
        """Forget the held mode."""
        self.mode = "assist"
        self._pending = 0.0

    def interpret(
        self, force: np.ndarray, v_ref: np.ndarray, v_now: np.ndarray | None = None
    ) -> Interpretation:
        """Interpretation of one tick for force f [N] and reference velocity v_r [m/s] (at the
        path point nearest the end effector, which gives the direction). ``v_now`` [m/s], the
        velocity of the reference point itself (default: v_r), must exceed
        ``min_reference_speed`` for a decisive tick: while the reference turns, the path near a
        lagging or leading arm still moves, and while it starts off, the path near a lagging arm
        is still slow."""
        c = self.config
        v_now = v_ref if v_now is None else v_now
        v_now_abs = norm(v_now)
        f_abs = norm(force)
        v_abs = norm(v_ref)
        if f_abs <= c.force_deadband or v_abs < REST_SPEED:
            return Interpretation(0.0, 0.0, np.zeros(3), self.mode, False)
        along = float(force.dot(v_ref)) / v_abs  # force along the path [N]
        cos_theta = min(max(along / f_abs, -1.0), 1.0)
        moving = v_now_abs >= c.min_reference_speed
        if moving and abs(along) > c.decision_force:
            candidate: Mode = "assist" if cos_theta > 0 else "resist"
            if candidate == self.mode:
                self._pending = 0.0
            else:
                self._pending += self.dt
                if self._pending >= c.mode_dwell - 1e-9:
                    self.mode, self._pending = candidate, 0.0
        f_n = clip((np.abs(force) - c.f_min) / (c.f_max - c.f_min), 0.0, 1.0)
        return Interpretation(cos_theta, abs(cos_theta), f_n, self.mode, True)
