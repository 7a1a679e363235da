"""The F/T filter (controller/ft_filter.py) against the digital Butterworth's magnitude law,
|H(f)| = 1 / sqrt(1 + (tan(π f / f_s) / tan(π f_c / f_s))^(2n)) (the analog law through the
bilinear transform, prewarped at the cut-off), and
in the loop: unfiltered by default, a cut-off set between trials and refused during one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.arms import load_robot
from controller.ft_filter import ORDER, WrenchFilter
from controller.loop import ControlLoop
from controller.strategies import make_strategy
from data.config import LoopConfig, StrategyConfig
from protocols.loader import load_protocol

RATE = 100.0


def gain_at(filt: WrenchFilter, frequency: float, seconds: float = 10.0) -> float:
    """Amplitude out / amplitude in of a sine at `frequency` on every axis, past the start."""
    t = np.arange(int(seconds * RATE)) / RATE
    x = np.sin(2 * math.pi * frequency * t)
    y = np.array([filt.apply(np.full(6, xi))[0] for xi in x])
    half = len(t) // 2
    return float(y[half:].std() / x[half:].std())


@pytest.mark.parametrize("frequency", [1.0, 5.0, 10.0, 20.0])
def test_the_gain_follows_the_butterworth_law(frequency: float) -> None:
    warped = math.tan(math.pi * frequency / RATE) / math.tan(math.pi * 5.0 / RATE)
    expected = 1.0 / math.sqrt(1.0 + warped ** (2 * ORDER))
    assert gain_at(WrenchFilter(5.0, RATE), frequency) == pytest.approx(expected, rel=0.05)


def test_the_delay_is_the_group_delay_at_low_frequency() -> None:
    """A slow sine comes out later by the stated delay (≈ √2 / (2π f_c) for order 2)."""
    filt = WrenchFilter(10.0, RATE)
    assert filt.delay == pytest.approx(math.sqrt(2) / (2 * math.pi * 10.0), rel=0.05)
    t = np.arange(2000) / RATE
    x = np.sin(2 * math.pi * 0.5 * t)
    y = np.array([filt.apply(np.full(6, xi))[3] for xi in x])
    lags = np.arange(0, 10)
    err = [np.abs(y[500 + k :] - x[500 : len(x) - k]).mean() for k in lags]
    assert lags[int(np.argmin(err))] / RATE == pytest.approx(filt.delay, abs=0.011)
    assert "10 Hz Butterworth (order 2), 22 ms delay" == filt.describe()


def test_it_starts_at_rest_on_its_first_sample_and_off_passes_everything() -> None:
    filt = WrenchFilter(5.0, RATE)
    w = np.array([1.0, -2.0, 3.0, 0.1, 0.2, -0.3])
    np.testing.assert_allclose(filt.apply(w), w, atol=1e-12)  # no transient from zero
    filt.reset()
    np.testing.assert_allclose(filt.apply(2 * w), 2 * w, atol=1e-12)
    off = WrenchFilter(None, RATE)
    assert off.apply(w) is w and off.delay == 0.0 and off.describe() == "off"
    for bad in (0.0, -1.0, 50.0, 80.0):
        with pytest.raises(ValueError, match="half the loop rate"):
            WrenchFilter(bad, RATE)
    with pytest.raises(ValueError, match="below half the loop rate"):
        LoopConfig(ft_cutoff_hz=50.0)


def test_the_loop_filters_the_force_it_uses_and_keeps_the_raw_reading() -> None:
    arm = load_robot("jaco2")
    kin = arm.kinematics()
    protocol = arm.placement(kin).place(load_protocol("straight_line"))

    def idle_forces(cutoff: float | None, set_later: bool = False) -> tuple:
        plant = arm.plant(ft_noise_std=0.2, seed=5)
        config = LoopConfig() if set_later else LoopConfig(ft_cutoff_hz=cutoff)
        strategy = make_strategy(StrategyConfig(name="fla"), realtime=False)
        loop = ControlLoop(plant, kin, strategy, protocol, config, draw_links=False)
        loop.reset()
        if set_later:
            loop.set_ft_cutoff(cutoff)
        recs = []
        for _ in range(300):
            recs.append(loop.tick())
            plant.step(loop.dt)
        f = np.array([r.f for r in recs[50:]])
        raw = np.array([r.f_raw for r in recs[50:]])
        return f.std(axis=0).max(), raw.std(axis=0).max(), loop

    f_off, raw_off, _ = idle_forces(None)
    f_on, raw_on, _ = idle_forces(5.0)
    assert f_off == pytest.approx(raw_off, rel=0.01)  # unfiltered: the same noise
    assert raw_on == pytest.approx(raw_off)  # the raw reading is never filtered
    assert f_on < 0.5 * f_off
    f_later, _, loop = idle_forces(5.0, set_later=True)
    assert f_later == pytest.approx(f_on, rel=1e-6)
    loop.start()
    with pytest.raises(RuntimeError, match="change the F/T filter while a trial is running"):
        loop.set_ft_cutoff(10.0)
