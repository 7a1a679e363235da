"""Run every strategy on every virtual subject, in parallel, on the trial runner's engine."""

from __future__ import annotations

from collections.abc import Callable

import pandas as pd

from data.config import ProtocolConfig, StrategyConfig, SubjectParams

from .runner import Engine, TrialOutcome, TrialSpec, run_trials


def run_study(
    protocol: ProtocolConfig,
    strategies: list[StrategyConfig],
    subjects: list[SubjectParams],
    workers: int | None = None,
    ft_noise_std: float = 0.0,
    progress: Callable[[str], None] | None = None,
    engine: Engine | None = None,
    robot: str = "jaco2",
    on_trial: Callable[[tuple[str, str, int], pd.DataFrame], None] | None = None,
) -> tuple[dict[tuple[str, str, int], pd.DataFrame], dict[tuple[str, str], tuple[int, int]]]:
    """Simulate each (subject, strategy) once; returns the time series keyed (subject, strategy,
    run=1) and the strategy fallback counters (failed, late) per (subject, strategy).
    `progress(label)` and `on_trial(key, frame)` are called in this process as each trial
    finishes (so its output can be written while the others still run). Runs on `engine`
    (default: a local pool of `workers` processes, all cores when None), on `robot` (a name or
    description file)."""
    engine = engine or Engine(workers=workers or 0)
    specs = [
        TrialSpec(protocol, s, subj, ft_noise_std, robot=robot)
        for subj in subjects
        for s in strategies
    ]

    def report(outcome: TrialOutcome) -> None:
        if on_trial is not None:
            on_trial((outcome.spec.subject.name, outcome.spec.strategy.name, 1), outcome.frame)
        if progress is not None:
            progress(f"{outcome.spec.subject.name} {outcome.spec.strategy.name}")

    outcomes = run_trials(specs, engine, on_result=report)
    trials: dict[tuple[str, str, int], pd.DataFrame] = {
        (o.spec.subject.name, o.spec.strategy.name, 1): o.frame for o in outcomes
    }
    fallbacks: dict[tuple[str, str], tuple[int, int]] = {
        (o.spec.subject.name, o.spec.strategy.name): (o.failures, o.late) for o in outcomes
    }
    return trials, fallbacks
