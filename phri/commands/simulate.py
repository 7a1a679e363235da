"""`phri simulate`: one simulated trial with a virtual subject, faster than real time."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from data.config import STRATEGY_NAMES, ConfigError

from .common import (
    add_trial_options,
    fail,
    place_and_check,
    protocol_from_args,
    robot_from_args,
    strategy_from_args,
)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    p = subparsers.add_parser(
        "simulate",
        help="run one simulated trial and print its metrics",
        description="Run one trial of a protocol with a simulated arm (--robot, default the "
        "Jaco-2) and a virtual subject; "
        "print the Table I metrics (whole trial and per assist/resist cycle) and write the time "
        "series as CSV.",
    )
    p.add_argument("--strategy", required=True, help=f"one of {', '.join(STRATEGY_NAMES)}")
    p.add_argument("--subject", default="V01", help="virtual subject name (default V01)")
    p.add_argument("--out", default="out/simulate", help="output folder (default out/simulate)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_trial_options(p)


def run(args: argparse.Namespace) -> int:
    """Run the trial; exit code 2 on bad input."""
    from tqdm import tqdm

    from controller.simulation import run_trial
    from controller.subject import load_subjects
    from data.analysis.metrics import cycle_metrics, trial_metrics
    from data.timeseries import write_csv

    try:
        strategy = strategy_from_args(args.strategy, args.set)
        protocol = protocol_from_args(args)
        subject = load_subjects(args.subjects).get(args.subject)
        arm = robot_from_args(args)
        protocol = place_and_check(protocol, arm)
    except ConfigError as exc:
        return fail(str(exc))

    bar = tqdm(
        total=100,
        desc=f"{strategy.name} {subject.name} {protocol.name}",
        unit="%",
        disable=args.no_progress,
    )

    def progress(fraction: float) -> None:
        bar.update(round(fraction * 100) - bar.n)

    result = run_trial(
        protocol, strategy, subject, ft_noise_std=args.ft_noise, progress=progress, robot=arm
    )
    bar.close()
    metrics = trial_metrics(result.frame)
    per_cycle = cycle_metrics(result.frame)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{protocol.name}_{strategy.name}_{subject.name}"
    series = out / f"{stem}.csv"
    write_csv(result.frame, series)
    (out / f"{stem}_metrics.json").write_text(
        json.dumps(
            {
                "strategy": strategy.model_dump(),
                "subject": subject.model_dump(),
                "protocol": protocol.name,
                "robot": arm.description.model_dump(mode="json"),
                "metrics": metrics,
                "per_cycle": per_cycle.to_dict(orient="index"),
                "strategy_failures": result.stats.failures,
                "strategy_late": result.stats.late,
            },
            indent=2,
        )
    )
    print(f"\n{strategy.name.upper()} on {subject.name}, {protocol.name}, {arm.name}:")
    print(per_cycle.assign(**{}).T.assign(trial=metrics).T.round(4).to_string())
    if result.stats.failures or result.stats.late:
        print(f"strategy fallbacks: {result.stats.failures} failed, {result.stats.late} late")
    print(f"time series: {series}")
    return 0
