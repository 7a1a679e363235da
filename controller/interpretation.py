"""Human interpretation (section 3.A, eq. 4): force direction, normalized magnitude, mode."""

from __future__ import annotations

import numpy as np

from data.config import InterpretationConfig

from .strategies.base import Interpretation, Mode

MIN_REF_SPEED = 1e-3  # m/s: below this the reference is at rest and gives no direction


class Interpreter:
    """Turns the force and the reference velocity into cos(theta), f_n and assist/resist.

    Inside the deadband (|f| small) or while the reference is at rest the mode of the previous
    tick is kept, so sensor noise and bias do not flip it, and f_n is zero.
    """

    def __init__(self, config: InterpretationConfig) -> None:
        self.config = config
        self.mode: Mode = "assist"

    def reset(self) -> None:
        """Forget the held mode."""
        self.mode = "assist"

    def interpret(self, force: np.ndarray, v_ref: np.ndarray) -> Interpretation:
        """Interpretation of one tick for force f [N] and reference velocity v_r [m/s]."""
        c = self.config
        f_abs = float(np.linalg.norm(force))
        v_abs = float(np.linalg.norm(v_ref))
        if f_abs <= c.force_deadband or v_abs < MIN_REF_SPEED:
            return Interpretation(0.0, 0.0, np.zeros(3), self.mode, False)
        cos_theta = float(np.clip(np.dot(force, v_ref) / (f_abs * v_abs), -1.0, 1.0))
        self.mode = "assist" if cos_theta > 0 else "resist"
        f_n = np.clip((np.abs(force) - c.f_min) / (c.f_max - c.f_min), 0.0, 1.0)
        return Interpretation(cos_theta, abs(cos_theta), f_n, self.mode, True)
