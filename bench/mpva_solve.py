"""Solve time of MPVA per 100 Hz tick, and where it goes.

Runs MPVA in closed loop with a synthetic subject on a straight line (two assist cycles, one
resist cycle, as in the paper's protocol), per axis ``m δ̈ + D δ̇ + K δ = f``, and prints the
per-tick update time (p50, p99, max; CPU time next to it, which other processes on the machine
do not inflate), the time inside Clarabel (its data update and solve, timed around the call) and
its share of the update, for the compiled path (default) and for cvxpy's ``problem.solve()``.
``--sweep`` compares solver settings, move-blocking sizes and horizons on the same subject.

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
from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL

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


class Timed:
    """Wraps a bound method and records its wall time per call [s]."""

    def __init__(self, fn):  # noqa: ANN001 - any callable
        self.fn = fn
        self.times: list[float] = []

    def __call__(self, *args, **kwargs):  # noqa: ANN002, ANN003
        t0 = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.times.append(time.perf_counter() - t0)


class _ClarabelCall:
    """Times cvxpy's Clarabel interface call (the solver's data update and solve), because
    ``problem.solver_stats.solve_time`` is Clarabel's own timer, which after in-place data
    updates also counts the setup and all earlier solves (oxfordcontrol/Clarabel.rs#233)."""

    def __init__(self) -> None:
        self.times: list[float] = [float("nan")]
        self._orig = CLARABEL.solve_via_data

    def install(self) -> None:
        orig, times = self._orig, self.times

        def timed(solver_self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003
            t0 = time.perf_counter()
            try:
                return orig(solver_self, *args, **kwargs)
            finally:
                times.append(time.perf_counter() - t0)

        CLARABEL.solve_via_data = timed

    def remove(self) -> None:
        CLARABEL.solve_via_data = self._orig


CLARABEL_CALL = _ClarabelCall()


def simulate(strategy: Strategy, subject: Subject, seconds: float, seed: int = 1) -> dict:
    """Closed loop strategy + admittance + subject; per-tick records (MPVA: with the time spent
    linearizing/condensing in numpy, in the solve call, and inside Clarabel)."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds / DT))
    delta = np.zeros(3)
    w = np.zeros(3)
    mode = "assist"
    rec = {k: np.zeros((n, 3)) for k in ("delta", "w", "f", "K", "D")}
    for k in ("wall", "cpu", "linearize", "solve_call", "clarabel", "reported", "iters"):
        rec[k] = np.full(n, np.nan)
    is_mpva = isinstance(strategy, MPVAStrategy)
    if is_mpva:
        load = Timed(strategy._load)
        run = Timed(strategy._run_solver)
        strategy._load, strategy._run_solver = load, run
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
        solves = strategy.solves if is_mpva else 0
        c0 = time.thread_time()
        t0 = time.perf_counter()
        gains = strategy.update(obs)
        rec["wall"][i] = time.perf_counter() - t0
        rec["cpu"][i] = time.thread_time() - c0
        if is_mpva and strategy.solves > solves and strategy.last_plan is not None:
            rec["linearize"][i] = load.times[-1]
            rec["solve_call"][i] = run.times[-1]
            if strategy.compiled is not None:
                rec["clarabel"][i] = strategy.compiled.last_solve_time
                rec["iters"][i] = strategy.compiled.last_iterations
            else:
                rec["clarabel"][i] = CLARABEL_CALL.times[-1]
                rec["reported"][i] = strategy.problem.solver_stats.solve_time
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


def pct(x: np.ndarray) -> str:
    """p50 / p99 / max of times in seconds, printed in ms."""
    x = x[np.isfinite(x)] * 1e3
    return f"p50 {np.percentile(x, 50):6.3f}  p99 {np.percentile(x, 99):6.3f}  max {x.max():6.3f}"


def timing_line(name: str, rec: dict) -> str:
    """Update time, and the share of the solver in it."""
    sl = slice(5, None)  # skip the first ticks (first-call effects)
    wall, clar = rec["wall"][sl], rec["clarabel"][sl]
    ok = np.isfinite(clar)
    share = np.sum(clar[ok]) / np.sum(wall[ok])
    return (
        f"{name:<36} update {pct(wall)} ms (CPU p99 {np.percentile(rec['cpu'][sl], 99) * 1e3:6.3f})"
        f" | solver p50 {np.nanpercentile(clar, 50) * 1e3:6.3f} ms, {share:5.1%} of the update,"
        f" {np.nanmean(rec['iters'][sl]):4.1f} iterations"
    )


def breakdown(rec: dict) -> str:
    """Mean time per solving tick: numpy linearization, solve call (solver + glue), the rest."""
    sl = slice(5, None)
    ok = np.isfinite(rec["clarabel"][sl])
    wall = np.mean(rec["wall"][sl][ok]) * 1e3
    lin = np.mean(rec["linearize"][sl][ok]) * 1e3
    call = np.mean(rec["solve_call"][sl][ok]) * 1e3
    clar = np.mean(rec["clarabel"][sl][ok]) * 1e3
    return (
        f"    mean per tick {wall:.3f} ms = linearize, condense, load parameters {lin:.3f}"
        f" + solve call {call:.3f} (of which solver {clar:.3f}, glue {call - clar:.3f})"
        f" + checks/plan bookkeeping {wall - lin - call:.3f}"
    )


def run(
    params: MPVAParams,
    subject: Subject,
    seconds: float,
    backend: str = "direct",
    settings: dict | None = None,
    gc_off: bool = False,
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
    if gc_off:
        gc.disable()
    if backend == "cvxpy":
        CLARABEL_CALL.install()
    try:
        rec = simulate(strategy, subject, seconds)
    finally:
        gc.enable()
        CLARABEL_CALL.remove()
    return rec, strategy


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated time [s]")
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--block-size", type=int, default=5)
    ap.add_argument("--solve-every", type=int, default=1)
    ap.add_argument("--no-gc", action="store_true", help="disable Python's GC during the runs")
    ap.add_argument("--sweep", action="store_true", help="compare settings and problem sizes")
    args = ap.parse_args()
    subject = Subject()
    subject.cycles = ("assist", "assist", "resist") * max(1, round(args.seconds / 24.0))
    params = MPVAParams(
        horizon=args.horizon,
        block_size=args.block_size,
        solve_every=args.solve_every,
        max_solve_time=1.0,  # measure, do not fall back
    )
    gc_off = args.no_gc
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}, load average {os.getloadavg()[0]:.2f}"
    )
    print(
        f"sequence: {args.seconds:.0f} s at 100 Hz ({int(args.seconds * 100)} ticks), closed "
        f"loop, subject assist/assist/resist; N={params.horizon}, block_size={params.block_size},"
        f" solve_every={params.solve_every}, 3 axes, GC {'off' if gc_off else 'on'}\n"
    )

    fva = FuzzyStrategy(FuzzyParams())
    rec_f = simulate(fva, subject, args.seconds)
    print(
        f"{'FVA':<36} update {pct(rec_f['wall'][5:])} ms (CPU p99 "
        f"{np.percentile(rec_f['cpu'][5:], 99) * 1e3:6.3f})"
    )

    rec, strat = run(params, subject, args.seconds, "direct", gc_off=gc_off)
    print(timing_line("MPVA compiled (default)", rec))
    print(breakdown(rec))
    print(
        f"    late {strat.stats.late}, failures {strat.stats.failures}, inaccurate "
        f"{strat.inaccurate}, passivity guard active on {strat.guarded} ticks; "
        f"{strat.compiled.n_x} variables, {strat.compiled.n_b} constraint rows after cvxpy"
    )
    rec_c, _ = run(params, subject, args.seconds, "cvxpy", gc_off=gc_off)
    print(timing_line("MPVA cvxpy problem.solve()", rec_c))
    print(breakdown(rec_c))
    sl = slice(5, None)
    print(
        "    problem.solver_stats.solve_time would say "
        f"{np.nanmedian(rec_c['reported'][sl]) * 1e3:.3f} ms (p50) and grows over the run: "
        "Clarabel's timer keeps counting across in-place updates (Clarabel.rs#233)"
    )

    if args.sweep:
        print("\nClarabel settings (compiled path, same subject):")
        base = dict(mpva_module.SOLVER_SETTINGS)
        variants = {
            "default": base,
            "tolerances 1e-8 (Clarabel's)": {
                **base,
                "tol_gap_abs": 1e-8,
                "tol_gap_rel": 1e-8,
                "tol_feas": 1e-8,
            },
            "tolerances 1e-5": {**base, "tol_gap_abs": 1e-5, "tol_gap_rel": 1e-5, "tol_feas": 1e-5},
            "tolerances 1e-4": {**base, "tol_gap_abs": 1e-4, "tol_gap_rel": 1e-4, "tol_feas": 1e-4},
            "iterative refinement on": {**base, "iterative_refinement_enable": True},
            "no equilibration": {**base, "equilibrate_enable": False},
            "direct_solve_method faer": {**base, "direct_solve_method": "faer"},
            "presolve on (rebuilds each tick)": {**base, "presolve_enable": True},
        }
        for name, settings in variants.items():
            try:
                r, s = run(params, subject, args.seconds, "direct", settings, gc_off)
            except Exception as exc:  # noqa: BLE001 - report and go on
                print(f"{name:<36} failed: {exc}")
                continue
            m = metrics(r)
            print(timing_line(name, r) + f" | max P_out {m['max_p_out_W']:.4f} W")
        print("\nproblem size: horizon N and move blocking (compiled path, default settings):")
        for n, bs in ((20, 20), (20, 10), (20, 5), (20, 4), (20, 2), (20, 1), (40, 5), (40, 10)):
            p = MPVAParams(horizon=n, block_size=bs, max_solve_time=1.0)
            r, s = run(p, subject, args.seconds, "direct", gc_off=gc_off)
            m = metrics(r)
            print(
                timing_line(f"N={n} block {bs} ({s.compiled.n_x} vars)", r)
                + f" | RMSE {m['rmse_m']:.4f} m"
            )
        print("\nsolving less often, the plan played out between solves:")
        for every in (2, 5):
            p = MPVAParams(solve_every=every, max_solve_time=1.0)
            r, s = run(p, subject, args.seconds, "direct", gc_off=gc_off)
            m = metrics(r)
            print(
                f"{f'solve_every={every}':<36} update {pct(r['wall'][5:])} ms | RMSE "
                f"{m['rmse_m']:.4f} m, max P_out {m['max_p_out_W']:.4f} W"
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
