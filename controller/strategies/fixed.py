"""Fixed-gain admittance: FLA (low gains) and FHA (high gains), the paper's baselines."""

from __future__ import annotations

import time

from data.config import FixedGainsParams

from .base import Gains, Observation, Strategy, StrategyStats


class FixedGains(Strategy):
    """Constant stiffness and damping on every axis."""

    def __init__(self, name: str, params: FixedGainsParams) -> None:
        super().__init__()
        self.name = name
        self.params = params
        self._gains = Gains.uniform(params.stiffness, params.damping)

    def reset(self, observation: Observation) -> Gains:
        """The fixed gains; counters start over."""
        self.stats = StrategyStats()
        return self._gains

    def update(self, observation: Observation) -> Gains:
        """The fixed gains, timed like any other update."""
        t0 = time.perf_counter()
        gains = self._gains
        self.stats.updates += 1
        self.stats.last_compute_time = time.perf_counter() - t0
        return gains
