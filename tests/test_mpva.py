"""MPVA: DPP, bounds and critical damping, passivity slack, output power, fallbacks, plan play-out,
the Strategy contract, and refusal of bad parameters."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from pydantic import ValidationError

from controller.strategies import make_strategy
from controller.strategies.base import Gains, Interpretation, Observation, Strategy
from controller.strategies.compiled_qp import CompiledQP
from controller.strategies.fixed import FixedGains
from controller.strategies.fuzzy import FuzzyStrategy
from controller.strategies.mpva import SOLVER_SETTINGS, MPVAStrategy, SolveError
from controller.strategies.mpva_problem import DAMPING_CAP
from controller.strategies.target import critical_damping, output_power, target_stiffness
from data.config import (
    FLA_PARAMS,
    ConfigError,
    FuzzyParams,
    MPVAParams,
    strategy_config,
)

DT = 0.01
MASS = 4.0


# --------------------------------------------------------------------------------------------
# A synthetic subject on a line along y: two assist cycles, one resist cycle (paper's protocol)
# --------------------------------------------------------------------------------------------


def interpret(force: np.ndarray, v_ref: np.ndarray, previous: str) -> Interpretation:
    """Eq. (4) with a 1.5 N deadband; f_n per axis with f_min = 0, f_max = 25 N."""
    fn, vn = float(np.linalg.norm(force)), float(np.linalg.norm(v_ref))
    if fn < 1.5 or vn < 1e-6:
        return Interpretation(0.0, 0.0, np.zeros(3), previous, False)  # type: ignore[arg-type]
    cos = float(force @ v_ref / (fn * vn))
    mode = "assist" if cos > 0 else "resist"
    return Interpretation(cos, abs(cos), np.clip(np.abs(force) / 25.0, 0, 1), mode, True)


def reference(t: float, period: float = 6.0, length: float = 0.35) -> tuple[np.ndarray, ...]:
    om = 2 * np.pi / period
    return (
        np.array([0.0, length * 0.5 * (1 - np.cos(om * t)), 0.0]),
        np.array([0.0, length * 0.5 * om * np.sin(om * t), 0.0]),
    )


def hand_force(t: float, delta: np.ndarray, w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Spring-damper hand to an intention that leads (assist) or holds back (resist)."""
    period = 6.0
    p_r, v_r = reference(t)
    if t < 2 * period:
        p_i, v_i = reference(t + 0.5)
    else:
        p_i, v_i = 0.4 * p_r, 0.4 * v_r
    f = 250.0 * (p_i - p_r - delta) + 15.0 * (v_i - v_r - w) + rng.normal(0, 0.3, 3)
    n = np.linalg.norm(f)
    return f * (40.0 / n) if n > 40.0 else f


