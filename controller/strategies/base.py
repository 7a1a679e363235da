"""The gain-adaptation interface every strategy (FLA, FHA, FVA, MPVA) implements."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Literal

import numpy as np

Mode = Literal["assist", "resist"]


@dataclass(frozen=True)
class Interpretation:
    """Human interpretation of one tick (eq. 4).

    cos_theta: direction of the force relative to the reference velocity, in [-1, 1]
    (0 when the force is inside the deadband or the reference is at rest).
    phi: |cos_theta|. force_norm: per-axis normalized force magnitude f_n in [0, 1].
    mode: assist (cos > 0) or resist (cos <= 0); held from the previous tick inside the deadband.
    active: whether |f| exceeded the deadband this tick.
    """

    cos_theta: float
    phi: float
    force_norm: np.ndarray
    mode: Mode
    active: bool


@dataclass(frozen=True)
class Observation:
    """What a strategy sees each tick. Vectors are per translational axis (x, y, z), SI units.

    deviation: p_d - p_r [m] (the paper's x~ with opposite sign; quadratic terms are equal).
    deviation_rate: v_d - v_r [m/s]. force: the human's force on the handle, tared [N].
    """

    t: float
    dt: float
    deviation: np.ndarray
    deviation_rate: np.ndarray
    force: np.ndarray
    v_ref: np.ndarray
    interpretation: Interpretation
    mass: float


@dataclass(frozen=True)
class Gains:
    """Translational admittance gains per axis: stiffness K_k [N/m], damping K_d [N s/m]."""

    stiffness: np.ndarray
    damping: np.ndarray

    @staticmethod
    def uniform(stiffness: float, damping: float) -> Gains:
        """Same gains on all three axes."""
        return Gains(np.full(3, float(stiffness)), np.full(3, float(damping)))


@dataclass
class StrategyStats:
    """Counters a strategy keeps: updates, failed or late solves, compute time of the last one."""

    updates: int = 0
    failures: int = 0
    late: int = 0
    last_compute_time: float = 0.0


class Strategy(ABC):
    """Adapts the translational stiffness and damping once per loop tick."""

    name: str = ""

    def __init__(self) -> None:
        self.stats = StrategyStats()
        #: The target stiffness K_t [N/m] per axis the strategy steers toward (eq. 11), for
        #: strategies that have one (MPVA); None for the others.
        self.last_target: np.ndarray | None = None

    @abstractmethod
    def reset(self, observation: Observation) -> Gains:
        """Start a trial: forget history and return the initial gains."""

    @abstractmethod
    def update(self, observation: Observation) -> Gains:
        """Gains to apply this tick."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release resources (worker threads, solvers); default: nothing to release."""
