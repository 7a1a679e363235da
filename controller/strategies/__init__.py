"""Gain-adaptation strategies behind one interface, built by name from a StrategyConfig."""

from __future__ import annotations

from data.config import StrategyConfig

from .base import Gains, Interpretation, Observation, Strategy, StrategyStats


def make_strategy(config: StrategyConfig, realtime: bool = True) -> Strategy:
    """The strategy named in `config` with its validated parameters. ``realtime=False`` (a
    simulated trial) keeps results independent of wall-clock time: MPVA then counts a late
    solve instead of discarding it."""
    if config.name in ("fla", "fha"):
        from .fixed import FixedGains

        return FixedGains(config.name, config.fixed_gains)
    if config.name == "fva":
        from .fuzzy import FuzzyStrategy

        return FuzzyStrategy(config.fuzzy)
    if config.name == "mpva":
        from .mpva import MPVAStrategy

        return MPVAStrategy(config.mpva, enforce_deadline=realtime)
    raise ValueError(f"no strategy {config.name!r}")  # unreachable: StrategyConfig validates it


__all__ = ["Gains", "Interpretation", "Observation", "Strategy", "StrategyStats", "make_strategy"]
