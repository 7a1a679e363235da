"""Variable admittance (section 2.B, eqs. 2-3) and its passivity terms (eqs. 12-13).

Per translational axis, with the deviation delta = p_d - p_r and the human's force f on the handle:
    m * delta'' + D * delta' + K * delta = f
which is eq. (2) with x~ = p_r - p_d = -delta and h = -f (the wrench on the human); every quadratic
term (storage, powers) is the same in either sign. The rotation keeps constant gains and is driven
by the measured torque only when `use_torques` is on (the paper assumes a rigid grasp: mu = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from data.config import AdmittanceConfig


@dataclass(frozen=True)
class PowerTerms:
    """Power balance of the admittance at one tick [W, J]: dV/dt = p_in + p_out."""

    p_in: float
    p_store: float
    p_diss: float
    p_out: float
    storage: float


def power_terms(
    mass: float,
    deviation: np.ndarray,
    rate: np.ndarray,
    force: np.ndarray,
    stiffness: np.ndarray,
    damping: np.ndarray,
    stiffness_rate: np.ndarray,
) -> PowerTerms:
    """Input (v~'f), storage (1/2 x~' dK x~), dissipated (v~' D v~), output power and V (eq. 12)."""
    # On floats: these are output-only figures (no gain depends on them), and numpy's calls on
    # 3-vectors cost ten times the arithmetic.
    dx, dy, dz = deviation.tolist()
    wx, wy, wz = rate.tolist()
    fx, fy, fz = force.tolist()
    kx, ky, kz = stiffness.tolist()
    bx, by, bz = damping.tolist()
    sx, sy, sz = stiffness_rate.tolist()
    p_in = wx * fx + wy * fy + wz * fz
    dev2 = (dx * dx, dy * dy, dz * dz)
    p_store = 0.5 * (sx * dev2[0] + sy * dev2[1] + sz * dev2[2])
    p_diss = bx * wx * wx + by * wy * wy + bz * wz * wz
    storage = 0.5 * mass * (wx * wx + wy * wy + wz * wz) + 0.5 * (
        kx * dev2[0] + ky * dev2[1] + kz * dev2[2]
    )
    return PowerTerms(p_in, p_store, p_diss, p_store - p_diss, storage)


class Admittance:
    """The admittance state (translation and rotation) integrated at the loop rate."""

    def __init__(self, config: AdmittanceConfig) -> None:
        self.config = config
        self.deviation = np.zeros(3)
        self.rate = np.zeros(3)
        self.rot_deviation = np.zeros(3)  # rotation vector of o_r^-1 * o_d [rad]
        self.rot_rate = np.zeros(3)

    def reset(self) -> None:
        """At rest on the reference."""
        self.deviation[:] = 0.0
        self.rate[:] = 0.0
        self.rot_deviation[:] = 0.0
        self.rot_rate[:] = 0.0

    def step(
        self,
        dt: float,
        force: np.ndarray,
        torque: np.ndarray,
        stiffness: np.ndarray,
        damping: np.ndarray,
    ) -> np.ndarray:
        """Integrate one tick; returns the deviation acceleration [m/s^2].

        Semi-implicit Euler with the damping taken implicitly (at the new rate), so that any
        damping is stable at the loop period: the hold ramps it to thousands of N s/m, where an
        explicit step (dt D / m > 2) would diverge.
        """
        c = self.config
        new_rate = (self.rate + dt * (force - stiffness * self.deviation) / c.mass) / (
            1.0 + dt * damping / c.mass
        )
        acc = (new_rate - self.rate) / dt
        self.rate = new_rate
        self.deviation = self.deviation + dt * self.rate
        n = math.sqrt(self.deviation.dot(self.deviation))  # np.linalg.norm's formula
        if n > c.max_deviation:
            # Hold the deviation on the cap and drop the outward part of its rate.
            u = self.deviation / n
            self.deviation = u * c.max_deviation
            self.rate = self.rate - u * max(0.0, float(np.dot(self.rate, u)))
        if not c.use_torques and self.rotation_at_rest:
            return acc  # a rotation at rest with no torque on it stays at rest, exactly
        mu = torque if c.use_torques else 0.0
        self.rot_rate = (
            self.rot_rate + dt * (mu - c.rot_stiffness * self.rot_deviation) / c.rot_inertia
        ) / (1.0 + dt * c.rot_damping / c.rot_inertia)
        self.rot_deviation = self.rot_deviation + dt * self.rot_rate
        return acc

    @property
    def rotation_at_rest(self) -> bool:
        """Whether the rotational deviation and its rate are both zero (the desired
        orientation is the reference's)."""
        return not (self.rot_deviation.any() or self.rot_rate.any())

    def desired_orientation(self, reference: np.ndarray) -> np.ndarray:
        """o_d = o_r * exp(rotation deviation), rotation matrices (Pinocchio's SO(3) exp)."""
        if not self.rot_deviation.any():
            return reference.copy()  # exp(0) = I: the reference itself, exactly
        o_d: np.ndarray = reference @ pin.exp3(self.rot_deviation)
        return o_d
