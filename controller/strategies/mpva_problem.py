"""The condensed MPVA QP: scaling, move blocking, the DPP cvxpy problem and its parameter values.

The formulation (prediction model, cost, constraints, scaling and the reasons for each choice)
is documented in :mod:`controller.strategies.mpva`, the strategy that solves this problem once
per tick. :class:`MPVAProblem` builds the parametrized problem once for one parameter set, and
:meth:`MPVAProblem.parameter_values` linearizes the bilinear admittance model at a nominal gain
sequence (real-time iteration), condenses the prediction in numpy and returns the value of
every parameter; the caller loads them into cvxpy's parameters or a
:class:`~controller.strategies.compiled_qp.CompiledQP`.
"""

from __future__ import annotations

from typing import cast

import cvxpy as cp
import numpy as np

from data.config import DEFAULT_VIRTUAL_MASS, MPVAParams

from .target import critical_damping

#: Virtual mass the damping scale is computed with [kg] (AdmittanceConfig's default K_m).
REFERENCE_MASS = DEFAULT_VIRTUAL_MASS
#: Damping cap as a multiple of the critical damping at k_max. The critical-damping tangent at
#: K̄ reaches (r + 1/r)/2 times that at K = k_max, r = √(K̄/k_max): 2.07 for the paper's
#: k_min/k_max = 1/15, so a cap of 3 leaves the stiffness range free and only stops runaway
#: damping (e.g. when passivity would need D w² to cover a large stiffness step).
DAMPING_CAP = MPVAParams().damping_cap


