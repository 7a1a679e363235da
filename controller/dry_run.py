"""The dry run of a protocol's path: with nobody holding the handle, the arm travels the way a
trial would take it (the transit to the path start, then one cycle of the path), slowed so that
the end effector never exceeds :data:`SPEED`, and measures on the way how far it strayed from
the reference, the force on the handle and its closest approach to a joint limit.

It tells the experimenter, before the first subject, that the path is reachable at speed
without a singularity or a joint limit, and that nothing (a cable, the table, a bystander)
touches the handle along it. The controller runs it only on a confirmed request (the
`dry_run` command, idle only). A force above :data:`MAX_FORCE` ends it with a safety hold:
someone or something touched the handle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from data.config import ProtocolConfig
from data.dry_run import DryRunResult
from data.wire.records import now_ns

from .reference import ReferenceGenerator

SPEED = 0.05  # m/s: the highest end-effector speed of the path in a dry run
MAX_FORCE = 10.0  # N on the handle (after the tare) that ends a dry run
SETTLE = 1.0  # s: the shortest transit to the path start


def peak_speed(reference: ReferenceGenerator) -> float:
    """The highest speed [m/s] of one cycle of the path at the protocol's period."""
    path = reference.path
    return float(np.linalg.norm(path.table_dp, axis=1).max()) / reference.period


@dataclass
class PathRehearsal:
    """One dry run from end-effector position `p_start` [m] along `protocol` (placed on the
    arm), one tick at a time: :meth:`step` gives the reference to track and records what the
    tick measured; `done` once the cycle is over; :meth:`result` then (or when it ends early)."""

    protocol: ProtocolConfig
    p_start: np.ndarray
    q_lower: np.ndarray
    q_upper: np.ndarray
    speed: float = SPEED
    t: float = 0.0
    max_error: float = 0.0
    max_force: float = 0.0
    max_speed: float = 0.0
    min_joint_margin: float = float("inf")
    closest_joint: int = 0
    _reference: ReferenceGenerator = field(init=False)
    scale: float = field(init=False)

    def __post_init__(self) -> None:
        nominal = ReferenceGenerator(self.protocol)
        self.scale = min(1.0, self.speed / max(peak_speed(nominal), 1e-9))
        # The minimum-jerk transit to the path start peaks at 1.875 distance / time.
        start = nominal.path.position(0.0)
        distance = float(np.linalg.norm(start - np.asarray(self.p_start, dtype=float)))
        # One cycle of the path, its period stretched: the same curve, the same time law, slower.
        slow = self.protocol.model_copy(
            update={
                "period": self.protocol.period / self.scale,
                "cycles": self.protocol.cycles[:1],
                "settle": max(SETTLE, 1.875 * distance / self.speed),
            }
        )
        self._reference = ReferenceGenerator(slow)
        self._reference.begin(np.asarray(self.p_start, dtype=float))

    @property
    def duration(self) -> float:
        """How long the dry run takes [s]."""
        return self._reference.duration

    @property
    def done(self) -> bool:
        """Whether the cycle is over."""
        return self.t >= self.duration

    @property
    def progress(self) -> str:
        """Where the dry run is, for the operator."""
        return f"{min(self.t, self.duration):.0f} of {self.duration:.0f} s"

    def plan(self) -> str:
        """What the arm will do, for the experimenter to confirm."""
        return (
            f"the arm travels to the start of {self.protocol.name}'s path and once along it, "
            f"slowed to {self.scale * 100:.0f} % of its speed (at most {self.speed:g} m/s, "
            f"about {self.duration:.0f} s), with nobody holding the handle; a force above "
            f"{MAX_FORCE:g} N on the handle holds the arm"
        )

    def step(
        self, dt: float, p: np.ndarray, force: np.ndarray, q: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Record this tick's measured position `p` [m], force on the handle `force` [N] and
        joints `q`, advance, and return the reference position and velocity to track."""
        p_r, v_r, _ = self._reference.timed(self.t)
        self.max_error = max(self.max_error, float(np.linalg.norm(p_r - p)))
        self.max_force = max(self.max_force, float(np.linalg.norm(force)))
        margins = np.minimum(q - self.q_lower, self.q_upper - q)
        j = int(margins.argmin())
        if margins[j] < self.min_joint_margin:
            self.min_joint_margin, self.closest_joint = float(margins[j]), j + 1
        self.t += dt
        p_next, v_next, _ = self._reference.timed(self.t)
        self.max_speed = max(self.max_speed, float(np.linalg.norm(v_next)))
        return p_next, v_next

    @property
    def end_point(self) -> np.ndarray:
        """Where the dry run leaves the end effector: the path start [m]."""
        return self._reference.timed(self.duration)[0]

    @property
    def touched(self) -> bool:
        """Whether the force on the handle went above MAX_FORCE."""
        return self.max_force > MAX_FORCE

    def result(self, reason: str = "") -> DryRunResult:
        """What was measured (`reason`: why it ended early; empty when it went the whole way)."""
        return DryRunResult(
            protocol=self.protocol.name,
            completed=not reason,
            reason=reason,
            duration=self.t,
            speed_scale=self.scale,
            max_speed=self.max_speed,
            max_error=self.max_error,
            max_force=self.max_force,
            min_joint_margin=self.min_joint_margin if np.isfinite(self.min_joint_margin) else 0.0,
            closest_joint=self.closest_joint,
            t_ns=now_ns(),
        )
