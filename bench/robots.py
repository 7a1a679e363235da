"""The study on each arm: RMSE, mean |F|, |K̇| along the path and MPVA's solve p99 per robot.

python bench/robots.py [--robots jaco2,panda,gen3,iiwa,xarm7] [--who V01] [--cycles assist,resist]

Runs every strategy on every named virtual subject on each arm, one trial at a time in this
process (so the solve times are not inflated by parallel trials), on the shipped straight line
placed at each arm's home point, and prints one Markdown table: the means over subjects.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from controller.arms import load_robot
from controller.simulation import run_trial
from controller.subject import load_subjects
from data.analysis.metrics import trial_metrics
from data.config import STRATEGY_NAMES, ProtocolConfig, strategy_config
from phri.commands.common import SUBJECTS_FILE
from protocols.loader import load_protocol


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--robots", default="jaco2,panda,gen3,iiwa,xarm7")
    ap.add_argument("--who", default="V01", help="comma-separated virtual subjects")
    ap.add_argument("--cycles", default="", help="override the protocol's cycles")
    ap.add_argument("--ft-noise", type=float, default=0.1)
    args = ap.parse_args()

    protocol = load_protocol("straight_line")
    if args.cycles:
        data = protocol.model_dump(exclude_unset=True)
        data["cycles"] = [c.strip() for c in args.cycles.split(",") if c.strip()]
        protocol = ProtocolConfig.model_validate(data)
    subjects = load_subjects(SUBJECTS_FILE)
    who = [subjects.get(n.strip()) for n in args.who.split(",") if n.strip()]
    print(
        f"straight_line, cycles {','.join(protocol.cycles)} (period {protocol.period:g} s), "
        f"subjects {','.join(s.name for s in who)}, F/T noise {args.ft_noise} N"
    )
    print("| robot | strategy | RMSE [m] | mean \\|F\\| [N] | \\|K̇\\| path [N/m/s] | "
          "solve p50 [ms] | solve p99 [ms] | late | wall [s] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for name in [r.strip() for r in args.robots.split(",") if r.strip()]:
        arm = load_robot(name)
        for strategy in STRATEGY_NAMES:
            rows, solves, late, wall = [], [], 0, 0.0
            for subject in who:
                t0 = time.perf_counter()
                result = run_trial(
                    protocol, strategy_config(strategy), subject, ft_noise_std=args.ft_noise,
                    robot=arm,
                )  # fmt: skip
                wall += time.perf_counter() - t0
                rows.append(trial_metrics(result.frame))
                t_comp = result.frame["t_comp"].to_numpy()
                solves.append(t_comp[t_comp > 0])
                late += result.stats.late
            t = np.concatenate(solves) * 1e3
            mean = {k: float(np.mean([r[k] for r in rows])) for k in ("rmse", "force", "kdot_path")}
            kdot = "N/A" if strategy in ("fla", "fha") else f"{mean['kdot_path']:.1f}"
            print(
                f"| {name} | {strategy.upper()} | {mean['rmse']:.4f} | {mean['force']:.2f} | "
                f"{kdot} | {np.percentile(t, 50):.2f} | {np.percentile(t, 99):.2f} | {late} | "
                f"{wall:.1f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