class MPVAProblem:
    """MPVA's QP for one parameter set, all three axes in one problem, built once (DPP).

    proximal: ρ of the proximal term (0 gives eq. 6 as written); damping_cap: the damping cap as
    a multiple of critical damping at k_max. Variables (scaled): ``ks`` K_b/k_max, ``ds``
    D_b/d_s, ``slack`` s_b/p_s, each (3, nb); ``parameters`` the cvxpy parameters by name;
    ``problem`` the cvxpy problem. Move blocking: ``block_of`` step -> block index, ``blocking``
    the 0/1 matrix (N, nb), ``starts`` each block's first step.
    """

    def __init__(self, params: MPVAParams, proximal: float, damping_cap: float) -> None:
        self.proximal = float(proximal)
        if not (np.isfinite(self.proximal) and self.proximal >= 0):
            raise ValueError(f"MPVA proximal weight must be finite and >= 0, got {proximal}")
        self.damping_cap = float(damping_cap)
        if not (np.isfinite(self.damping_cap) and self.damping_cap >= 1.0):
            raise ValueError(f"MPVA damping cap must be finite and >= 1, got {self.damping_cap}")
        self.params = params
        self.horizon = params.horizon
        self.block_size = params.block_size
        self.n_blocks = params.horizon // params.block_size
        #: Damping scale d_s: critical damping at k_max for the reference mass [N s/m].
        self.d_scale = float(critical_damping(params.k_max, REFERENCE_MASS))
        self.block_of = np.arange(self.horizon) // self.block_size
        self.blocking = (self.block_of[:, None] == np.arange(self.n_blocks)[None, :]).astype(float)
        self.starts = np.arange(self.n_blocks) * self.block_size
        #: √Q/e_s on δ_2..δ_{N-1}, √Q_n/e_s on δ_N.
        self.track_weights = np.full(self.horizon - 1, np.sqrt(params.q)) / params.error_scale
        self.track_weights[-1] = np.sqrt(params.q_n) / params.error_scale
        self._build()

    @property
    def variables(self) -> dict[str, cp.Variable]:
        """The scaled variables by the names the solution is returned under."""
        return {"ks": self.ks, "ds": self.ds, "slack": self.slack}

    def _build(self) -> None:
        """Build the parametrized QP once (DPP)."""
        p = self.params
        nb, nu = self.n_blocks, 2 * self.n_blocks
        self.ks = cp.Variable((3, nb), name="K_scaled")
        self.ds = cp.Variable((3, nb), name="D_scaled")
        self.slack = cp.Variable((3, nb), name="s_scaled")
        self.parameters: dict[str, cp.Parameter] = {
            "c0": cp.Parameter((3, nb), name="crit_c0"),
            "c1": cp.Parameter((3, nb), name="crit_c1"),
            "d_cap": cp.Parameter((3, nb), name="D_cap"),
            "alpha": cp.Parameter((3, nb), name="storage_coef"),
            # α_0 K_{-1}: block 0's storage coefficient times the applied stiffness, one
            # parameter because a product of two parameters is not DPP.
            "alpha_k_prev": cp.Parameter((3, 1), name="storage_coef_K_prev"),
            "gamma": cp.Parameter((3, nb), name="dissipation_coef"),
        }
        for i in range(3):
            self.parameters[f"L{i}"] = cp.Parameter((nu, nu), name=f"cost_L{i}")
            self.parameters[f"l{i}"] = cp.Parameter(nu, name=f"cost_l{i}")
        par = self.parameters
        # Tracking, stiffness-target and damping-target terms are one least-squares residual
        # per axis in u_i = [K_i/k_max, D_i/d_s], compressed to its triangular factor in numpy
        # (parameter_values); the slack term stays separate.
        cost = p.beta * cp.sum_squares(self.slack)
        for i in range(3):
            u_i = cp.hstack([self.ks[i], self.ds[i]])
            cost = cost + cp.sum_squares(par[f"L{i}"] @ u_i + par[f"l{i}"])
        d_crit = cp.multiply(par["c1"], self.ks) + par["c0"]
        alpha = par["alpha"]
        stored_before: cp.Expression = par["alpha_k_prev"]
        if nb > 1:
            stored_before = cp.hstack([stored_before, cp.multiply(alpha[:, 1:], self.ks[:, :-1])])
        constraints = [
            self.ks >= p.k_min / p.k_max,
            self.ks <= 1.0,
            self.ds >= d_crit,
            self.ds <= par["d_cap"],
            self.slack >= 0,
            cp.multiply(alpha, self.ks) - stored_before - cp.multiply(par["gamma"], self.ds)
            <= self.slack,
        ]
        self.problem = cp.Problem(cp.Minimize(cost), constraints)
        assert self.problem.is_dpp(), "MPVA problem must be DPP (no products of parameters)"

    def parameter_values(
        self,
        deviation: np.ndarray,
        rate: np.ndarray,
        force: np.ndarray,
        k_target: np.ndarray,
        mass: float,
        dt: float,
        *,
        k_bar: np.ndarray,
        d_bar: np.ndarray,
        k_applied: np.ndarray,
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
        """Linearize at the nominal trajectory and condense.

        k_bar, d_bar: the nominal gains K̄_k, D̄_k (3, N) the products are linearized at (the
        previous plan shifted); k_applied: K_{−1}, the stiffness applied now (3,).

        Returns every parameter's value by name, the nominal states δ̄ and w̄ (3, N + 1) and
        the condensed prediction J (3, N + 1, 2 nb + 1): δ_j ≈ δ̄_j + J[:, j, :-1] u + J[:, j, -1]
        for the scaled gains u = [K_b/k_max, D_b/d_s].
        """
        p = self.params
        n, nb = self.horizon, self.n_blocks
        nu = 2 * nb
        h = dt / mass
        # Augmented state [δ, w, 1] per axis; column 0 of S carries the nominal trajectory,
        # column k + 1 the response to a unit impulse added to w_{k+1}. One batched 3x3 product
        # per step instead of a dozen small numpy operations.
        a_aug = np.zeros((3, n, 3, 3))
        a_aug[:, :, 0, 0] = 1.0
        a_aug[:, :, 0, 1] = dt
        a_aug[:, :, 1, 0] = -h * k_bar
        a_aug[:, :, 1, 1] = 1.0 - h * d_bar
        a_aug[:, :, 1, 2] = (h * force)[:, None]
        a_aug[:, :, 2, 2] = 1.0
        s_mat = np.zeros((3, 3, n + 1))
        s_mat[:, 0, 0] = deviation
        s_mat[:, 1, 0] = rate
        s_mat[:, 2, 0] = 1.0
        traj = np.empty((3, n + 1, 2, n + 1))
        traj[:, 0] = s_mat[:, :2]
        for k in range(n):
            s_mat = a_aug[:, k] @ s_mat
            s_mat[:, 1, k + 1] += 1.0
            traj[:, k + 1] = s_mat[:, :2]
        delta = traj[:, :, 0, 0]
        w = traj[:, :, 1, 0]
        impulse = traj[:, :, 0, 1:]  # (3, N + 1, N): dδ_j / d(impulse into w_{k+1})
        # Linearized input at step k: −h (δ̄_k ΔK_k + w̄_k ΔD_k), ΔK_k = k_max u_K,b(k) − K̄_k.
        forcing = np.zeros((3, n, nu + 1))
        steps = np.arange(n)
        forcing[:, steps, self.block_of] = -h * p.k_max * delta[:, :n]
        forcing[:, steps, nb + self.block_of] = -h * self.d_scale * w[:, :n]
        forcing[:, :, nu] = h * (delta[:, :n] * k_bar + w[:, :n] * d_bar)
        jac = impulse @ forcing  # (3, N + 1, nu + 1)
        # Least-squares residual rows: tracking of δ_2..δ_N (δ_0, δ_1 do not depend on u),
        # stiffness target and damping target (critical damping's tangent at the nominal K).
        k_blk = np.maximum(k_bar @ self.blocking / self.block_size, p.k_min)
        sq = np.sqrt(mass * k_blk)
        c0 = sq / self.d_scale
        c1 = (mass / sq) * p.k_max / self.d_scale
        n_track = n - 1
        rows = np.zeros((3, n_track + 2 * nb + nu, nu + 1))
        rows[:, :n_track] = jac[:, 2:]
        rows[:, :n_track, nu] += delta[:, 2:]
        rows[:, :n_track] *= self.track_weights[None, :, None]
        blocks = np.arange(nb)
        rk, rd = np.sqrt(p.r_k * self.block_size), np.sqrt(p.r_d * self.block_size)
        rows[:, n_track + blocks, blocks] = rk
        rows[:, n_track : n_track + nb, nu] = -rk * (k_target / p.k_max)[:, None]
        rows[:, n_track + nb + blocks, nb + blocks] = rd
        rows[:, n_track + nb + blocks, blocks] = -rd * c1
        rows[:, n_track + nb : n_track + 2 * nb, nu] = -rd * c0
        # Proximal rows √(ρ bs) (u − ū): keep the solution near the linearization point.
        if self.proximal > 0:
            rp = np.sqrt(self.proximal * self.block_size)
            u_bar = np.concatenate(
                [
                    k_bar @ self.blocking / (self.block_size * p.k_max),
                    d_bar @ self.blocking / (self.block_size * self.d_scale),
                ],
                axis=1,
            )
            first = n_track + 2 * nb
            rows[:, first + np.arange(nu), np.arange(nu)] = rp
            rows[:, first:, nu] = -rp * u_bar
        # Stiffness-rate rows √r_rate (u_K,b − u_K,b−1), u_K,−1 the applied stiffness: K̇ costs
        # directly, referenced to what is applied rather than to the linearization point.
        if p.r_rate > 0:
            rr = np.sqrt(p.r_rate)
            rate = np.zeros((3, nb, nu + 1))
            rate[:, blocks, blocks] = rr
            rate[:, blocks[1:], blocks[:-1]] = -rr
            rate[:, 0, nu] = -rr * k_applied / p.k_max
            rows = np.concatenate([rows, rate], axis=1)
        # (3, nu + 1, nu + 1): rows >= nu + 1 always. mode="r" returns R alone (numpy's stub
        # types every mode as the (Q, R) pair).
        r_fac = cast(np.ndarray, np.linalg.qr(rows, mode="r"))
        values: dict[str, np.ndarray] = {}
        for i in range(3):
            values[f"L{i}"] = r_fac[i, :nu, :nu]
            values[f"l{i}"] = r_fac[i, :nu, nu]
        values["c0"] = c0
        values["c1"] = c1
        values["d_cap"] = np.full(
            (3, nb), self.damping_cap * float(critical_damping(p.k_max, mass)) / self.d_scale
        )
        ds = delta[:, self.starts]
        ws = w[:, self.starts]
        alpha = 0.5 * ds * ds * p.k_max / (dt * p.power_scale)
        values["alpha"] = alpha
        values["alpha_k_prev"] = (alpha[:, 0] * k_applied / p.k_max)[:, None]
        values["gamma"] = self.d_scale * ws * ws / p.power_scale
        return values, delta, w, jac
