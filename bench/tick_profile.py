"""Where a simulated tick's time goes: one full straight-line trial per strategy under cProfile,
each part of the tick as microseconds per tick and as a share of the trial.

python bench/tick_profile.py [--strategies fla,fva,mpva] [--subject V01] [--top 0]

The parts are the tick's stages (the plant's step with MuJoCo's own calls inside it, the
reference, the CLIK, the virtual subject, the strategy's update with the MPC's condensing and
Clarabel inside it, ...); the profiler's own overhead inflates every part, so read the shares,
and bench/sim_speed.py for the speed itself. --top N also prints the N functions with the most
time of their own.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats

from controller.simulation import run_trial
from controller.subject import load_subjects
from data.config import strategy_config
from phri.commands.common import SUBJECTS_FILE
from protocols.loader import load_protocol

#: The strategies' own modules (not target.py, whose update runs inside MPVA's).
STRATEGY_FILES = tuple(f"controller/strategies/{m}.py" for m in ("fixed", "fuzzy", "mpva"))
#: (label, file or files, function name) of the parts reported, inner parts indented; no file:
#: a builtin, matched by its profiler label.
PARTS: list[tuple[str, str | tuple[str, ...], str]] = [
    ("loop tick (all but the plant's step)", "controller/loop.py", "tick"),
    ("  reference (nearest-point search)", "controller/reference.py", "sample"),
    ("  CLIK", "controller/clik.py", "step"),
    ("  kinematics (the loop's and the CLIK's)", "controller/kinematics.py", "fk_jacobian"),
    ("  strategy update", STRATEGY_FILES, "update"),
    ("    MPVA condensing", "controller/strategies/mpva_problem.py", "parameter_values"),
    ("    Clarabel solve", "", "solve' of 'builtins.DefaultSolver"),
    ("  virtual subject", "controller/subject.py", "force"),
    ("  admittance", "controller/admittance.py", "step"),
    ("  interpretation", "controller/interpretation.py", "interpret"),
    ("plant step", "controller/mujoco_plant.py", "step"),
    ("  MuJoCo mj_step", "", "mujoco._functions.mj_step"),
    ("  MuJoCo mj_step2 + mj_forward", "", "mujoco._functions.mj_step2|mj_forward"),
    ("time series table", "data/timeseries.py", "records_to_frame"),
]


def _cumulative(stats: pstats.Stats, where: str | tuple[str, ...], name: str) -> float:
    """Cumulative time [s] of the functions named `name` in files whose path ends with `where`
    (one of them, for a tuple); with `where` empty, of the builtins whose profiler label
    contains `name` or one of its "|"-separated alternatives."""
    total = 0.0
    table = stats.stats  # type: ignore[attr-defined]  # pstats keeps its table untyped
    for (filename, _, function), (_, _, _, cumtime, _) in table.items():
        if not where:
            if any(alt in function for alt in name.split("|")):
                total += cumtime
        elif function == name and filename.endswith(where):
            total += cumtime
    return total


def main() -> None:
    """Profile one trial per strategy and print its parts."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--strategies", default="fla,fva,mpva")
    ap.add_argument("--subject", default="V01")
    ap.add_argument("--top", type=int, default=0, help="also print the N costliest functions")
    args = ap.parse_args()
    protocol = load_protocol("straight_line")
    subject = load_subjects(SUBJECTS_FILE).get(args.subject)
    for name in args.strategies.split(","):
        run_trial(protocol, strategy_config(name), subject)  # warm caches and imports
        profile = cProfile.Profile()
        profile.enable()
        result = run_trial(protocol, strategy_config(name), subject)
        profile.disable()
        stats = pstats.Stats(profile)
        ticks = len(result.frame) + 30  # the idle ticks before the start count too
        whole = _cumulative(stats, "controller/simulation.py", "run_trial")
        print(f"{name}: {ticks} ticks, {whole:.2f} s under the profiler")
        print(f"  {'part':<44} {'us/tick':>8} {'share':>6}")
        for label, suffix, function in PARTS:
            seconds = _cumulative(stats, suffix, function)
            if seconds > 0:
                print(f"  {label:<44} {seconds / ticks * 1e6:8.1f} {seconds / whole:6.1%}")
        if args.top:
            stats.sort_stats("tottime").print_stats(args.top)


if __name__ == "__main__":
    main()
