"""Sweep throughput: trials per minute on the local process pool and on a 2-worker Dask
``LocalCluster`` on this machine, in one run (their ratio is the engine's cost).

python bench/sweep_throughput.py [--trials 12] [--strategies fva,mpva] [--protocol straight_line]

The same trials (strategies × shipped subjects, cycled to --trials) run on each engine; no
cache is used. The cluster listens on 127.0.0.1 only, without its dashboard.
"""

from __future__ import annotations

import argparse
import itertools
import time

from controller.runner import Engine, TrialSpec, run_trials
from controller.subject import load_subjects
from data.config import strategy_config
from phri.commands.common import SUBJECTS_FILE
from protocols.loader import load_protocol


def main() -> None:
    """Print trials per minute for each engine and their ratio."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--strategies", default="fva,mpva")
    ap.add_argument("--protocol", default="straight_line")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from distributed import LocalCluster

    protocol = load_protocol(args.protocol)
    subjects = load_subjects(SUBJECTS_FILE).subjects
    pairs = itertools.cycle(
        [(s, strategy_config(n)) for s in subjects for n in args.strategies.split(",")]
    )
    specs = []
    for i, (subject, strategy) in zip(range(args.trials), pairs, strict=False):
        # A distinct noise level per repetition keeps every trial's key (and work) distinct.
        specs.append(TrialSpec(protocol, strategy, subject, ft_noise_std=0.001 * (i // 10)))
    rates = {}
    t0 = time.perf_counter()
    run_trials(specs, Engine(workers=args.workers))
    rates["local pool"] = len(specs) / (time.perf_counter() - t0) * 60
    with LocalCluster(
        n_workers=args.workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        t0 = time.perf_counter()
        run_trials(specs, Engine.from_options(scheduler=cluster.scheduler_address))
        rates["dask LocalCluster"] = len(specs) / (time.perf_counter() - t0) * 60
    print(f"{len(specs)} trials of {protocol.name} ({args.strategies}), {args.workers} workers")
    for name, rate in rates.items():
        print(f"{name:>18}: {rate:6.1f} trials/min")
    print(f"{'dask / local':>18}: {rates['dask LocalCluster'] / rates['local pool']:6.2f}")


if __name__ == "__main__":
    main()
