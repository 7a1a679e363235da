"""Admittance dynamics against the analytic second-order solution, and its power balance."""

import numpy as np
import pytest

from controller.admittance import Admittance, power_terms
from data.config import AdmittanceConfig


def analytic_step(t, m, d, k, f):
    """Deviation of m x'' + d x' + k x = f from rest (underdamped or overdamped)."""
    wn = np.sqrt(k / m)
    zeta = d / (2 * np.sqrt(m * k))
    xs = f / k
    if abs(zeta - 1) < 1e-9:
        return xs * (1 - np.exp(-wn * t) * (1 + wn * t))
    if zeta < 1:
        wd = wn * np.sqrt(1 - zeta**2)
        return xs * (
            1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))
        )
    r1 = -wn * (zeta - np.sqrt(zeta**2 - 1))
    r2 = -wn * (zeta + np.sqrt(zeta**2 - 1))
    return xs * (1 + (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r1 - r2))


@pytest.mark.parametrize(("k", "d"), [(40.0, 50.0), (400.0, 80.0), (300.0, 10.0)])
def test_step_response_matches_second_order_solution(k, d):
    cfg = AdmittanceConfig(mass=4.0, max_deviation=10.0)
    adm = Admittance(cfg)
    dt, f = 0.001, np.array([0.0, 5.0, -3.0])
    ts = np.arange(1, 3001) * dt
    out = []
    for _ in ts:
        adm.step(dt, f, np.zeros(3), np.full(3, k), np.full(3, d))
        out.append(adm.deviation.copy())
    out = np.array(out)
    for axis in (1, 2):
        expected = analytic_step(ts, 4.0, d, k, f[axis])
        scale = abs(f[axis]) / k
        assert np.max(np.abs(out[:, axis] - expected)) < 0.02 * scale
    assert np.allclose(out[:, 0], 0.0)


def test_deviation_is_capped_and_pushes_no_further():
    adm = Admittance(AdmittanceConfig(max_deviation=0.1))
    for _ in range(2000):
        adm.step(0.01, np.array([50.0, 0, 0]), np.zeros(3), np.full(3, 20.0), np.full(3, 20.0))
    assert np.linalg.norm(adm.deviation) == pytest.approx(0.1)
    assert adm.rate[0] <= 1e-12


def test_torques_drive_rotation_only_when_enabled():
    off = Admittance(AdmittanceConfig(use_torques=False))
    on = Admittance(AdmittanceConfig(use_torques=True))
    for adm in (off, on):
        for _ in range(100):
            adm.step(0.01, np.zeros(3), np.array([0, 0, 2.0]), np.ones(3), np.ones(3))
    assert np.allclose(off.rot_deviation, 0)
    assert on.rot_deviation[2] > 0.01


def test_power_terms_follow_the_definitions():
    dev, rate = np.array([0.1, -0.2, 0.0]), np.array([0.5, 0.1, -0.2])
    f, K, D, Kd = (
        np.array([1.0, 2.0, 3.0]),
        np.array([10.0, 20, 30]),
        np.full(3, 5.0),
        np.array([100.0, 0, -50]),
    )
    p = power_terms(4.0, dev, rate, f, K, D, Kd)
    assert p.p_in == pytest.approx(0.5 + 0.2 - 0.6)
    assert p.p_store == pytest.approx(0.5 * (100 * 0.01))
    assert p.p_diss == pytest.approx(5 * (0.25 + 0.01 + 0.04))
    assert p.p_out == pytest.approx(p.p_store - p.p_diss)
    assert p.storage == pytest.approx(0.5 * 4 * 0.30 + 0.5 * (10 * 0.01 + 20 * 0.04))


def test_power_balance_holds_with_varying_stiffness():
    """dV/dt = P_in + P_out integrated over a run with time-varying K and D."""
    adm = Admittance(AdmittanceConfig(max_deviation=10.0))
    dt, m = 1e-4, 4.0
    rng = np.random.default_rng(1)
    K_prev = np.full(3, 100.0)
    V0 = None
    energy = 0.0
    for i in range(20000):
        t = i * dt
        K = 100 + 80 * np.sin(2 * np.pi * 0.5 * t + np.arange(3))
        D = 2 * np.sqrt(m * K)
        f = 5 * np.sin(2 * np.pi * 0.3 * t + rng.uniform(0, 0.01, 3))
        p = power_terms(m, adm.deviation, adm.rate, f, K, D, (K - K_prev) / dt)
        if V0 is None:
            V0 = p.storage
        energy += dt * (p.p_in + p.p_out)
        adm.step(dt, f, np.zeros(3), K, D)
        K_prev = K
    V1 = power_terms(m, adm.deviation, adm.rate, f, K, D, np.zeros(3)).storage
    assert V1 - V0 == pytest.approx(energy, rel=0.01, abs=1e-4)
