"""Run every strategy on every virtual subject, in parallel worker processes."""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed

import pandas as pd

from data.config import ProtocolConfig, StrategyConfig, SubjectParams

from .simulation import run_trial


def _one(
    job: tuple[ProtocolConfig, StrategyConfig, SubjectParams, float],
) -> tuple[str, str, pd.DataFrame, int, int]:
    protocol, strategy, subject, noise = job
    result = run_trial(protocol, strategy, subject, ft_noise_std=noise)
    return subject.name, strategy.name, result.frame, result.stats.failures, result.stats.late


def run_study(
    protocol: ProtocolConfig,
    strategies: list[StrategyConfig],
    subjects: list[SubjectParams],
    workers: int | None = None,
    ft_noise_std: float = 0.0,
    progress: Callable[[str], None] | None = None,
) -> tuple[dict[tuple[str, str, int], pd.DataFrame], dict[tuple[str, str], tuple[int, int]]]:
    """Simulate each (subject, strategy) once; returns the time series keyed (subject, strategy,
    run=1) and the strategy fallback counters (failed, late) per (subject, strategy).
    `progress(label)` is called as each trial finishes. Uses all cores by default."""
    jobs = [(protocol, s, subj, ft_noise_std) for subj in subjects for s in strategies]
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    trials: dict[tuple[str, str, int], pd.DataFrame] = {}
    fallbacks: dict[tuple[str, str], tuple[int, int]] = {}
    if workers <= 1:
        results = (_one(job) for job in jobs)
        for subject, strategy, frame, failed, late in results:
            trials[(subject, strategy, 1)] = frame
            fallbacks[(subject, strategy)] = (failed, late)
            if progress:
                progress(f"{subject} {strategy}")
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(_one, job) for job in jobs]
            for future in as_completed(futures):
                subject, strategy, frame, failed, late = future.result()
                trials[(subject, strategy, 1)] = frame
                fallbacks[(subject, strategy)] = (failed, late)
                if progress:
                    progress(f"{subject} {strategy}")
    order = {(s.name, st.name): i for i, (s, st) in enumerate((j[2], j[1]) for j in jobs)}
    trials = dict(sorted(trials.items(), key=lambda kv: order[(kv[0][0], kv[0][1])]))
    return trials, fallbacks
