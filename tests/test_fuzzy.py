"""FVA: the rule base's directions (error, opposing and aligned force), range, critical damping,
per-axis independence, bad input, and refusal of bad parameters."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from controller.strategies.base import Interpretation, Observation
from controller.strategies.fuzzy import INTENT, RULES, FuzzyStrategy, direction_sets, triangles
from controller.strategies.target import critical_damping
from data.config import ConfigError, FuzzyParams, strategy_config

PARAMS = FuzzyParams()
SPAN = PARAMS.k_max - PARAMS.k_min
#: Max–min inference with centroid defuzzification is monotone only up to small ripples where
#: clipped output sets overlap; measured at most ≈ 2 N/m (0.75 % of the range) over a dense grid.
RIPPLE = 0.01 * SPAN

ERRORS = np.linspace(0.0, 1.5 * PARAMS.error_range, 151)
FORCES = np.linspace(0.0, 1.5 * PARAMS.force_range, 151)


@pytest.fixture(scope="module")
def fva() -> FuzzyStrategy:
    return FuzzyStrategy(PARAMS)


def k_of(fva: FuzzyStrategy, error: float, force: float, cos: float) -> float:
    """Stiffness on the y axis (x, z carry other values to show the axes are independent)."""
    dev = np.array([0.07, error, 0.0])
    f = np.array([0.0, force, 15.0])
    return float(fva.stiffness(dev, f, cos)[1])


def obs(dev, force, cos: float, mass: float = 4.0) -> Observation:
    mode = "assist" if cos > 0 else "resist"
    interp = Interpretation(cos, abs(cos), np.clip(np.abs(force) / 25, 0, 1), mode, True)
    return Observation(0.0, 0.01, np.asarray(dev, float), np.zeros(3), np.asarray(force, float),
                       np.array([0.0, 0.1, 0.0]), interp, mass)  # fmt: skip


def test_rule_table_directions() -> None:
    # The integer conclusions themselves: non-decreasing in E; in F when opposing (C Low);
    # non-increasing in F when aligned (C High) and in C.
    assert RULES.shape == (3, 3, 3) and set(np.unique(RULES)) == {0, 1, 2}
    assert np.all(np.diff(RULES, axis=0) >= 0)
    assert np.all(np.diff(RULES[:, :, 0], axis=1) >= 0)
    assert np.all(np.diff(RULES[:, :, 2], axis=1) <= 0)
    assert np.all(np.diff(RULES, axis=2) <= 0)
    assert INTENT[2, 0] == 2 and INTENT[2, 2] == 0  # strong opposing -> High, aligned -> Low


def test_input_sets_are_partitions_of_unity() -> None:
    mu = triangles(np.linspace(0, 0.2, 41), PARAMS.error_range)
    np.testing.assert_allclose(mu.sum(axis=-1), 1.0)
    assert np.all(mu >= 0)
    for c in np.linspace(-1, 1, 21):
        np.testing.assert_allclose(direction_sets(c).sum(), 1.0)


@pytest.mark.parametrize("cos", [-1.0, -0.5, 0.0, 0.5, 1.0])
@pytest.mark.parametrize("force", [0.0, 8.0, 20.0])
def test_more_error_is_stiffer(fva: FuzzyStrategy, cos: float, force: float) -> None:
    k = np.array([k_of(fva, e, force, cos) for e in ERRORS])
    assert np.all(np.diff(k) >= -RIPPLE)
    assert k[-1] >= k[0]


@pytest.mark.parametrize("cos", [-1.0, 0.0, 1.0])
def test_error_raises_stiffness_substantially(fva: FuzzyStrategy, cos: float) -> None:
    # From no error to a high error the stiffness climbs by at least one output set (half span).
    low, high = k_of(fva, 0.0, 15.0, cos), k_of(fva, PARAMS.error_range, 15.0, cos)
    assert high - low >= 0.5 * SPAN - 1e-9


@pytest.mark.parametrize("cos", [-1.0, -0.7, -0.4])
@pytest.mark.parametrize("error", [0.0, 0.02, 0.04, 0.06, 0.1])
def test_stronger_opposing_force_is_stiffer(fva: FuzzyStrategy, cos: float, error: float) -> None:
    k = np.array([k_of(fva, error, f, cos) for f in FORCES])
    assert np.all(np.diff(k) >= -RIPPLE)
    assert k[-1] >= k[0]


@pytest.mark.parametrize("cos", [1.0, 0.7, 0.4])
@pytest.mark.parametrize("error", [0.0, 0.02, 0.04, 0.06, 0.1])
def test_stronger_aligned_force_is_more_compliant(
    fva: FuzzyStrategy, cos: float, error: float
) -> None:
    k = np.array([k_of(fva, error, f, cos) for f in FORCES])
    assert np.all(np.diff(k) <= RIPPLE)
    assert k[-1] <= k[0]


@pytest.mark.parametrize(
    "error,cos,weak,strong",
    [
        # error level (Low 0, Medium r_e/2, High r_e), direction, K with no force, K at F High
        (0.0, -1.0, "low", "mid"),  # opposing: one set stiffer
        (0.04, -1.0, "mid", "high"),
        (0.08, -1.0, "high", "high"),  # already High: stays
        (0.0, 1.0, "low", "low"),  # aligned, no error: already Low
        (0.04, 1.0, "mid", "low"),  # aligned: one set more compliant
        (0.08, 1.0, "high", "mid"),  # ... also at a high error
        (0.04, 0.0, "mid", "mid"),  # across the motion: neutral
    ],
)
def test_force_moves_stiffness_one_set(
    fva: FuzzyStrategy, error: float, cos: float, weak: str, strong: str
) -> None:
    level = {"low": PARAMS.k_min, "mid": 0.5 * (PARAMS.k_min + PARAMS.k_max), "high": PARAMS.k_max}
    assert k_of(fva, error, 0.0, cos) == pytest.approx(level[weak])
    assert k_of(fva, error, PARAMS.force_range, cos) == pytest.approx(level[strong])


def test_strong_aligned_force_keeps_high_error_at_medium(fva: FuzzyStrategy) -> None:
    # Paper: high aligned force -> "Low or Medium", also when the error is high.
    k = k_of(fva, 2 * PARAMS.error_range, 2 * PARAMS.force_range, 1.0)
    assert k == pytest.approx(0.5 * (PARAMS.k_min + PARAMS.k_max))


def test_output_spans_the_stiffness_range(fva: FuzzyStrategy) -> None:
    # Only "K Low" fires: no error, strong aligned force -> exactly k_min; only "K High" fires:
    # high error, strong opposing force -> exactly k_max.
    assert k_of(fva, 0.0, 30.0, 1.0) == pytest.approx(PARAMS.k_min)
    assert k_of(fva, 0.2, 30.0, -1.0) == pytest.approx(PARAMS.k_max)
    rng = np.random.default_rng(0)
    for _ in range(200):
        k = fva.stiffness(rng.uniform(-0.3, 0.3, 3), rng.uniform(-50, 50, 3), rng.uniform(-1, 1))
        assert np.all(k >= PARAMS.k_min) and np.all(k <= PARAMS.k_max)


def test_axes_are_independent(fva: FuzzyStrategy) -> None:
    dev = np.array([0.01, 0.05, 0.09])
    force = np.array([18.0, 3.0, 11.0])
    together = fva.stiffness(dev, force, -0.3)
    for i in range(3):
        alone = fva.stiffness(np.full(3, dev[i]), np.full(3, force[i]), -0.3)
        assert together[i] == pytest.approx(alone[0])


def test_damping_is_critical_and_not_smoothed(fva: FuzzyStrategy) -> None:
    fva.reset(obs([0, 0, 0], [0, 0, 0], 0.0))
    a = fva.update(obs([0, 0.0, 0], [0, 25, 0], 1.0))  # compliant
    b = fva.update(obs([0, 0.1, 0], [0, -25, 0], -1.0))  # next tick: stiff, no smoothing
    assert a.stiffness[1] == pytest.approx(PARAMS.k_min)
    assert b.stiffness[1] == pytest.approx(PARAMS.k_max)
    for g in (a, b):
        np.testing.assert_allclose(g.damping, critical_damping(g.stiffness, 4.0))
    assert fva.stats.updates == 2 and fva.stats.last_compute_time > 0


def test_non_finite_observation_keeps_previous_gains(fva: FuzzyStrategy) -> None:
    fva.reset(obs([0, 0, 0], [0, 0, 0], 0.0))
    good = fva.update(obs([0, 0.05, 0], [0, -10, 0], -0.8))
    bad = fva.update(obs([0, np.nan, 0], [0, -10, 0], -0.8))
    np.testing.assert_array_equal(bad.stiffness, good.stiffness)
    assert fva.stats.failures == 1
    fva.reset(obs([0, 0, 0], [0, 0, 0], 0.0))
    assert fva.stats.failures == 0 and fva.stats.updates == 0


@pytest.mark.parametrize(
    "field,value,message",
    [
        ("error_range", -0.01, "greater than 0"),
        ("force_range", 0.0, "greater than 0"),
        ("k_max", float("nan"), "finite number"),
        ("k_min", float("-inf"), "finite number"),
        ("resolution", 3, "greater than or equal to 11"),
    ],
)
def test_bad_fuzzy_params_are_refused(field: str, value: float, message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        FuzzyParams(**{field: value})
    with pytest.raises(ConfigError) as err:
        strategy_config("fva", fuzzy={field: value})
    assert f"field 'fuzzy.{field}'" in str(err.value) and message in str(err.value)


def test_inconsistent_fuzzy_bounds_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"k_min \(350.0\) must be below k_max \(300.0\)"):
        strategy_config("fva", fuzzy={"k_min": 350.0})
