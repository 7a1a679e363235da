"""Formulas the adaptive strategies share: target stiffness (eq. 11), critical damping and the
power balance of a time-varying admittance (eq. 13, in its dimensionally consistent form).

Per translational axis the admittance is ``m δ̈ + D δ̇ + K δ = f`` with δ = p_d − p_r [m] and
f the human's force [N]. With the storage function V = ½ m δ̇² + ½ K δ² (eq. 12),
``V̇ = δ̇ f + ½ δ² K̇ − D δ̇²``: the input power δ̇ f, the storage power ½ δ² K̇ and the
dissipated power D δ̇². The interaction stays passive when the output power
``P_out = ½ δ² K̇ − D δ̇²`` is at most zero.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..admittance import power_terms
from ..vectors import clip
from .base import Interpretation


def target_stiffness(interp: Interpretation, k_min: float, k_max: float) -> np.ndarray:
    """Target stiffness per axis, eq. (11) [N/m].

    assist: ``k_min + ½ δ₁ (1 − φ) f_n``, resist: ``k_max + ½ δ₂ (1 − φ) f_n`` with
    ``δ₁ = k_max − k_min`` and ``δ₂ = −δ₁``; φ = |cos θ| and f_n ∈ [0, 1] per axis come from
    the interpretation. A strong force aligned with the motion (assist, φ → 1) keeps the arm
    compliant (k_min); a strong force opposing it (resist, φ → 1) keeps it stiff (k_max); a
    force across the motion (φ → 0) moves the target halfway in proportion to f_n.
    """
    f_n: NDArray[np.float64] = _unit(interp.force_norm)
    phi = _unit_float(interp.phi)
    delta1 = k_max - k_min
    shift = 0.5 * delta1 * (1.0 - phi) * f_n
    if interp.mode == "assist":
        return k_min + shift
    return k_max - shift


def _unit(x: np.ndarray) -> NDArray[np.float64]:
    """x clipped to [0, 1] (np.clip's arithmetic without its Python wrappers: once a tick)."""
    clipped: NDArray[np.float64] = clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return clipped


def _unit_float(x: float) -> float:
    """x clipped to [0, 1] on floats (NaN stays NaN, as with np.clip)."""
    return min(max(float(x), 0.0), 1.0)


class TargetStiffness:
    """Eq. (11) with its inputs low-passed: φ and f_n pass a first-order filter of time constant
    ``time_constant`` [s] before the target is formed, so the target does not chatter with the
    noise and tremor in the force (the mode itself comes held and debounced from the
    interpretation). ``time_constant = 0`` gives eq. (11) on the raw inputs."""

    def __init__(self, k_min: float, k_max: float, time_constant: float) -> None:
        self.k_min, self.k_max = k_min, k_max
        self.time_constant = time_constant
        self._phi = 0.0
        self._f_n = np.zeros(3)

    def reset(self, interp: Interpretation) -> np.ndarray:
        """Start from this interpretation (no filter history); its target [N/m]."""
        self._phi = _unit_float(interp.phi)
        self._f_n = _unit(interp.force_norm)
        return self._target(interp)

    def update(self, interp: Interpretation, dt: float) -> np.ndarray:
        """The target for this tick's interpretation, dt [s] after the previous one [N/m]."""
        a = 1.0 if self.time_constant <= 0 else dt / (self.time_constant + dt)
        self._phi += a * (_unit_float(interp.phi) - self._phi)
        f_n = _unit(interp.force_norm)
        self._f_n = self._f_n + a * (f_n - self._f_n)
        return self._target(interp)

    def _target(self, interp: Interpretation) -> np.ndarray:
        filtered = Interpretation(
            interp.cos_theta, self._phi, self._f_n.copy(), interp.mode, interp.active
        )
        return target_stiffness(filtered, self.k_min, self.k_max)


def critical_damping(stiffness: np.ndarray | float, mass: float) -> np.ndarray:
    """Critical damping ``2 √(m K)`` [N s/m] for stiffness K [N/m] and virtual mass m [kg]."""
    damping: np.ndarray = 2.0 * np.sqrt(mass * np.maximum(np.asarray(stiffness, dtype=float), 0.0))
    return damping


def output_power(
    deviation: np.ndarray,
    deviation_rate: np.ndarray,
    stiffness_prev: np.ndarray,
    stiffness: np.ndarray,
    damping: np.ndarray,
    dt: float,
) -> float:
    """Output power ``P_out = ½ δᵀ K̇ δ − δ̇ᵀ D δ̇`` of one tick [W], K̇ ≈ (K − K_prev)/dt;
    > 0 means energy injected (the loop's own power_terms, at zero force)."""
    k_dot = (np.asarray(stiffness, dtype=float) - np.asarray(stiffness_prev, dtype=float)) / dt
    zero = np.zeros(3)
    terms = power_terms(1.0, deviation, deviation_rate, zero, stiffness, damping, k_dot)
    return terms.p_out
