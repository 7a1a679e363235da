"""Simulation speed: simulated seconds per wall second for a full 3-cycle straight-line trial.

python bench/sim_speed.py [--strategies fla,fha,fva,mpva] [--subject V01] [--repeat 2]
"""

from __future__ import annotations

import argparse
import time

from controller.simulation import run_trial
from controller.subject import load_subjects
from data.config import strategy_config
from phri.commands.common import SUBJECTS_FILE
from protocols.loader import load_protocol


def main() -> None:
    """Print, per strategy, the best of --repeat runs."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--strategies", default="fla,fha,fva,mpva")
    ap.add_argument("--subject", default="V01")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    protocol = load_protocol("straight_line")
    subject = load_subjects(SUBJECTS_FILE).get(args.subject)
    print(f"protocol {protocol.name}: {len(protocol.cycles)} cycles of {protocol.period} s")
    print(f"{'strategy':>8} {'sim s':>7} {'wall s':>7} {'sim s / wall s':>15}")
    for name in args.strategies.split(","):
        best = None
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            result = run_trial(protocol, strategy_config(name), subject)
            wall = time.perf_counter() - t0
            best = wall if best is None else min(best, wall)
        simulated = float(result.frame["t"].iloc[-1])
        print(f"{name:>8} {simulated:7.1f} {best:7.2f} {simulated / best:15.1f}")


if __name__ == "__main__":
    main()
