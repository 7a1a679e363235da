"""MPVA: passivity-aware model predictive variable admittance (paper section 3.B, eqs. 5-11).

Per translational axis the admittance is ``m δ̈ + D δ̇ + K δ = f`` (δ = p_d − p_r [m],
w = δ̇ [m/s], f the human's force [N], m the virtual mass). The prediction model is its forward
Euler discretization with the force held over the horizon::

    δ_{k+1} = δ_k + dt w_k
    w_{k+1} = w_k + dt/m (f − D_k w_k − K_k δ_k)

The products K_k δ_k and D_k w_k make it bilinear. Each solve is one real-time iteration (RTI):
the previous plan shifted by the ticks elapsed gives nominal gains K̄_k, D̄_k; simulating the
model from the measured state with them gives the nominal states δ̄_k, w̄_k; the products are
linearized there (K δ ≈ K̄ δ + K δ̄ − K̄ δ̄). The resulting affine map from the gains to the
predicted deviations is condensed in numpy (the states are eliminated) and handed to cvxpy as
parameters, so every product of two parameters is a single parameter and the problem is DPP.

The QP, all three axes in one problem (the axes are decoupled: one block each), gains held
constant over blocks of ``block_size`` steps (move blocking, nb = N / block_size blocks)::

    min  Σ_{k=2}^{N-1} Q (δ_k/e_s)² + Q_n (δ_N/e_s)²              tracking (δ_0, δ_1 are fixed)
         + R_k Σ_k ((K_k − K_t)/k_max)²                            stiffness target, eq. (11)
         + R_d Σ_k ((D_k − D_t(K_k))/d_s)²                         damping target: critical
         + β Σ_b (s_b/p_s)²                                        passivity slack
         + ρ Σ_k ‖u_k − ū_k‖²                                      proximal (RTI), ρ = 0.1
         + r_rate Σ_b ((K_b − K_{b−1})/k_max)², K_{−1} applied     stiffness rate
    s.t. k_min ≤ K_b ≤ k_max                                       eq. (8)
         D_b ≥ 2√(m K̄_b) + √(m/K̄_b)(K_b − K̄_b)                    eq. (9), tangent
         D_b ≤ 3 · 2√(m k_max)                                     a cap: never unbounded
         ½ δ̄_{k_b}² (K_b − K_{b−1})/dt − D_b w̄_{k_b}² ≤ s_b, s ≥ 0   eq. (10), per axis

Scaling (the raw variables span 10⁻² m to 10² N/m): the error by ``error_scale`` e_s, K by
k_max, D by d_s = 2√(m₀ k_max), the critical damping at k_max for the reference mass m₀, the
slack by ``power_scale`` p_s. The variables the solver sees are K/k_max, D/d_s and s/p_s, all of
order one; Q, Q_n, R_k, R_d and β weigh these scaled quantities.

Choices, and why:

* The exchange rate between tracking and the stiffness target is a stated choice (presets in
  :class:`data.config.MPVAParams`). With the ``intent`` default (R_k = 0.1) 1 cm of predicted
  deviation is worth ≈ 60 N/m of stiffness off target, so where the subject leads (eq. 11's
  target ≈ k_min) MPVA gives up part of the target for tracking and settles near FVA's accuracy
  at about FVA's force, and where it resists (target ≈ k_max) it is stiff. With the former
  R_k = 0.01 (``stiff_tracking``) 1 cm is worth ≈ 190 N/m and the optimum runs toward k_max
  whatever the subject does: only the passivity limit on increases kept K below it.
* The stiffness-rate term (``r_rate``) is not in eq. (6). It prices K̇ itself, referenced to the
  stiffness applied now, so a step of the target (a mode change) is followed smoothly instead of
  in one tick; the proximal term only keeps the solution near the linearization point and the
  passivity constraint only limits increases. ``r_rate = 0`` gives eq. (6) as written.
* The target's inputs φ and f_n are low-passed (``target_filter``, :class:`TargetStiffness`) so
  that force noise and tremor do not make K_t chatter.

* Passivity is the dimensionally consistent form of the paper's analysis, eq. (13): storage
  ½ δ² K̇ with K̇ ≈ ΔK/dt against dissipation D w² (design-notes §2). With move blocking K changes
  only at block starts k_b, so only there can the constraint bind; at k = 0 the nominal state is
  the measured one, so the constraint is exact for the gains that are applied. K_{−1} is the
  stiffness applied at the previous tick. It is per axis (three constraints instead of the
  paper's one sum), which is sufficient for the total and keeps the axes decoupled.
* Critical damping uses the tangent of the concave 2√(m K) at the nominal K̄ instead of the
  second-order cone. The tangent lies above the curve, so D above the tangent is at least
  critical at every K (conservative: over-damped by the tangent's gap, small because RTI keeps K
  near K̄), and the problem stays a QP: no cone, fewer interior-point iterations. The damping
  target of eq. (6) is critical damping of the optimized stiffness (paper 3.B.3), linearized the
  same way, so the optimum sits on the tangent unless passivity or tracking ask for more.
* The tracking rows (N − 1 per axis) and the stiffness- and damping-target rows form one
  least-squares residual per axis in the scaled gains; a QR factorization in numpy compresses it
  to its 2·nb × 2·nb triangular factor L (same minimizer), so cvxpy sees
  ``Σ_i ‖L_i u_i + l_i‖² + β ‖s‖²``: 2·nb auxiliary variables per axis instead of N − 1 + 2·nb.
* The proximal term is not in eq. (6). It keeps each solution near the point the products were
  linearized at, where the linear model is accurate: u are the scaled gains, ū the nominal ones
  (the previous plan shifted). Without it the RTI can alternate between two linearization points
  from one tick to the next (stiffness zig-zagging by a few N/m per tick, damping jumping
  between critical and its cap); with ρ = 0.1 that share of ticks drops about tenfold on the
  benchmark's subject while RMSE and force change by under 2 %. ρ = 0 gives eq. (6) as written.
* Solving: cvxpy canonicalizes the problem once; :class:`CompiledQP` then records the affine
  map from the parameter values to Clarabel's data (P, q, A, b) and updates one persistent
  Clarabel solver in place each tick. ``problem.solve()`` does the same canonicalization but
  spends ≈ 2 ms per call in Python around a ≈ 0.5 ms Clarabel solve (bench/mpva_solve.py);
  ``backend="cvxpy"`` keeps that path for cross-checks.

Safety net: a solve that raises, ends infeasible or unsolved, returns non-finite values, or takes
longer than ``max_solve_time`` is discarded; the strategy then holds the applied stiffness
(K̇ = 0: nothing stored) with damping at least critical, and counts the event in
``stats.failures`` or ``stats.late``. Every output, solved or not, is clipped to the bounds, its
damping raised to critical and capped, and its stiffness increase limited so that the storage
power does not exceed the dissipated power (plus the slack the solver chose) at the measured
state. When ``solve_every > 1`` the planned gain sequence is played out tick by tick between
solves.

Code: :class:`~controller.strategies.mpva_problem.MPVAProblem` builds the QP above and computes
its parameter values (linearization, condensing); :class:`CompiledQP`
(:mod:`controller.strategies.compiled_qp`) solves it; this module is the strategy around them
(nominal gains from the previous plan, plan play-out, deadline and safety net).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, cast

import cvxpy as cp
import numpy as np

from data.config import MPVAParams

from .base import Gains, Observation, Strategy, StrategyStats
from .compiled_qp import CompiledQP, SolveError
from .mpva_problem import REFERENCE_MASS, MPVAProblem
from .target import TargetStiffness, critical_damping

#: Loop period the problem is warmed up with [s]; the actual dt comes with each observation.
REFERENCE_DT = 0.01

#: Clarabel settings (bench/mpva_solve.py measures the alternatives). Presolve is off so that
#: the solver's data can be updated in place; the tolerances are looser than Clarabel's
#: defaults (1e-8) but far below anything that matters on scaled quantities of order one.
SOLVER_SETTINGS: dict[str, object] = {
    "presolve_enable": False,
    "tol_gap_abs": 1e-6,
    "tol_gap_rel": 1e-6,
    "tol_feas": 1e-6,
    "max_iter": 50,
    # Iterative refinement of each KKT solve costs a third of Clarabel's time here and changes
    # nothing measurable on this well-scaled QP (bench/mpva_solve.py --sweep).
    "iterative_refinement_enable": False,
}

Backend = Literal["direct", "cvxpy"]

#: No allowance beyond the dissipated power (a plan step played out between solves).
_NO_ALLOWANCE = (0.0, 0.0, 0.0)


def _critical(stiffness: float, mass: float) -> float:
    """:func:`critical_damping` of one float, the same operations without numpy's call cost."""
    return 2.0 * math.sqrt(mass * max(stiffness, 0.0))


