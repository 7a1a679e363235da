"""Is a protocol's path reachable on this arm? Inverse kinematics along the whole path.

Before a trial starts, :func:`check_path` samples the path, solves the inverse kinematics of each
point in turn (each from the previous solution, the first from the home pose) with the handle's
orientation at home and every joint ``joint_margin`` inside its limits,
and refuses a path that leaves the workspace or that the arm cannot reach so. The error names the
first such point and by how much it misses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

from data.config import (
    ConfigError,
    LinePath,
    ProtocolConfig,
    Workspace,
    format_validation_error,
)

from .clik import KinematicModel, damped_pinv, orientation_error
from .safety import SafetyLimits

#: m: a point counts as reached when the grasp point comes this close; 1 cm is below what the
#: admittance itself lets the arm deviate in a trial (RMSE 1.7-6 cm in the study), and lets the
#: Jaco-2 follow the shipped PNF path, whose top needs its wrist (joint 6) at its bound (3 mm).
POSITION_TOLERANCE = 0.01
ORIENTATION_TOLERANCE = 0.05  # rad (3°: the rotational admittance yields that to 1 N m)
#: rad kept from every joint limit along the path: twice the distance at which the safety
#: monitor holds the arm (SafetyLimits' joint_margin). Between it and the CLIK's own margin
#: (0.05 rad) the CLIK clamps the joint and the others make up for it.
JOINT_MARGIN = 2 * SafetyLimits().joint_margin
SAMPLES = 41  # points along the path


class ReachError(ConfigError):
    """A path the arm cannot follow; the message names the first bad point."""


@dataclass(frozen=True)
class IkResult:
    """An inverse kinematics solution: joints [rad], position [m] and orientation [rad] errors."""

    q: np.ndarray
    position_error: float
    orientation_error: float


def solve_ik(
    kin: KinematicModel,
    p: np.ndarray,
    R: np.ndarray,
    q0: np.ndarray,
    *,
    iterations: int = 200,
    posture: np.ndarray | None = None,
    margin: float = 0.0,
) -> IkResult:
    """Damped least squares from q0 to the pose (p [m], R), joints kept `margin` [rad] inside
    their limits (the other joints make up for one held at its bound where the arm is
    redundant); the null space pulls toward ``posture`` (default q0)."""
    lo, hi = kin.q_lower + margin, kin.q_upper - margin
    q = np.clip(np.asarray(q0, dtype=float), lo, hi)
    rest = q.copy() if posture is None else np.asarray(posture, dtype=float)
    eye6, eyen = np.eye(6), np.eye(q.size)
    for _ in range(iterations):
        p_q, R_q, J = kin.fk_jacobian(q)
        err = np.concatenate([p - p_q, orientation_error(R, R_q)])
        if np.linalg.norm(err[:3]) < 1e-5 and np.linalg.norm(err[3:]) < 1e-4:
            break
        J_pinv = damped_pinv(J, 0.05, 0.02, eye6)
        dq = J_pinv @ err + (eyen - J_pinv @ J) @ (0.1 * (rest - q))
        step = float(np.max(np.abs(dq)))
        if step > 0.2:
            dq *= 0.2 / step
        q = np.clip(q + dq, lo, hi)
    p_q, R_q = kin.fk(q)
    return IkResult(
        q, float(np.linalg.norm(p - p_q)), float(np.linalg.norm(orientation_error(R, R_q)))
    )


def path_points(protocol: ProtocolConfig, samples: int = SAMPLES) -> np.ndarray:
    """Points along the protocol's path in order [m], shape (n, 3)."""
    path = protocol.path
    if isinstance(path, LinePath):
        s = np.linspace(0.0, 1.0, samples)[:, None]
        start, end = np.asarray(path.start, dtype=float), np.asarray(path.end, dtype=float)
        line: np.ndarray = start + s * (end - start)
        return line
    pts = np.asarray(path.points, dtype=float)
    closed = np.vstack([pts, pts[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    at = np.linspace(0.0, arc[-1], max(samples, len(pts)), endpoint=False)
    return np.column_stack([np.interp(at, arc, closed[:, k]) for k in range(3)])


def _outside(workspace: Workspace, p: np.ndarray) -> float:
    r = float(np.linalg.norm(p - np.asarray(workspace.center)))
    return max(
        workspace.min_radius - r, r - workspace.max_radius, workspace.min_z - float(p[2]), 0.0
    )


def check_path(
    kin: KinematicModel,
    protocol: ProtocolConfig,
    robot: str,
    *,
    workspace: Workspace | None = None,
    joint_margin: float = JOINT_MARGIN,
    samples: int = SAMPLES,
) -> list[np.ndarray]:
    """The joint configurations along the path; ReachError at the first point outside the
    workspace (default the protocol's) or out of reach with the handle's home orientation and
    every joint joint_margin [rad] inside its limits."""
    ws = workspace or protocol.workspace
    _, R_home = kin.fk(kin.q_home)
    q = kin.q_home.copy()
    solutions = []
    lo, hi = kin.q_lower + joint_margin, kin.q_upper - joint_margin
    for i, p in enumerate(path_points(protocol, samples)):
        point = tuple(round(float(c), 3) for c in p)
        where = f"protocol {protocol.name} on {robot}: path point {i} {point} m"
        out = _outside(ws, p)
        if out > 0:
            raise ReachError(f"{where} lies {out:.3f} m outside the workspace")
        result = solve_ik(kin, p, R_home, q, posture=kin.q_home, margin=joint_margin)
        gap = np.minimum(result.q - lo, hi - result.q)
        j = int(np.argmin(gap))
        held = f" (joint {j + 1} held at its bound)" if gap[j] < 1e-6 else ""
        if result.position_error > POSITION_TOLERANCE:
            raise ReachError(
                f"{where} is out of reach by {result.position_error:.3f} m with every joint "
                f"{joint_margin:g} rad inside its limits{held}"
            )
        if result.orientation_error > ORIENTATION_TOLERANCE:
            raise ReachError(
                f"{where} is reachable only {result.orientation_error:.3f} rad off the "
                f"handle's orientation with every joint {joint_margin:g} rad inside its "
                f"limits{held}"
            )
        q = result.q
        solutions.append(q.copy())
    return solutions


@dataclass
class Placement:
    """Places protocols on one arm and checks them (its own kinematics, so it may run off the
    loop thread): ``home_point`` [m] and ``workspace`` are the arm's."""

    robot: str
    home_point: tuple[float, float, float]
    workspace: Workspace
    kinematics: KinematicModel

    def place(self, protocol: ProtocolConfig) -> ProtocolConfig:
        """The protocol in the arm's base frame, checked along its whole path; ReachError (a
        ConfigError) names the first point that is out of the workspace or out of reach."""
        try:
            placed = protocol.placed_at(self.home_point, self.workspace)
        except ValidationError as exc:  # a placed point outside the arm's workspace
            # Name the first sampled point outside, as for the other checks.
            anywhere = Workspace(min_radius=0.0, max_radius=1e3, min_z=-1e3)
            check_path(
                self.kinematics,
                protocol.placed_at(self.home_point, anywhere),
                self.robot,
                workspace=self.workspace,
            )
            where = f"protocol {protocol.name} on {self.robot}"
            raise ReachError(format_validation_error(exc, where)) from None
        check_path(self.kinematics, placed, self.robot)
        return placed