def closed_loop(strategy: Strategy, seconds: float, seed: int = 3) -> dict[str, np.ndarray]:
    """Admittance m δ̈ + D δ̇ + K δ = f per axis (semi-implicit Euler) driven by the hand."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds / DT))
    delta, w, mode = np.zeros(3), np.zeros(3), "assist"
    out = {k: np.zeros((n, 3)) for k in ("delta", "w", "K", "D")}
    for i in range(n):
        t = i * DT
        _, v_r = reference(t)
        f = hand_force(t, delta, w, rng)
        interp = interpret(f, v_r, mode)
        mode = interp.mode
        obs = Observation(t, DT, delta.copy(), w.copy(), f, v_r, interp, MASS)
        if i == 0:
            strategy.reset(obs)
        g = strategy.update(obs)
        out["delta"][i], out["w"][i], out["K"][i], out["D"][i] = delta, w, g.stiffness, g.damping
        w = w + DT / MASS * (f - g.damping * w - g.stiffness * delta)
        delta = delta + DT * w
    return out


def recorded_observations(seconds: float = 18.0) -> list[Observation]:
    """A fixed sequence of observations: the states of a closed loop under FLA."""
    rng = np.random.default_rng(11)
    n = int(round(seconds / DT))
    delta, w, mode = np.zeros(3), np.zeros(3), "assist"
    obs_list = []
    for i in range(n):
        t = i * DT
        _, v_r = reference(t)
        f = hand_force(t, delta, w, rng)
        interp = interpret(f, v_r, mode)
        mode = interp.mode
        obs_list.append(Observation(t, DT, delta.copy(), w.copy(), f, v_r, interp, MASS))
        w = w + DT / MASS * (f - FLA_PARAMS.damping * w - FLA_PARAMS.stiffness * delta)
        delta = delta + DT * w
    return obs_list


def p_out_series(obs_list: list[Observation], gains: list[Gains], k0: np.ndarray) -> np.ndarray:
    """Output power ½ δᵀ K̇ δ − δ̇ᵀ D δ̇ at every tick, from consecutive outputs."""
    out = []
    k_prev = k0
    for obs, g in zip(obs_list, gains, strict=True):
        out.append(
            output_power(obs.deviation, obs.deviation_rate, k_prev, g.stiffness, g.damping, DT)
        )
        k_prev = g.stiffness
    return np.array(out)


def observation(
    deviation=(0.0, 0.0, 0.0),
    rate=(0.0, 0.0, 0.0),
    force=(0.0, 0.0, 0.0),
    cos: float = 0.0,
    mode: str = "assist",
    f_n=(0.0, 0.0, 0.0),
) -> Observation:
    interp = Interpretation(cos, abs(cos), np.array(f_n, float), mode, cos != 0.0)  # type: ignore[arg-type]
    return Observation(
        0.0,
        DT,
        np.array(deviation, float),
        np.array(rate, float),
        np.array(force, float),
        np.array([0.0, 0.1, 0.0]),
        interp,
        MASS,
    )


@pytest.fixture(scope="module")
def mpva() -> MPVAStrategy:
    return MPVAStrategy(MPVAParams(max_solve_time=1.0))


@pytest.fixture(scope="module")
def recorded() -> list[Observation]:
    return recorded_observations()


# --------------------------------------------------------------------------------------------
# Structure
# --------------------------------------------------------------------------------------------


def test_problem_is_dpp_and_compiled_map_matches_cvxpy(mpva: MPVAStrategy) -> None:
    assert mpva.problem.is_dpp()
    assert mpva.compiled is not None
    # The recorded parameter -> data map reproduces cvxpy's own canonicalization.
    assert mpva.compiled.check(np.random.default_rng(0)) < 1e-9


def test_compiled_map_sums_entries_that_depend_on_several_parameters() -> None:
    # b = a + c: each entry of the constraint's right-hand side depends on two parameter
    # entries, which the map sums (MPVA's own entries depend on one each).
    x = cp.Variable(2, name="x")
    a, c = cp.Parameter(2, name="a"), cp.Parameter(2, name="c")
    problem = cp.Problem(cp.Minimize(cp.sum_squares(x - a)), [x <= a + c])
    qp = CompiledQP(problem, {"a": a, "c": c}, {"x": x}, SOLVER_SETTINGS)
    assert qp.check(np.random.default_rng(1)) < 1e-9
    qp.set_vector(np.array([1.0, 2.0, -0.5, 0.5]))  # a = (1, 2), c = (-0.5, 0.5)
    np.testing.assert_allclose(qp.solve()["x"], [0.5, 2.0], atol=1e-5)


def test_compiled_path_matches_problem_solve(recorded: list[Observation]) -> None:
    params = MPVAParams(max_solve_time=1.0)
    direct, plain = MPVAStrategy(params), MPVAStrategy(params, backend="cvxpy")
    direct.reset(recorded[0])
    plain.reset(recorded[0])
    for obs in recorded[100:160]:
        a, b = direct.update(obs), plain.update(obs)
        np.testing.assert_allclose(a.stiffness, b.stiffness, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(a.damping, b.damping, rtol=1e-6, atol=1e-6)
    assert direct.stats.failures == plain.stats.failures == 0


def test_target_stiffness_eq11() -> None:
    f_n = np.array([0.0, 0.5, 1.0])
    aligned = Interpretation(1.0, 1.0, f_n, "assist", True)
    across = Interpretation(0.0, 0.0, f_n, "assist", True)
    np.testing.assert_allclose(target_stiffness(aligned, 20, 300), [20, 20, 20])
    np.testing.assert_allclose(target_stiffness(across, 20, 300), [20, 90, 160])
    opposing = Interpretation(-1.0, 1.0, f_n, "resist", True)
    half = Interpretation(-0.5, 0.5, f_n, "resist", True)
    np.testing.assert_allclose(target_stiffness(opposing, 20, 300), [300, 300, 300])
    np.testing.assert_allclose(target_stiffness(half, 20, 300), [300, 265, 230])


# --------------------------------------------------------------------------------------------
# Bounds, damping, passivity
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("solve_every,block_size", [(1, 5), (4, 2)])
def test_bounds_and_critical_damping_every_tick(solve_every: int, block_size: int) -> None:
    params = MPVAParams(solve_every=solve_every, block_size=block_size, max_solve_time=1.0)
    strategy = MPVAStrategy(params)
    run = closed_loop(strategy, 18.0)
    k, d = run["K"], run["D"]
    assert np.all(np.isfinite(k)) and np.all(np.isfinite(d))
    assert np.all(k >= params.k_min - 1e-9) and np.all(k <= params.k_max + 1e-9)
    assert np.all(d >= critical_damping(k, MASS) - 1e-9)
    assert np.all(d <= DAMPING_CAP * critical_damping(params.k_max, MASS) + 1e-9)
    # The stiffness does adapt over the trial (not stuck at a bound).
    assert np.ptp(k[:, 1]) > 100.0
    assert strategy.stats.failures == 0 and strategy.stats.updates == len(k)
    # Played out between solves: one solve every `solve_every` ticks.
    assert strategy.solves == pytest.approx(len(k) / solve_every, abs=2)


def test_slack_is_zero_without_deviation(mpva: MPVAStrategy) -> None:
    # No deviation: storage ½ δ² ΔK/dt is zero whatever K does, so the constraint is slack.
    obs = observation(rate=(0.0, 0.08, 0.0), force=(0, -20, 0), cos=-1.0, mode="resist",
                      f_n=(0, 0.8, 0))  # fmt: skip
    mpva.reset(observation(cos=1.0, f_n=(0, 0.8, 0)))  # start compliant: target then rises
    mpva.update(obs)
    plan = mpva.last_plan
    assert plan is not None
    assert np.all(plan.stiffness[:, 0] > 20.0)  # the stiffness did rise towards the target
    np.testing.assert_allclose(mpva.last_target, target_stiffness(obs.interpretation, 20, 300))
    assert np.all(plan.slack[:, 0] < 1e-5)


def test_slack_is_zero_when_stiffness_decreases(mpva: MPVAStrategy) -> None:
    # Start stiff (resist target k_max), then the human assists strongly along the motion: the
    # target drops to k_min, K decreases, storage is negative, the constraint is slack.
    mpva.reset(observation(cos=-1.0, mode="resist"))
    obs = observation(deviation=(0.0, 0.05, 0.0), rate=(0.0, 0.02, 0.0), force=(0, 20, 0),
                      cos=1.0, f_n=(0, 0.8, 0))  # fmt: skip
    g = mpva.update(obs)
    plan = mpva.last_plan
    assert g.stiffness[1] < 300.0
    assert plan.storage[1, 0] < 0
    assert plan.slack[1, 0] < 1e-5


def test_slack_is_the_positive_part_of_the_violation(recorded: list[Observation]) -> None:
    """At the optimum s_b = max(0, storage_b − dissipation_b) at every block of every solve:
    zero wherever the constraint is slack, exactly the excess where it binds. A cheap slack
    (small β) and a strong pull to the target make the constraint bind often."""
    strategy = MPVAStrategy(MPVAParams(beta=0.1, r_k=1.0, max_solve_time=1.0))
    strategy.reset(recorded[0])
    seen_positive = 0
    for obs in recorded[::3]:
        strategy.update(obs)
        plan = strategy.last_plan
        excess = np.maximum(plan.storage - plan.dissipation, 0.0)
        np.testing.assert_allclose(plan.slack, excess, atol=4e-4, rtol=0.02)
        seen_positive += int(np.any(excess > 1e-2))
    assert seen_positive > 20  # the sequence does exercise the binding case


def test_output_power_near_zero_under_mpva_but_not_fva(recorded: list[Observation]) -> None:
    mpva = MPVAStrategy(MPVAParams(max_solve_time=1.0))
    fva = FuzzyStrategy(FuzzyParams())
    results = {}
    for s in (mpva, fva):
        k0 = s.reset(recorded[0]).stiffness
        gains = [s.update(o) for o in recorded]
        results[s.name] = p_out_series(recorded, gains, k0)
    assert results["mpva"].max() <= 0.05
    assert results["fva"].max() > 0.5
    assert results["fva"].max() > 20 * max(results["mpva"].max(), 1e-3)


# --------------------------------------------------------------------------------------------
# Fallbacks
# --------------------------------------------------------------------------------------------


def _assert_held(before: Gains, after: Gains, params: MPVAParams) -> None:
    np.testing.assert_array_equal(after.stiffness, before.stiffness)  # K̇ = 0
    assert np.all(after.damping >= critical_damping(after.stiffness, MASS) - 1e-12)
    assert np.all(after.damping <= DAMPING_CAP * critical_damping(params.k_max, MASS) + 1e-9)


def test_solver_exception_falls_back_to_held_passive_gains(
    recorded: list[Observation], monkeypatch: pytest.MonkeyPatch
) -> None:
    strategy = MPVAStrategy(MPVAParams(max_solve_time=1.0))
    strategy.reset(recorded[0])
    for obs in recorded[:200]:
        before = strategy.update(obs)

    def boom() -> None:
        raise RuntimeError("solver crashed")

    monkeypatch.setattr(strategy.compiled, "solve", boom)
    obs = recorded[200]
    after = strategy.update(obs)
    _assert_held(before, after, strategy.params)
    assert strategy.stats.failures == 1
    assert "solver crashed" in strategy.last_error
    assert output_power(obs.deviation, obs.deviation_rate, before.stiffness, after.stiffness,
                        after.damping, DT) <= 0.0  # fmt: skip
    monkeypatch.undo()
    strategy.update(recorded[201])
    assert strategy.stats.failures == 1 and strategy.last_plan is not None


@pytest.mark.parametrize("how", ["status", "nan"])
def test_unsolved_or_non_finite_solution_falls_back(
    how: str, recorded: list[Observation], monkeypatch: pytest.MonkeyPatch
) -> None:
    strategy = MPVAStrategy(MPVAParams(max_solve_time=1.0))
    strategy.reset(recorded[0])
    for obs in recorded[:150]:
        before = strategy.update(obs)
    real_solve = strategy.compiled.solve

    def bad() -> dict[str, np.ndarray]:
        if how == "status":
            raise SolveError("Clarabel status PrimalInfeasible")
        sol = real_solve()
        sol["ks"] = np.full_like(sol["ks"], np.nan)
        return sol

    monkeypatch.setattr(strategy.compiled, "solve", bad)
    after = strategy.update(recorded[150])
    _assert_held(before, after, strategy.params)
    assert strategy.stats.failures == 1


def test_cvxpy_backend_failure_falls_back(
    recorded: list[Observation], monkeypatch: pytest.MonkeyPatch
) -> None:
    strategy = MPVAStrategy(MPVAParams(max_solve_time=1.0), backend="cvxpy")
    strategy.reset(recorded[0])
    before = strategy.update(recorded[50])

    def boom(*args: object, **kwargs: object) -> None:
        raise RuntimeError("cvxpy failed")

    monkeypatch.setattr(strategy.problem, "solve", boom)
    after = strategy.update(recorded[51])
    _assert_held(before, after, strategy.params)
    assert strategy.stats.failures == 1


def test_late_solve_is_discarded_and_counted(recorded: list[Observation]) -> None:
    strategy = MPVAStrategy(MPVAParams(max_solve_time=1e-7))  # every solve is late
    start = strategy.reset(recorded[0])
    gains = [strategy.update(o) for o in recorded[:30]]
    assert strategy.stats.late == 30 and strategy.stats.failures == 0
    for g in gains:
        _assert_held(start, g, strategy.params)
    assert strategy.stats.last_compute_time > 0


def test_late_solve_is_counted_and_used_in_simulated_time(recorded: list[Observation]) -> None:
    on_time = MPVAStrategy(MPVAParams())
    late = MPVAStrategy(MPVAParams(max_solve_time=1e-7), enforce_deadline=False)
    for s in (on_time, late):
        s.reset(recorded[0])
    for o in recorded[:30]:
        a, b = on_time.update(o), late.update(o)
        np.testing.assert_array_equal(a.stiffness, b.stiffness)
    assert late.stats.late == 30 and on_time.stats.late == 0


def test_non_finite_observation_holds_gains(recorded: list[Observation]) -> None:
    strategy = MPVAStrategy(MPVAParams(max_solve_time=1.0))
    strategy.reset(recorded[0])
    before = strategy.update(recorded[10])
    bad = recorded[11]
    bad = Observation(bad.t, bad.dt, np.array([np.nan, 0, 0]), bad.deviation_rate, bad.force,
                      bad.v_ref, bad.interpretation, bad.mass)  # fmt: skip
    after = strategy.update(bad)
    _assert_held(before, after, strategy.params)
    assert strategy.stats.failures == 1
    strategy.update(recorded[12])  # and it recovers
    assert strategy.stats.failures == 1


# --------------------------------------------------------------------------------------------
# Plan play-out and the Strategy contract
# --------------------------------------------------------------------------------------------


def test_plan_is_played_out_between_solves(recorded: list[Observation]) -> None:
    strategy = MPVAStrategy(MPVAParams(solve_every=4, block_size=2, max_solve_time=1.0))
    strategy.reset(recorded[0])
    strategy.update(recorded[300])
    plan = strategy.last_plan
    solves = strategy.solves
    played = [strategy.update(o) for o in recorded[301:304]]
    assert strategy.solves == solves  # no new solve while the plan plays out
    for j, g in enumerate(played, start=1):
        # Each tick takes the plan's step j (the passivity guard may only lower K).
        assert np.all(g.stiffness <= plan.stiffness[:, j] + 1e-9)
        np.testing.assert_allclose(
            g.damping, np.maximum(plan.damping[:, j], critical_damping(g.stiffness, MASS))
        )
    strategy.update(recorded[304])
    assert strategy.solves == solves + 1


@pytest.mark.parametrize("name", ["fla", "fha", "fva", "mpva"])
def test_strategies_are_interchangeable(name: str, recorded: list[Observation]) -> None:
    # A generous deadline: a late solve (a loaded machine) would hold the gains and make the
    # two trials differ for reasons of timing, not of the contract.
    extra = {"mpva": {"max_solve_time": 10.0}} if name == "mpva" else {}
    strategy = make_strategy(strategy_config(name, **extra))
    assert isinstance(strategy, Strategy) and strategy.name == name

    def trial() -> list[Gains]:
        first = strategy.reset(recorded[0])
        assert first.stiffness.shape == (3,) and first.damping.shape == (3,)
        return [strategy.update(o) for o in recorded[:120]]

    a = trial()
    assert strategy.stats.updates >= 120
    assert all(np.all(np.isfinite(g.stiffness)) and np.all(g.damping > 0) for g in a)
    b = trial()  # reset forgets the history: the same inputs give the same gains
    for ga, gb in zip(a, b, strict=True):
        np.testing.assert_allclose(ga.stiffness, gb.stiffness, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ga.damping, gb.damping, rtol=1e-9, atol=1e-9)
    strategy.close()


def test_fixed_gains_strategy_is_a_strategy() -> None:
    assert isinstance(FixedGains("fla", FLA_PARAMS), Strategy)


# --------------------------------------------------------------------------------------------
# Bad parameters are refused before any trial
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "field,value,message",
    [
        ("q", -0.1, "greater than 0"),
        ("r_k", 0.0, "greater than 0"),
        ("beta", float("nan"), "finite number"),
        ("r_d", float("inf"), "finite number"),
        ("k_min", -5.0, "greater than 0"),
        ("horizon", 1, "greater than or equal to 2"),
        ("max_solve_time", -1.0, "greater than 0"),
    ],
)
def test_bad_mpva_params_are_refused(field: str, value: float, message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        MPVAParams(**{field: value})
    with pytest.raises(ConfigError) as err:
        strategy_config("mpva", mpva={field: value})
    assert f"field 'mpva.{field}'" in str(err.value) and message in str(err.value)


def test_inconsistent_mpva_params_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"k_min \(400.0\) must be below k_max \(300.0\)"):
        strategy_config("mpva", mpva={"k_min": 400.0, "k_max": 300.0})
    with pytest.raises(ConfigError, match="multiple of block_size"):
        strategy_config("mpva", mpva={"horizon": 20, "block_size": 3})


def test_bad_proximal_weight_is_refused() -> None:
    with pytest.raises(ValueError, match="proximal"):
        MPVAStrategy(MPVAParams(), proximal=-1.0)
    with pytest.raises(ValueError, match="backend"):
        MPVAStrategy(MPVAParams(), backend="osqp")  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------
# Presets, the stiffness-rate weight, the filtered target
# --------------------------------------------------------------------------------------------


def test_presets_set_their_weights_and_explicit_fields_win() -> None:
    assert MPVAParams().preset == "intent" and MPVAParams().r_k == 0.1
    stiff = MPVAParams(preset="stiff_tracking")
    assert (stiff.r_k, stiff.r_rate, stiff.target_filter) == (0.01, 0.0, 0.0)
    assert MPVAParams(preset="stiff_tracking", r_k=0.05).r_k == 0.05
    si = MPVAParams(preset="paper_si")
    # The paper's R_k = 0.01 on K in N/m is 0.01 k_max² on K/k_max; Q on the error in m.
    assert si.r_k == pytest.approx(0.01 * 300**2) and si.error_scale == 1.0
    assert MPVAParams(preset="paper_si", k_max=200).r_k == pytest.approx(0.01 * 200**2)
    with pytest.raises(ValidationError, match="preset"):
        MPVAParams(preset="soft")  # type: ignore[arg-type]


def test_set_preset_on_the_command_line_replaces_the_defaults_weights() -> None:
    from phri.commands.common import strategy_from_args

    assert strategy_from_args("mpva", ["mpva.preset=stiff_tracking"]).mpva.r_k == 0.01
    both = strategy_from_args("mpva", ["mpva.preset=stiff_tracking", "mpva.q=0.3"]).mpva
    assert (both.r_k, both.q, both.preset) == (0.01, 0.3, "stiff_tracking")
    # Without a preset, --set changes one field of the default preset.
    assert strategy_from_args("mpva", ["mpva.q=0.3"]).mpva.r_k == 0.1


def test_rate_weight_makes_a_target_step_smooth() -> None:
    """A mode change steps eq. 11's target from ≈ k_min to ≈ k_max; the rate weight spreads
    the stiffness's rise over many ticks instead of following it at once."""

    def rise(params: MPVAParams) -> tuple[float, float]:
        s = MPVAStrategy(params)
        at_rest = Interpretation(1.0, 1.0, np.full(3, 0.2), "assist", True)
        resist = Interpretation(-1.0, 1.0, np.full(3, 0.2), "resist", True)
        zero = np.zeros(3)
        obs = Observation(0.0, DT, zero, zero, zero, zero, at_rest, MASS)
        s.reset(obs)
        ks = [s.update(obs).stiffness[1] for _ in range(20)]
        obs = Observation(0.0, DT, zero, zero, zero, zero, resist, MASS)
        ks += [s.update(obs).stiffness[1] for _ in range(100)]
        steps = np.abs(np.diff(ks))
        return float(steps.max()), float(ks[-1])

    smooth_step, smooth_end = rise(MPVAParams(r_rate=10.0, target_filter=0.0))
    sharp_step, sharp_end = rise(MPVAParams(r_rate=0.0, target_filter=0.0))
    assert sharp_end > 250 and smooth_end > 150  # both head for the resist target
    assert smooth_step < 0.5 * sharp_step