@dataclass(frozen=True)
class MPVAPlan:
    """One MPC solution, per axis (rows x, y, z) and step (columns).

    stiffness, damping: planned gains K_k [N/m], D_k [N s/m], shape (3, N).
    slack: s_b of each block's passivity constraint [W], shape (3, nb).
    storage, dissipation: ½ δ̄² ΔK/dt and D w̄² at each block start from the nominal states [W],
    shape (3, nb). deviation: δ the linearized model predicts under the plan [m], (3, N + 1).
    target: the target stiffness K_t of eq. (11) [N/m], shape (3,). inaccurate: Clarabel
    stopped at its reduced tolerances. solve_time: Clarabel's own time [s]; wall_time: from the
    start of the update to the solution [s].
    """

    stiffness: np.ndarray
    damping: np.ndarray
    slack: np.ndarray
    storage: np.ndarray
    dissipation: np.ndarray
    deviation: np.ndarray
    target: np.ndarray
    inaccurate: bool
    solve_time: float
    wall_time: float


class MPVAStrategy(Strategy):
    """Model predictive variable admittance: K and D per axis from a passivity-constrained QP.

    backend: "direct" (default) solves through :class:`CompiledQP`; "cvxpy" calls
    ``problem.solve()`` each tick (same problem, slower; for cross-checks and the benchmark).
    proximal: ρ of the proximal term (default ``params.proximal``; 0 gives eq. 6 as written).
    The damping cap is ``params.damping_cap`` times critical damping at k_max.
    enforce_deadline: discard solves slower than ``params.max_solve_time`` (default; off for
    simulated trials, which must be reproducible whatever the machine's load).
    Construction builds, compiles and warms up the problem (≈ 0.3 s), so no trial tick pays it.

    Beyond the Strategy interface: ``formulation`` (:class:`MPVAProblem`), ``problem`` (its
    cvxpy problem, DPP), ``compiled`` (the :class:`CompiledQP`, direct backend), ``last_plan``
    (:class:`MPVAPlan` of the last accepted solve), ``last_target`` (K_t of eq. 11 [N/m]),
    ``solves``, ``inaccurate``, ``guarded`` (counters) and ``last_error`` (why the last
    fallback happened).
    """

    name = "mpva"

    def __init__(
        self,
        params: MPVAParams,
        backend: Backend = "direct",
        proximal: float | None = None,
        enforce_deadline: bool = True,
    ) -> None:
        super().__init__()
        #: Discard a solve slower than max_solve_time (real time). Off in simulated trials,
        #: whose results must not depend on how busy the machine was: a late solve is then
        #: counted in ``stats.late`` and used.
        self.enforce_deadline = enforce_deadline
        if proximal is None:
            proximal = params.proximal
        #: The condensed QP: scaling, move blocking, the cvxpy problem, its parameter values.
        self.formulation = MPVAProblem(params, proximal, params.damping_cap)
        if backend not in ("direct", "cvxpy"):
            raise ValueError(f"unknown MPVA backend {backend!r}; valid: direct, cvxpy")
        self.params = params
        self.backend = backend
        self.horizon = params.horizon
        n = params.horizon
        # Row a of _shifted: the plan's step each nominal step takes when the plan is a ticks
        # old (the last step held), for every age 0..N.
        self._shifted = np.minimum(np.arange(n)[None, :] + np.arange(n + 1)[:, None], n - 1)
        self.damping_cap = self.formulation.damping_cap
        self.problem = self.formulation.problem
        self.solver_settings = dict(SOLVER_SETTINGS)
        #: Counters beyond StrategyStats: solves run, solutions Clarabel flagged inaccurate,
        #: ticks where the passivity guard limited a stiffness increase.
        self.solves = 0
        self.inaccurate = 0
        self.guarded = 0
        self.last_error = ""
        self.last_plan: MPVAPlan | None = None
        #: Target stiffness K_t of eq. (11) at the last solve [N/m], per axis.
        self.last_target: np.ndarray = np.full(3, params.k_max)
        self.target = TargetStiffness(params.k_min, params.k_max, params.target_filter)
        self._clear_history(np.full(3, params.k_max), REFERENCE_MASS)
        self.compiled: CompiledQP | None = None
        if backend == "direct":
            self.compiled = CompiledQP(
                self.problem,
                self.formulation.parameters,
                self.formulation.variables,
                self.solver_settings,
            )
        self._warm_up()

    # ------------------------------------------------------------------------------------
    # Solving
    # ------------------------------------------------------------------------------------

    def _warm_up(self) -> None:
        """Solve once at a representative state so that all one-time work (cvxpy's compile,
        Clarabel's allocation) happens now, not at the first tick of a trial."""
        self._load(
            np.full(3, 0.01),
            np.full(3, 0.02),
            np.full(3, 5.0),
            np.full(3, 0.5 * (self.params.k_min + self.params.k_max)),
            REFERENCE_MASS,
            REFERENCE_DT,
        )
        self._run_solver()

    def _load(
        self,
        deviation: np.ndarray,
        rate: np.ndarray,
        force: np.ndarray,
        k_target: np.ndarray,
        mass: float,
        dt: float,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linearize at the previous plan shifted by its age, condense and load the parameters;
        returns the nominal states and the condensed prediction (see
        :meth:`MPVAProblem.parameter_values`)."""
        idx = self._shifted[self._plan_age]
        values, delta, w, jac = self.formulation.parameter_values(
            deviation,
            rate,
            force,
            k_target,
            mass,
            dt,
            k_bar=self._plan_k[:, idx],
            d_bar=self._plan_d[:, idx],
            k_applied=self._k_applied,
        )
        if self.compiled is not None:
            self.compiled.set_vector(self.formulation.theta)
        else:
            for name, value in values.items():
                self.formulation.parameters[name].value = value
        return delta, w, jac

    def _run_solver(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, float]:
        """Solve at the loaded parameters: scaled K, D, slack, inaccurate flag, Clarabel time.

        Raises SolveError (or whatever the solver raises) when there is no usable solution.
        """
        if self.compiled is not None:
            sol = self.compiled.solve()
            return (
                sol["ks"],
                sol["ds"],
                sol["slack"],
                self.compiled.last_status == "AlmostSolved",
                self.compiled.last_solve_time,
            )
        self.problem.solve(solver=cp.CLARABEL, warm_start=True, **self.solver_settings)  # type: ignore[no-untyped-call]  # cvxpy leaves Problem.solve unannotated
        status = self.problem.status
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            raise SolveError(f"cvxpy status {status}")
        stats = self.problem.solver_stats
        # An optimal (or optimal-inaccurate) solve has set every variable's value.
        return (
            cast(np.ndarray, self.formulation.ks.value),
            cast(np.ndarray, self.formulation.ds.value),
            cast(np.ndarray, self.formulation.slack.value),
            status == cp.OPTIMAL_INACCURATE,
            float(stats.solve_time or 0.0),
        )

    # ------------------------------------------------------------------------------------
    # Strategy
    # ------------------------------------------------------------------------------------

    def _clear_history(self, k0: np.ndarray, mass: float) -> None:
        p = self.params
        self._k_applied = np.clip(np.asarray(k0, dtype=float), p.k_min, p.k_max)
        self._d_applied = critical_damping(self._k_applied, mass)
        self._hold_plan()

    def _hold_plan(self) -> None:
        """Plan = hold the applied gains; the next tick solves."""
        n = self.horizon
        self._plan_k = np.repeat(self._k_applied[:, None], n, axis=1)
        self._plan_d = np.repeat(self._d_applied[:, None], n, axis=1)
        self._plan_age = 0
        self._solve_due = True

    def reset(self, observation: Observation) -> Gains:
        """Start a trial: the target stiffness of the first observation, critical damping."""
        self.stats = StrategyStats()
        self.solves = self.inaccurate = self.guarded = 0
        self.last_error = ""
        self.last_plan = None
        k0 = self.target.reset(observation.interpretation)
        self.last_target = k0
        self._clear_history(k0, observation.mass)
        return Gains(self._k_applied.copy(), self._d_applied.copy())

    def update(self, observation: Observation) -> Gains:
        """Gains for this tick: a fresh MPC solution, the next step of the current plan, or,
        when a solve fails or is late, the held stiffness with at least critical damping."""
        t0 = time.perf_counter()
        dev = np.asarray(observation.deviation, dtype=float)
        rate = np.asarray(observation.deviation_rate, dtype=float)
        force = np.asarray(observation.force, dtype=float)
        mass, dt = float(observation.mass), float(observation.dt)
        # On floats: for three values numpy's isfinite().all() costs more than the check.
        dev_f, rate_f = dev.tolist(), rate.tolist()
        finite = (
            all(map(math.isfinite, dev_f))
            and all(map(math.isfinite, rate_f))
            and all(map(math.isfinite, force.tolist()))
            and math.isfinite(mass)
            and mass > 0
            and math.isfinite(dt)
            and dt > 0
        )
        if math.isfinite(dt) and dt > 0:
            self.last_target = self.target.update(observation.interpretation, dt)
        if not finite:
            self.stats.failures += 1
            self.last_error = "non-finite observation (deviation, rate, force, mass or dt)"
            k, d = self._hold(mass if np.isfinite(mass) and mass > 0 else REFERENCE_MASS)
        elif self._solve_due or self._plan_age + 1 >= self.params.solve_every:
            k, d = self._solve_tick(dev, rate, force, dev_f, rate_f, mass, dt, t0)
        else:
            self._plan_age += 1
            j = min(self._plan_age, self.horizon - 1)
            k, d = self._safe(
                self._plan_k[:, j], self._plan_d[:, j], dev_f, rate_f, mass, dt, _NO_ALLOWANCE
            )
        self._k_applied, self._d_applied = k, d
        self.stats.updates += 1
        elapsed = time.perf_counter() - t0
        self.stats.last_compute_time = elapsed
        return Gains(k.copy(), d.copy())

    def _solve_tick(
        self,
        dev: np.ndarray,
        rate: np.ndarray,
        force: np.ndarray,
        dev_f: list[float],
        rate_f: list[float],
        mass: float,
        dt: float,
        t0: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Run one RTI solve and return the gains to apply (or the safe hold). dev_f, rate_f:
        dev and rate as lists of floats."""
        p = self.params
        # Ticks since the plan the nominal trajectory is shifted from was solved.
        self._plan_age = 1 if self._solve_due else min(self._plan_age + 1, self.horizon)
        k_target = self.last_target
        self.solves += 1
        try:
            delta, w, jac = self._load(dev, rate, force, k_target, mass, dt)
            ks, ds, ss, inaccurate, solve_time = self._run_solver()
        except Exception as exc:  # noqa: BLE001 - any solver failure must fall back safely
            self.stats.failures += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return self._hold(mass)
        wall = time.perf_counter() - t0
        u = np.concatenate([ks, ds], axis=1)
        if not (np.isfinite(u).all() and np.isfinite(ss).all()):
            self.stats.failures += 1
            self.last_error = "solver returned non-finite values"
            return self._hold(mass)
        if wall > p.max_solve_time:
            self.stats.late += 1
            self.last_error = f"solve took {wall * 1e3:.2f} ms > {p.max_solve_time * 1e3:.2f} ms"
            if self.enforce_deadline:
                return self._hold(mass)
        self.inaccurate += int(inaccurate)
        qp = self.formulation
        k_blocks = ks * p.k_max
        d_blocks = ds * qp.d_scale
        # Each block's gains over its steps: the product with the 0/1 blocking matrix, which
        # has one unit term per step, so the repeat is exact.
        k_plan = k_blocks.repeat(qp.block_size, axis=1)
        d_plan = d_blocks.repeat(qp.block_size, axis=1)
        slack = np.maximum(ss, 0.0) * p.power_scale
        k_before = np.concatenate([self._k_applied[:, None], k_blocks[:, :-1]], axis=1)
        starts = slice(0, qp.horizon, qp.block_size)  # qp.starts, as a view
        dstart, wstart = delta[:, starts], w[:, starts]
        self.last_plan = MPVAPlan(
            stiffness=k_plan,
            damping=d_plan,
            slack=slack,
            storage=0.5 * dstart * dstart * (k_blocks - k_before) / dt,
            dissipation=d_blocks * wstart * wstart,
            deviation=delta + jac[:, :, -1] + (jac[:, :, :-1] @ u[:, :, None])[:, :, 0],
            target=k_target,
            inaccurate=inaccurate,
            solve_time=solve_time,
            wall_time=wall,
        )
        self._plan_k, self._plan_d = k_plan, d_plan
        self._plan_age = 0
        self._solve_due = False
        k, d = self._safe(k_plan[:, 0], d_plan[:, 0], dev_f, rate_f, mass, dt, slack[:, 0].tolist())
        self._plan_k[:, 0], self._plan_d[:, 0] = k, d
        return k, d

    def _safe(
        self,
        k: np.ndarray,
        d: np.ndarray,
        dev: Sequence[float],
        rate: Sequence[float],
        mass: float,
        dt: float,
        allowance: Sequence[float],
    ) -> tuple[np.ndarray, np.ndarray]:
        """Clip to the bounds, raise damping to critical, cap it, and limit a stiffness increase
        so that ½ δ² ΔK/dt ≤ D w² + allowance per axis at the measured state."""
        # Per axis on Python floats, the same IEEE operations numpy's clip, where and sqrt do
        # on three-element arrays, without their per-call cost.
        p = self.params
        k_min, k_max = p.k_min, p.k_max
        cap = self.damping_cap * _critical(k_max, mass)
        k_out, d_out = [], []
        guarded = False
        axes = zip(
            k.tolist(), d.tolist(), dev, rate, self._k_applied.tolist(), allowance, strict=True
        )
        for k_i, d_i, x, v, k_now, extra in axes:
            k_i = min(max(k_i if math.isfinite(k_i) else k_now, k_min), k_max)
            d_i = min(max(d_i if math.isfinite(d_i) else cap, _critical(k_i, mass)), cap)
            budget = d_i * v * v + max(extra, 0.0)
            storage = 0.5 * x * x * (k_i - k_now) / dt
            if storage > budget * (1.0 + 1e-6) + 1e-9:
                guarded = True
                dk_max = 2.0 * dt * budget / max(x * x, 1e-300)
                k_i = min(max(min(k_i, k_now + dk_max), k_min), k_max)
                d_i = min(max(d_i, _critical(k_i, mass)), cap)
            k_out.append(k_i)
            d_out.append(d_i)
        self.guarded += guarded
        return np.array(k_out), np.array(d_out)

    def _hold(self, mass: float) -> tuple[np.ndarray, np.ndarray]:
        """The safe passive gain: stiffness held (K̇ = 0), damping at least critical."""
        k = self._k_applied.copy()
        cap = self.damping_cap * float(critical_damping(self.params.k_max, mass))
        d = np.clip(self._d_applied, critical_damping(k, mass), cap)
        self._k_applied, self._d_applied = k, d
        self._hold_plan()
        return k, d
