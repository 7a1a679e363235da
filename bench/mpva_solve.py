"""Solve time of MPVA per 100 Hz tick, and where it goes.

Runs MPVA in closed loop with a synthetic subject on a straight line (two assist cycles, one
resist cycle, as in the paper's protocol), per axis ``m δ̈ + D δ̇ + K δ = f``, and prints the
per-tick update time (p50, p99, max), Clarabel's own time and its share of the wall time, for
the compiled path (default) and for cvxpy's ``problem.solve()``. ``--sweep`` compares solver
settings and move-blocking sizes on the same sequence of observations.

    python bench/mpva_solve.py                 # default settings, both backends
    python bench/mpva_solve.py --sweep         # settings / block size / horizon variants
    python bench/mpva_solve.py --seconds 60 --horizon 20 --block-size 5
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import time
from dataclasses import dataclass

import numpy as np

from controller.strategies import mpva as mpva_module
from controller.strategies.base import Interpretation, Observation, Strategy
from controller.strategies.fuzzy import FuzzyStrategy
from controller.strategies.mpva import MPVAStrategy
from controller.strategies.target import output_power
from data.config import FuzzyParams, MPVAParams

DT = 0.01
MASS = 4.0


@dataclass
class Subject:
    """A synthetic hand: spring-damper to an intended point that leads (assist) or holds back
    (resist) the reference on a line along y; noise and a small bias on every axis."""

    period: float = 8.0  # one cycle start -> end -> start [s]
    length: float = 0.4  # line length [m]
    hand_k: float = 250.0  # [N/m]
    hand_d: float = 15.0  # [N s/m]
    lead: float = 0.6  # assist: intention leads the reference by [s]
    hold: float = 0.6  # resist: share of the reference motion the hand holds back
    noise: float = 0.3  # [N]
    limit: float = 40.0  # [N]
    cycles: tuple[str, ...] = ("assist", "assist", "resist")

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference position and velocity, relative to the line's start [m, m/s]."""
        om = 2 * np.pi / self.period
        s = 0.5 * (1 - np.cos(om * t))
        ds = 0.5 * om * np.sin(om * t)
        return np.array([0.0, self.length * s, 0.0]), np.array([0.0, self.length * ds, 0.0])

    def intention(self, t: float) -> tuple[np.ndarray, np.ndarray, str]:
        """Where the hand wants the handle (position, velocity) and the phase."""
        cycle = min(int(t // self.period), len(self.cycles) - 1)
        phase = self.cycles[cycle]
        if phase == "assist":
            p, v = self.reference(t + self.lead)
        else:
            p_r, v_r = self.reference(t)
            p_h, _ = self.reference(cycle * self.period)  # where the cycle started
            p = p_r - self.hold * (p_r - p_h)
            v = (1 - self.hold) * v_r
        return p, v, phase


def interpret(
    force: np.ndarray, v_ref: np.ndarray, previous: str, deadband: float = 1.5, f_max: float = 25.0
) -> Interpretation:
    """Eq. (4) with a force deadband; f_n per axis with f_min = 0."""
    fn = float(np.linalg.norm(force))
    vn = float(np.linalg.norm(v_ref))
    f_norm = np.clip(np.abs(force) / f_max, 0.0, 1.0)
    if fn < deadband or vn < 1e-6:
        return Interpretation(0.0, 0.0, np.zeros(3), previous, False)  # type: ignore[arg-type]
    cos = float(np.dot(force, v_ref) / (fn * vn))
    return Interpretation(cos, abs(cos), f_norm, "assist" if cos > 0 else "resist", True)


def simulate(strategy: Strategy, subject: Subject, seconds: float, seed: int = 1) -> dict:
    """Closed loop strategy + admittance + subject; per-tick records."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds / DT))
    delta = np.zeros(3)
    w = np.zeros(3)
    mode = "assist"
    rec = {k: np.zeros((n, 3)) for k in ("delta", "w", "f", "K", "D")}
    rec["wall"] = np.zeros(n)
    rec["solver"] = np.full(n, np.nan)
    rec["iters"] = np.zeros(n)
    bias = np.array([0.2, -0.1, 0.2])  # residual F/T bias after tare [N]
    gains = None
    for i in range(n):
        t = i * DT
        p_r, v_r = subject.reference(t)
        p_i, v_i, _ = subject.intention(t)
        f = subject.hand_k * (p_i - (p_r + delta)) + subject.hand_d * (v_i - (v_r + w))
        f = f + rng.normal(0, subject.noise, 3) + bias
        nf = np.linalg.norm(f)
        if nf > subject.limit:
            f *= subject.limit / nf
        interp = interpret(f, v_r, mode)
        mode = interp.mode
        obs = Observation(t, DT, delta.copy(), w.copy(), f, v_r, interp, MASS)
        if gains is None:
            gains = strategy.reset(obs)
        t0 = time.perf_counter()
        gains = strategy.update(obs)
        rec["wall"][i] = time.perf_counter() - t0
        if isinstance(strategy, MPVAStrategy) and strategy.last_plan is not None:
            if strategy.compiled is not None:
                rec["solver"][i] = strategy.compiled.last_solve_time
                rec["iters"][i] = strategy.compiled.last_iterations
            elif strategy.problem.solver_stats is not None:
                rec["solver"][i] = strategy.problem.solver_stats.solve_time
                rec["iters"][i] = strategy.problem.solver_stats.num_iters or 0
        for k, v in (("delta", delta), ("w", w), ("f", f)):
            rec[k][i] = v
        rec["K"][i], rec["D"][i] = gains.stiffness, gains.damping
        # Admittance, semi-implicit Euler.
        w = w + DT / MASS * (f - gains.damping * w - gains.stiffness * delta)
        delta = delta + DT * w
    return rec


def metrics(rec: dict) -> dict[str, float]:
    """Error, stiffness rate and output power of a run."""
    k = rec["K"]
    k_prev = np.vstack([k[:1], k[:-1]])
    p_out = np.array(
        [
            output_power(rec["delta"][i], rec["w"][i], k_prev[i], k[i], rec["D"][i], DT)
            for i in range(len(k))
        ]
    )
    err = np.linalg.norm(rec["delta"], axis=1)
    return {
        "rmse_m": float(np.sqrt(np.mean(err**2))),
        "mean_abs_kdot": float(np.mean(np.abs(np.diff(k[:, 1]) / DT))),
        "max_p_out_W": float(p_out.max()),
        "mean_force_N": float(np.mean(np.linalg.norm(rec["f"], axis=1))),
    }


def timing_line(name: str, rec: dict) -> str:
    """p50/p99/max of the update, Clarabel's share."""
    wall = rec["wall"][5:] * 1e3  # skip the first ticks (first-call effects)
    solver = rec["solver"][5:] * 1e3
    ok = np.isfinite(solver)
    share = np.nansum(solver) / np.sum(wall[ok]) if ok.any() else float("nan")
    iters = rec["iters"][5:][ok]
    return (
        f"{name:<34} update p50 {np.percentile(wall, 50):6.3f}  p99 {np.percentile(wall, 99):6.3f}"
        f"  max {wall.max():6.3f} ms | Clarabel p50 {np.nanpercentile(solver, 50):6.3f}"
        f"  p99 {np.nanpercentile(solver, 99):6.3f} ms, share {share:5.1%}, iters "
        f"{np.mean(iters):4.1f}"
    )


def run(
    params: MPVAParams,
    subject: Subject,
    seconds: float,
    backend: str = "direct",
    settings: dict | None = None,
) -> tuple[dict, MPVAStrategy]:
    """One closed-loop MPVA run with the given solver settings."""
    saved = dict(mpva_module.SOLVER_SETTINGS)
    try:
        if settings is not None:
            mpva_module.SOLVER_SETTINGS.clear()
            mpva_module.SOLVER_SETTINGS.update(settings)
        strategy = MPVAStrategy(params, backend=backend)  # type: ignore[arg-type]
    finally:
        mpva_module.SOLVER_SETTINGS.clear()
        mpva_module.SOLVER_SETTINGS.update(saved)
    gc.collect()
    gc.disable()  # as a real-time loop would run; collections are reported separately below
    try:
        rec = simulate(strategy, subject, seconds)
    finally:
        gc.enable()
    return rec, strategy


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=24.0, help="simulated time [s] (3 cycles)")
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--block-size", type=int, default=5)
    ap.add_argument("--solve-every", type=int, default=1)
    ap.add_argument("--sweep", action="store_true", help="compare settings and problem sizes")
    args = ap.parse_args()
    subject = Subject()
    params = MPVAParams(
        horizon=args.horizon,
        block_size=args.block_size,
        solve_every=args.solve_every,
        max_solve_time=1.0,  # measure, do not fall back
    )
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}, load {os.getloadavg()[0]:.2f}"
    )
    print(
        f"sequence: {args.seconds:.0f} s at 100 Hz, N={params.horizon}, "
        f"block_size={params.block_size}, solve_every={params.solve_every}, 3 axes\n"
    )

    fva = FuzzyStrategy(FuzzyParams())
    rec_f = simulate(fva, subject, args.seconds)
    wall = rec_f["wall"][5:] * 1e3
    print(
        f"{'FVA update':<34} p50 {np.percentile(wall, 50):6.3f}  p99 "
        f"{np.percentile(wall, 99):6.3f}  max {wall.max():6.3f} ms"
    )

    rec, strat = run(params, subject, args.seconds, "direct")
    print(timing_line("MPVA compiled (default)", rec))
    rec_c, _ = run(params, subject, args.seconds, "cvxpy")
    print(timing_line("MPVA cvxpy problem.solve()", rec_c))
    print(
        f"  late {strat.stats.late}, failures {strat.stats.failures}, "
        f"inaccurate {strat.inaccurate}, guard limited {strat.guarded} ticks"
    )

    if args.sweep:
        print("\nsettings sweep (compiled path, same subject and sequence):")
        base = dict(mpva_module.SOLVER_SETTINGS)
        variants = {
            "clarabel defaults (tol 1e-8)": {"presolve_enable": False},
            "default (tol 1e-6)": base,
            "tol 1e-5": {**base, "tol_gap_abs": 1e-5, "tol_gap_rel": 1e-5, "tol_feas": 1e-5},
            "tol 1e-4": {**base, "tol_gap_abs": 1e-4, "tol_gap_rel": 1e-4, "tol_feas": 1e-4},
            "no equilibration": {**base, "equilibrate_enable": False},
            "no iterative refinement": {**base, "iterative_refinement_enable": False},
            "direct_solve_method faer": {**base, "direct_solve_method": "faer"},
            "presolve on (no in-place update)": {**base, "presolve_enable": True},
        }
        for name, settings in variants.items():
            try:
                r, s = run(params, subject, args.seconds, "direct", settings)
            except Exception as exc:  # noqa: BLE001 - report and go on
                print(f"{name:<34} failed: {exc}")
                continue
            m = metrics(r)
            print(timing_line(name, r) + f" | max P_out {m['max_p_out_W']:.4f} W")
        print("\nproblem size (compiled path, default settings):")
        for n, bs in ((20, 20), (20, 10), (20, 5), (20, 4), (20, 2), (20, 1), (40, 5)):
            p = MPVAParams(horizon=n, block_size=bs, max_solve_time=1.0)
            r, s = run(p, subject, args.seconds, "direct")
            m = metrics(r)
            print(
                timing_line(f"N={n} block {bs} ({s.compiled.n_x} vars)", r)
                + f" | RMSE {m['rmse_m']:.4f} m"
            )

    print("\nclosed-loop sanity (same subject):")
    for name, r in (("FVA", rec_f), ("MPVA", rec)):
        m = metrics(r)
        print(
            f"  {name:<5} RMSE {m['rmse_m']:.4f} m, mean |f| {m['mean_force_N']:.2f} N, "
            f"mean |dK/dt| (y) {m['mean_abs_kdot']:.1f} N/(m s), max P_out "
            f"{m['max_p_out_W']:.4f} W"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
