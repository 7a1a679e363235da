"""A DPP cvxpy problem compiled once to Clarabel's data and solved with in-place data updates.

Generic (nothing MPVA-specific): :class:`CompiledQP` takes any DPP cvxpy problem whose named
variables reach the solver unchanged. MPVA's strategy (:mod:`controller.strategies.mpva`) uses it
for its default ``"direct"`` backend; its module docstring says why (≈ 2 ms of cvxpy's per-call
Python work saved per tick).
"""

from __future__ import annotations

import time

import clarabel
import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import dims_to_solver_cones


class SolveError(RuntimeError):
    """Clarabel did not return a usable solution."""


class CompiledQP:
    """A DPP cvxpy problem compiled once for Clarabel.

    DPP makes Clarabel's data (P, q, A, b) an affine function of the parameter values. At
    build the map is recorded column by column with cvxpy's own ``apply_parameters`` (one probe
    per scalar parameter) on a fixed sparsity pattern; each solve is then a gather of the
    parameter values into that pattern and an in-place update of a persistent Clarabel solver,
    skipping cvxpy's per-call Python work (re-stuffing matrices, inverting the reduction chain,
    computing the objective value).
    """

    def __init__(
        self,
        problem: cp.Problem,
        parameters: dict[str, cp.Parameter],
        variables: dict[str, cp.Variable],
        settings: dict[str, object],
    ) -> None:
        if not problem.is_dpp():
            raise ValueError("CompiledQP needs a DPP problem")
        for par in parameters.values():
            if par.value is None:
                par.value = np.zeros(par.shape)
        data, _, _ = problem.get_problem_data(cp.CLARABEL)
        prog = data[cp.settings.PARAM_PROB]
        self.parameters = parameters
        self.variables = variables
        self._order = list(parameters)
        sizes = [parameters[n].size for n in self._order]
        self._slices = {}
        col = 0
        for name, size in zip(self._order, sizes, strict=True):
            self._slices[name] = slice(col, col + size)
            col += size
        self.n_theta = col
        self._var_slices = {}
        for name, var in variables.items():
            if var.id not in prog.var_id_to_col:
                raise ValueError(f"variable {name} does not reach the solver unchanged")
            start = prog.var_id_to_col[var.id]
            self._var_slices[name] = (slice(start, start + var.size), var.shape)
        self.n_x = prog.x.size
        self.cones = dims_to_solver_cones(data["dims"])  # type: ignore[no-untyped-call]  # cvxpy leaves it unannotated
        self._prog = prog
        self._build_map()
        self._theta = np.zeros(self.n_theta + 1)
        self._theta[-1] = 1.0
        st = clarabel.DefaultSettings()
        st.verbose = False
        for key, value in settings.items():
            setattr(st, key, value)
        self.settings = st
        self._solver: clarabel.DefaultSolver | None = None
        # The parts of the data (name, slice of the stacked values) an in-place update passes:
        # all on the first update, then only those that depend on a parameter. Clarabel
        # rescales what it is given by the equilibration of its set-up, so after the first
        # update the constant parts (MPVA's P and q) hold what passing them again would give.
        self._all_parts = list(zip("PqAb", self._parts, strict=True))
        self._varying = [
            (key, part)
            for key, part in self._all_parts
            if np.any(self._index[:, part] != self.n_theta)
        ]
        self._updated = False
        #: Wall time of the last in-place data update plus Clarabel's solve [s]. (Clarabel's
        #: own ``solve_time`` also counts the setup of the solver's first construction.)
        self.last_solve_time = 0.0
        self.last_iterations = 0
        self.last_status = ""

    def _probe(self, values: dict[int, np.ndarray]) -> tuple[np.ndarray, ...]:
        """Clarabel's data at the given parameter values: COO of triu(P), q, COO of A, b."""
        P, q, _, A, b = self._prog.apply_parameters(values, keep_zeros=True, quad_obj=True)
        P = sp.coo_array(P)
        up = P.row <= P.col
        A = sp.coo_array(A)
        return (
            P.row[up],
            P.col[up],
            P.data[up],
            np.asarray(q, float),
            A.row,
            A.col,
            -A.data,
            np.asarray(b, float),
        )

    def _build_map(self) -> None:
        """Record the affine map θ -> (P, q, A, b) on a fixed sparsity pattern."""
        zero = {self.parameters[n].id: np.zeros(self.parameters[n].shape) for n in self._order}
        probes = [self._probe(zero)]
        for name in self._order:
            par = self.parameters[name]
            for j in range(par.size):
                unit = np.zeros(par.size)
                unit[j] = 1.0
                values = dict(zero)
                values[par.id] = unit.reshape(par.shape, order="F")
                probes.append(self._probe(values))
        n_rows_a = len(probes[0][7])
        self.n_q, self.n_b = len(probes[0][3]), n_rows_a
        # Union of the sparsity patterns, in CSC order.
        p_keys = np.unique(np.concatenate([pr[1] * self.n_x + pr[0] for pr in probes]))
        a_keys = np.unique(np.concatenate([pr[5] * n_rows_a + pr[4] for pr in probes]))
        self._p_rows, self._p_cols = p_keys % self.n_x, p_keys // self.n_x
        self._a_rows, self._a_cols = a_keys % n_rows_a, a_keys // n_rows_a
        self._p_ptr = np.searchsorted(self._p_cols, np.arange(self.n_x + 1))
        self._a_ptr = np.searchsorted(self._a_cols, np.arange(self.n_x + 1))
        n_p, n_a = len(p_keys), len(a_keys)
        ends = np.cumsum([n_p, self.n_q, n_a, self.n_b])
        self._parts = [slice(int(a), int(b)) for a, b in zip([0, *ends[:-1]], ends, strict=True)]

        def stacked(pr: tuple[np.ndarray, ...]) -> np.ndarray:
            out = np.zeros(n_p + self.n_q + n_a + self.n_b)
            np.add.at(out, np.searchsorted(p_keys, pr[1] * self.n_x + pr[0]), pr[2])
            out[n_p : n_p + self.n_q] = pr[3]
            np.add.at(
                out, n_p + self.n_q + np.searchsorted(a_keys, pr[5] * n_rows_a + pr[4]), pr[6]
            )
            out[n_p + self.n_q + n_a :] = pr[7]
            return out

        base = stacked(probes[0])
        cols = [stacked(pr) - base for pr in probes[1:]] + [base]
        dense = np.column_stack(cols)
        # Each stacked entry is Σ_r coef[r] θ[index[r]] over its nonzero map entries (one for
        # most problems: a parameter entry times a constant, or a constant), padded with
        # zero terms on θ's constant 1. A gather per term costs a fraction of a sparse
        # matrix-vector product's Python-level dispatch, in the same order of summation.
        n_terms = max(int((dense != 0).sum(axis=1).max()), 1)
        self._index = np.full((n_terms, dense.shape[0]), self.n_theta)
        self._coef = np.zeros((n_terms, dense.shape[0]))
        for row, entries in enumerate(dense):
            (cols_nz,) = np.nonzero(entries)
            self._index[: len(cols_nz), row] = cols_nz
            self._coef[: len(cols_nz), row] = entries[cols_nz]

    def check(self, rng: np.random.Generator) -> float:
        """Largest difference between the recorded map and cvxpy's own data at random
        parameter values (a self-test: should be at rounding level)."""
        values = {}
        for name in self._order:
            par = self.parameters[name]
            v = rng.standard_normal(par.shape)
            values[par.id] = v
            self._theta[self._slices[name]] = v.ravel(order="F")
        pr = self._probe(values)
        vals = self._data()
        p_vals, q, a_vals, b = (vals[part] for part in self._parts)
        ref_p = sp.csc_array((pr[2], (pr[0], pr[1])), shape=(self.n_x, self.n_x))
        ref_a = sp.csc_array((pr[6], (pr[4], pr[5])), shape=(self.n_b, self.n_x))
        mine_p = sp.csc_array((p_vals, self._p_rows, self._p_ptr), shape=(self.n_x, self.n_x))
        mine_a = sp.csc_array((a_vals, self._a_rows, self._a_ptr), shape=(self.n_b, self.n_x))
        return float(
            max(
                abs(ref_p - mine_p).max(),
                abs(ref_a - mine_a).max(),
                np.abs(pr[3] - q).max(),
                np.abs(pr[7] - b).max(),
            )
        )

    def set_vector(self, theta: np.ndarray) -> None:
        """Set every parameter's value at once: ``theta`` concatenates them in the order of
        ``parameters``, each flattened in Fortran order (no validation: the caller passes a
        finite array of that size)."""
        self._theta[:-1] = theta

    def _data(self) -> np.ndarray:
        """Clarabel's data at the current parameter values, stacked: triu(P), q, A, b."""
        vals: np.ndarray = self._coef[0] * self._theta[self._index[0]]
        for coef, index in zip(self._coef[1:], self._index[1:], strict=True):
            vals += coef * self._theta[index]
        return vals

    def solve(self) -> dict[str, np.ndarray]:
        """Solve at the current parameter values; the variables' values by name.

        Raises SolveError when Clarabel ends without a solution ("Solved" or "AlmostSolved").
        """
        vals = self._data()
        t0 = time.perf_counter()
        if self._solver is None:
            p_vals, q, a_vals, b = (vals[part] for part in self._parts)
            P = sp.csc_array((p_vals, self._p_rows, self._p_ptr), shape=(self.n_x, self.n_x))
            A = sp.csc_array((a_vals, self._a_rows, self._a_ptr), shape=(self.n_b, self.n_x))
            self._solver = clarabel.DefaultSolver(P, q, A, b, self.cones, self.settings)
        else:
            # Lists, not arrays: Clarabel's Python binding first tries its argument as a sparse
            # matrix (an ndarray's ``data`` buffer passes that test element by element) and
            # then reads it as a sequence; Python floats are the fastest sequence it reads.
            parts = self._varying if self._updated else self._all_parts
            self._solver.update(**{key: vals[part].tolist() for key, part in parts})
            self._updated = True
        sol = self._solver.solve()
        self.last_solve_time = time.perf_counter() - t0
        self.last_iterations = int(sol.iterations)
        self.last_status = str(sol.status)
        if self.last_status not in ("Solved", "AlmostSolved"):
            raise SolveError(f"Clarabel status {self.last_status}")
        x = np.asarray(sol.x)
        return {
            name: x[sl].reshape(shape, order="F") for name, (sl, shape) in self._var_slices.items()
        }
