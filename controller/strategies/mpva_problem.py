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

import math

import cvxpy as cp
import numpy as np
from numpy.lib.stride_tricks import as_strided
from scipy.linalg.lapack import dgeqrf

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
    the 0/1 matrix (N, nb), ``starts`` each block's first step. ``theta`` and ``values``: the
    parameter values of the last :meth:`parameter_values` call, flat and by name.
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
        self._start_steps = slice(0, self.horizon, self.block_size)
        #: √Q/e_s on δ_2..δ_{N-1}, √Q_n/e_s on δ_N.
        self.track_weights = np.full(self.horizon - 1, np.sqrt(params.q)) / params.error_scale
        self.track_weights[-1] = np.sqrt(params.q_n) / params.error_scale
        self._build()
        self._allocate()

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

    def _allocate(self) -> None:
        """Preallocate the condensing's work arrays once and set their constant entries.

        Every array keeps its shape from tick to tick and most entries never change (the
        transition's structure, the unit weights of the target, proximal and rate rows, the
        zeros), so a tick writes only the entries that depend on its inputs, mostly through
        ufuncs' ``out=`` on views: on arrays this small numpy's per-call cost is the cost.
        """
        p = self.params
        n, nb, bs = self.horizon, self.n_blocks, self.block_size
        nu = 2 * nb
        #: Every parameter's value, in the order of ``parameters``, each flattened in Fortran
        #: order (cvxpy's order, the θ of :meth:`CompiledQP.set_vector`).
        self.theta = np.zeros(sum(par.size for par in self.parameters.values()))
        #: The parameters' values by name: views into ``theta``.
        self.values: dict[str, np.ndarray] = {}
        offset: dict[str, int] = {}
        col = 0
        for name, par in self.parameters.items():
            self.values[name] = self.theta[col : col + par.size].reshape(par.shape, order="F")
            offset[name] = col
            col += par.size
        # (dt, mass) the dt-dependent transition entries and the damping cap were set for.
        self._dt = self._mass = math.nan
        self._rk = np.sqrt(p.r_k * bs)
        self._rd = np.sqrt(p.r_d * bs)
        self._rp = np.sqrt(self.proximal * bs)
        self._rr = np.sqrt(p.r_rate)
        # The augmented states [δ, w, 1] of the three axes stacked (row 3 i + r: axis i, entry
        # r) and their block-diagonal transition, per axis [[1, dt, 0], [−hK̄, 1 − hD̄, hf],
        # [0, 0, 1]]: one 9x9 product per step instead of three 3x3 ones. The off-diagonal zero
        # terms add exact zeros to each dot product, so the values are those of the per-axis
        # products; step-major, so each step's operands are disjoint blocks, which numpy's
        # overlap check of the in-place product clears at once.
        self._transition = np.zeros((n, 9, 9))
        flat = self._transition.reshape(n, 81)  # entry (3 i + r, 3 i + c) at 30 i + 9 r + c
        flat[:, 0::30] = 1.0
        flat[:, 20::30] = 1.0
        self._tr_dt, self._tr_k, self._tr_d, self._tr_f = (flat[:, c::30] for c in (1, 9, 10, 11))
        # traj[j, :, 0] holds the nominal augmented states at step j; traj[j, :, m] for m >= 1
        # the responses at step j to a unit impulse added to w_m.
        self._traj = np.zeros((n + 1, 9, n + 1))
        self._traj[0, 2::3, 0] = 1.0
        self._steps = [
            (self._transition[k], self._traj[k], self._traj[k + 1], self._traj[k + 1, 1::3, k + 1])
            for k in range(n)
        ]
        self._delta = self._traj[:, 0::3, 0].T
        self._w = self._traj[:, 1::3, 0].T
        #: dδ_j/d(impulse into w_{k+1}), (3, N + 1, N).
        self._impulse = self._traj[:, 0::3, 1:].transpose(1, 0, 2)
        # Linearized input per step and gain (the last column: the constant term), and views of
        # the entries a step's own block owns: forcing[:, b bs + s, b] (stiffness) and
        # forcing[:, b bs + s, nb + b] (damping) as (3, nb, bs).
        self._forcing = np.zeros((3, n, nu + 1))
        s_axis, s_step, s_col = self._forcing.strides
        own = ((3, nb, bs), (s_axis, bs * s_step + s_col, s_step))
        self._forcing_k = as_strided(self._forcing, *own)
        self._forcing_d = as_strided(self._forcing[:, :, nb:], *own)
        self._delta_steps = self._delta[:, :n].reshape(3, nb, bs)
        self._w_steps = self._w[:, :n].reshape(3, nb, bs)
        self._delta_starts = self._delta[:, :n:bs]
        self._w_starts = self._w[:, :n:bs]
        #: dδ_j/d[u, 1].
        self._jac = np.zeros((3, n + 1, nu + 1))
        n_track = n - 1
        self._n_track = n_track
        n_rows = n_track + 2 * nb + (nu if self.proximal > 0 else 0) + (nb if p.r_rate > 0 else 0)
        # The least-squares rows (3, rows, nu + 1), stored so that each axis' matrix is in
        # Fortran order: LAPACK's QR then takes it without a transposing copy.
        rows_f = np.zeros((3, nu + 1, n_rows))
        self._rows_f = rows_f
        self._rows = rows_f.transpose(0, 2, 1)
        self._rows_const = rows_f[:, nu]  # (3, rows): each row's constant term
        self._qr = np.zeros_like(rows_f)
        # parameter_values reads R from _qr itself: f2py hands LAPACK a Fortran-ordered float64
        # array as it is when asked to overwrite it.
        if not np.shares_memory(dgeqrf(self._qr[0].T, overwrite_a=True)[0], self._qr):
            raise RuntimeError("scipy's dgeqrf did not factorize in place")
        blocks = np.arange(nb)
        rows = self._rows
        rows[:, n_track + blocks, blocks] = self._rk
        rows[:, n_track + nb + blocks, nb + blocks] = self._rd
        # Damping-target row b's stiffness entry, rows[:, n_track + nb + b, b], as (3, nb).
        first = n_track + nb
        self._d_target_k = rows_f.reshape(3, -1)[:, first :: n_rows + 1][:, :nb]
        first = n_track + 2 * nb
        if self.proximal > 0:
            rows[:, first + np.arange(nu), np.arange(nu)] = self._rp
            first += nu
        self._rate_row = first
        if p.r_rate > 0:
            rows[:, first + blocks, blocks] = self._rr
            rows[:, first + blocks[1:], blocks[:-1]] = -self._rr
        # Where R's entries go in θ: L_i's upper triangle and l_i; L_i's strictly lower
        # triangle stays zero in θ (never written).
        src, dst = [], []
        for i in range(3):
            base = i * (nu + 1) * n_rows  # axis i of _qr, (nu + 1, rows) C = (rows, nu + 1) F
            for c in range(nu):
                for r in range(c + 1):
                    src.append(base + c * n_rows + r)
                    dst.append(offset[f"L{i}"] + c * nu + r)
            for r in range(nu):
                src.append(base + nu * n_rows + r)
                dst.append(offset[f"l{i}"] + r)
        self._r_src, self._r_dst = np.array(src), np.array(dst)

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

        Returns every parameter's value by name (``values``; also flat in ``theta``), the
        nominal states δ̄ and w̄ (3, N + 1) and the condensed prediction J (3, N + 1, 2 nb + 1):
        δ_j ≈ δ̄_j + J[:, j, :-1] u + J[:, j, -1] for the scaled gains u = [K_b/k_max, D_b/d_s].
        All are views into arrays the next call overwrites. Each operation is the one the
        formulas name, in their order, so the values do not depend on how they are batched.
        """
        p = self.params
        nb, bs = self.n_blocks, self.block_size
        nu = 2 * nb
        n_track = self._n_track
        values = self.values
        h = dt / mass
        if dt != self._dt:
            self._tr_dt[...] = dt
            self._dt = dt
        if mass != self._mass:
            values["d_cap"].fill(
                self.damping_cap * float(critical_damping(p.k_max, mass)) / self.d_scale
            )
            self._mass = mass
        np.multiply(k_bar.T, -h, out=self._tr_k)
        np.multiply(d_bar.T, h, out=self._tr_d)
        np.subtract(1.0, self._tr_d, out=self._tr_d)
        np.multiply(force, h, out=self._tr_f)
        traj = self._traj
        traj[0, 0::3, 0] = deviation
        traj[0, 1::3, 0] = rate
        # One product per step, written in place, then the step's impulses (the product
        # leaves their column at zero). The full product over all N + 1 columns on every step,
        # though columns not yet excited stay zero: BLAS picks its kernel by shape, and a
        # narrower product rounds differently in the last bit.
        for transition, state, out, impulse in self._steps:
            np.matmul(transition, state, out=out)
            impulse.fill(1.0)
        delta, w = self._delta, self._w
        n = self.horizon
        # Linearized input at step k: −h (δ̄_k ΔK_k + w̄_k ΔD_k), ΔK_k = k_max u_K,b(k) − K̄_k.
        forcing = self._forcing
        np.multiply(self._delta_steps, -h * p.k_max, out=self._forcing_k)
        np.multiply(self._w_steps, -h * self.d_scale, out=self._forcing_d)
        constant = forcing[:, :, nu]
        np.multiply(delta[:, :n], k_bar, out=constant)
        constant += w[:, :n] * d_bar
        constant *= h
        jac = self._jac
        np.matmul(self._impulse, forcing, out=jac)
        # Least-squares residual rows: tracking of δ_2..δ_N (δ_0, δ_1 do not depend on u),
        # stiffness target and damping target (critical damping's tangent at the nominal K).
        k_sum = k_bar @ self.blocking
        k_blk = np.maximum(k_sum / bs, p.k_min)
        sq = np.sqrt(mass * k_blk)
        c0, c1 = values["c0"], values["c1"]
        np.divide(sq, self.d_scale, out=c0)
        np.divide((mass / sq) * p.k_max, self.d_scale, out=c1)
        track = self._rows[:, :n_track]
        track[...] = jac[:, 2:]
        track[:, :, nu] += delta[:, 2:]
        track *= self.track_weights[None, :, None]
        const = self._rows_const
        np.multiply((k_target / p.k_max)[:, None], -self._rk, out=const[:, n_track : n_track + nb])
        np.multiply(c1, -self._rd, out=self._d_target_k)
        np.multiply(c0, -self._rd, out=const[:, n_track + nb : n_track + 2 * nb])
        # Proximal rows √(ρ bs) (u − ū): keep the solution near the linearization point.
        if self.proximal > 0:
            first = n_track + 2 * nb
            u_k = const[:, first : first + nb]
            np.divide(k_sum, bs * p.k_max, out=u_k)
            u_k *= -self._rp
            u_d = const[:, first + nb : first + nu]
            np.divide(d_bar @ self.blocking, bs * self.d_scale, out=u_d)
            u_d *= -self._rp
        # Stiffness-rate rows √r_rate (u_K,b − u_K,b−1), u_K,−1 the applied stiffness: K̇ costs
        # directly, referenced to what is applied rather than to the linearization point.
        if p.r_rate > 0:
            rate_const = const[:, self._rate_row]
            np.multiply(k_applied, -self._rr, out=rate_const)
            rate_const /= p.k_max
        # R of each axis' rows (rows >= nu + 1 always), by LAPACK's Householder QR in place
        # on a copy: numpy's batched qr costs twice as much here in argument handling.
        qr = self._qr
        np.copyto(qr, self._rows_f)
        for i in range(3):
            dgeqrf(qr[i].T, overwrite_a=True)
        self.theta[self._r_dst] = qr.reshape(-1)[self._r_src]
        alpha = values["alpha"]
        ds = self._delta_starts
        np.multiply(ds, 0.5, out=alpha)
        alpha *= ds
        alpha *= p.k_max
        alpha /= dt * p.power_scale
        prev = values["alpha_k_prev"][:, 0]
        np.multiply(alpha[:, 0], k_applied, out=prev)
        prev /= p.k_max
        gamma = values["gamma"]
        ws = self._w_starts
        np.multiply(ws, self.d_scale, out=gamma)
        gamma *= ws
        gamma /= p.power_scale
        return values, delta, w, jac
