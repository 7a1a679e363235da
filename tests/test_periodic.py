"""The Ticker's deadline accounting: its window of jitters and durations and their statistics."""

from __future__ import annotations

import numpy as np
import pytest

from controller.periodic import Ticker


def _run(ticker: Ticker, jitters: list[float], durations: list[float]) -> None:
    """Account ticks with the given jitters and durations, without waiting for them."""
    for j, d in zip(jitters, durations, strict=True):
        ticker.jitter = j
        ticker._jitters.append(j)
        ticker._durations.append(d)
        ticker.ticks += 1


@pytest.mark.parametrize("n", [1, 2, 7, 50, 51, 137])
def test_stats_are_numpys_percentiles_over_the_last_window(n: int) -> None:
    rng = np.random.default_rng(n)
    jitters = (rng.exponential(size=n) * 1e-4).tolist()
    durations = (rng.exponential(size=n) * 2e-3).tolist()
    ticker = Ticker(0.01, window=50)
    _run(ticker, jitters, durations)
    j, d = np.array(jitters[-50:]), np.array(durations[-50:])
    np.testing.assert_array_equal(ticker.jitters, j)
    np.testing.assert_array_equal(ticker.durations, d)
    s = ticker.stats()
    assert s.window == len(d) and s.ticks == n
    assert s.jitter_p50 == pytest.approx(np.percentile(j, 50), rel=1e-12)
    assert s.jitter_p99 == pytest.approx(np.percentile(j, 99), rel=1e-12)
    assert s.jitter_max == j.max()
    assert s.duration_p50 == pytest.approx(np.percentile(d, 50), rel=1e-12)
    assert s.duration_p99 == pytest.approx(np.percentile(d, 99), rel=1e-12)


def test_stats_before_any_tick() -> None:
    s = Ticker(0.01).stats()
    assert (s.window, s.ticks, s.jitter_p99, s.duration_p50) == (0, 0, 0.0, 0.0)
    assert Ticker(0.01).durations.size == 0


def test_ticks_are_timed_at_their_deadlines() -> None:
    ticker = Ticker(0.002, window=10)
    for _ in range(15):
        ticker.done(ticker.wait())
    assert ticker.ticks == 15 and len(ticker.durations) == 10
    assert np.all(ticker.durations >= 0) and np.all(ticker.jitters >= 0)
    assert ticker.stats().window == 10
