"""Closed-loop inverse kinematics and the joint P+FF controller (section 2.A).

    dq_d = J^+ (v_d + K_ik x~) + (I - J^+ J) k_n (q_home - q_d),   q_d integrated,
    dq_r = dq_d + K_jc (q_d - q),
with a damped pseudo-inverse whose damping ramps in as the manipulability drops (Nakamura and
Hanafusa), joint limits kept by clamping q_d with a margin, and joint speeds capped uniformly so
the direction of motion is kept.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from data.config import ClikConfig

from .vectors import clip


class KinematicModel(Protocol):
    """What the loop and the CLIK need of a robot model (controller.kinematics.Kinematics
    provides it): limits, home pose, forward kinematics, pose and Jacobian in one pass, the
    joints in space."""

    q_lower: np.ndarray
    q_upper: np.ndarray
    v_max: np.ndarray
    q_home: np.ndarray

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def chain_points(self, q: np.ndarray) -> np.ndarray: ...

    def frame_poses(self, q: np.ndarray, names: Sequence[str]) -> np.ndarray: ...


#: Added to J J^T's diagonal on top of the damping, so that the system stays positive definite.
REGULARIZATION = 1e-10


def damped_solve(
    J: np.ndarray, b: np.ndarray, damping: float, threshold: float, eye: np.ndarray | None = None
) -> np.ndarray:
    """(J J^T + lambda^2 I)^-1 b, lambda growing as the manipulability sqrt(det J J^T) falls
    below threshold (Nakamura and Hanafusa); J^T times it is the damped pseudo-inverse's action.
    ``eye``: the identity of J's row count, if the caller keeps one.

    One LAPACK Cholesky solve (dposv) gives both the solution and, from the factor's diagonal,
    the determinant: numpy's det and solve cost 4 times as much on a 6 x 6 system, most of it
    in their Python wrappers. The determinant is that of J J^T + 1e-10 I, the matrix solved
    when lambda is 0; it exceeds det J J^T by a factor 1 + 1e-10 tr((J J^T)^-1) to first order
    (1 + 1e-6 where J's smallest singular value is 0.01), and lambda depends on it
    continuously."""
    if eye is None:
        eye = np.eye(J.shape[0])
    JJt = J @ J.T
    factor, x, info = lapack.dposv(JJt + REGULARIZATION * eye, b)
    if info != 0:  # not positive definite: only for a J that is not finite
        raise np.linalg.LinAlgError(f"J J^T is not positive definite (LAPACK dposv info {info})")
    w = abs(float(np.multiply.reduce(factor.diagonal())))
    if w < threshold:
        lam2 = damping**2 * (1.0 - w / threshold) ** 2
        factor, x, info = lapack.dposv(JJt + (lam2 + REGULARIZATION) * eye, b)
    solution: np.ndarray = x
    return solution


def damped_pinv(
    J: np.ndarray, damping: float, threshold: float, eye: np.ndarray | None = None
) -> np.ndarray:
    """J^T (J J^T + lambda^2 I)^-1 with lambda as in :func:`damped_solve`.
    ``eye``: the identity of J's row count, if the caller keeps one."""
    if eye is None:
        eye = np.eye(J.shape[0])
    pinv: np.ndarray = J.T @ damped_solve(J, eye, damping, threshold, eye)
    return pinv


def orientation_error(R_d: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rotation vector taking R to R_d, in the base frame [rad] (Pinocchio's SO(3) log)."""
    rotvec: np.ndarray = pin.log3(R_d @ R.T)
    return rotvec


class Clik:
    """Integrates the desired joint configuration q_d and gives the joint velocity command."""

    def __init__(self, model: KinematicModel, config: ClikConfig, q_home: np.ndarray) -> None:
        self.model = model
        self.config = config
        self.q_home = np.asarray(q_home, dtype=float).copy()
        self.q_d = self.q_home.copy()
        margin = config.joint_limit_margin
        self._lo = model.q_lower + margin
        self._hi = model.q_upper - margin
        self._eye_task = np.eye(6)
        self._twist = np.zeros(6)

    def reset(self, q: np.ndarray) -> None:
        """Start from the measured configuration q."""
        self.q_d = np.clip(np.asarray(q, dtype=float), self._lo, self._hi)

    def step(
        self,
        dt: float,
        p_d: np.ndarray,
        R_d: np.ndarray,
        v_d: np.ndarray,
        w_d: np.ndarray,
        q: np.ndarray,
    ) -> np.ndarray:
        """One tick: update q_d toward the desired pose; returns the joint velocity command."""
        c = self.config
        p, R, J = self.model.fk_jacobian(self.q_d)
        twist = self._twist
        twist[:3] = v_d + c.k_ik * (p_d - p)
        twist[3:] = w_d + c.k_ik * orientation_error(R_d, R)
        # J+ twist + (I - J+ J) y = J+ (twist - J y) + y: one solve with a vector instead of
        # the pseudo-inverse and the null-space projector as matrices.
        y = c.null_space_gain * (self.q_home - self.q_d)
        x = damped_solve(J, twist - J @ y, c.damping, c.manipulability_threshold, self._eye_task)
        dq_d = self._cap(J.T @ x + y)
        q_next = self.q_d + dt * dq_d
        clamped = clip(q_next, self._lo, self._hi)
        dq_d = (clamped - self.q_d) / dt
        self.q_d = clamped
        return self._cap(dq_d + c.k_jc * (self.q_d - q))

    def _cap(self, dq: np.ndarray) -> np.ndarray:
        """Scale dq down uniformly so no joint exceeds its speed limit."""
        ratio = float(np.maximum.reduce(np.abs(dq) / self.model.v_max))
        return dq / ratio if ratio > 1.0 else dq
