"""Wall and CPU time of `phri study` (default options) per phase: start-up, set-up, trials,
report, publication (statistics, HTML), and the whole command as a user runs it.

python bench/study_wall.py [--repeat 3] [-- extra phri study options]

Each repetition runs the command twice in fresh interpreters: once as ``python -m phri study``
(the wall time a user sees, start-up and exit included) and once in-process with the study's
phase functions wrapped by timers. CPU is this process's (user + system) and, for the trials,
the worker processes'. The machine's load average is printed with each run, since other work on
the machine lengthens every wall time.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PHASES = ("start-up", "set-up", "trials", "report", "publication", "rest")


def _cpu(who: int = resource.RUSAGE_SELF) -> float:
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


def _process_age() -> float:
    """Seconds since this process started (interpreter start-up included)."""
    ticks = os.sysconf("SC_CLK_TCK")
    start = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19]) / ticks
    uptime = float(Path("/proc/uptime").read_text().split()[0])
    return uptime - start


def inner(out: str, extra: list[str]) -> None:
    """Run the study in this process with its phases timed; print them as JSON."""
    from phri.cli import build_parser
    from phri.commands import study

    argv = ["study", "--out", out, *extra]
    args = build_parser(argv).parse_args(argv)
    marks: dict[str, tuple[float, float, float]] = {"start-up": (_process_age(), _cpu(), 0.0)}
    w0, c0 = time.perf_counter(), _cpu()

    def timed(module: Any, name: str, phase: str, then: Callable[[], None] | None = None) -> None:
        original: Callable[..., Any] = getattr(module, name)

        def wrapper(*a: Any, **k: Any) -> Any:
            w, c, cc = time.perf_counter(), _cpu(), _cpu(resource.RUSAGE_CHILDREN)
            if phase == "trials":  # what run() did before the trials is the set-up
                marks["set-up"] = (w - w0, c - c0, 0.0)
            try:
                return original(*a, **k)
            finally:
                marks[phase] = (
                    time.perf_counter() - w,
                    _cpu() - c,
                    _cpu(resource.RUSAGE_CHILDREN) - cc,
                )
                if then is not None:
                    then()

        setattr(module, name, wrapper)

    def time_outputs() -> None:
        # Wrapped only once the trials are over: importing them before the trials would
        # change what the worker processes inherit.
        timed(importlib.import_module("data.analysis.report"), "write_report", "report")
        publication = importlib.import_module("data.analysis.publication")
        timed(publication, "write_publication", "publication")

    import controller.study  # run() imports it first thing too

    timed(controller.study, "run_study", "trials", then=time_outputs)
    with open(os.devnull, "w") as sink:
        stdout, sys.stdout = sys.stdout, sink
        try:
            study.run(args)
        finally:
            sys.stdout = stdout
    total_wall, total_cpu = time.perf_counter() - w0, _cpu() - c0
    covered = ("set-up", "trials", "report", "publication")
    marks["rest"] = (
        total_wall - sum(marks[p][0] for p in covered),
        total_cpu - sum(marks[p][1] for p in covered),
        0.0,
    )
    print(json.dumps(marks))


def main() -> None:
    """Print the median wall and CPU per phase over the repetitions."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--inner", help=argparse.SUPPRESS)
    ap.add_argument("extra", nargs="*", help="further `phri study` options (after --)")
    args = ap.parse_args()
    if args.inner:
        inner(args.inner, args.extra)
        return
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    whole: list[tuple[float, float]] = []
    phases: dict[str, list[tuple[float, float, float]]] = {p: [] for p in PHASES}
    for i in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            load = os.getloadavg()[0]
            c0, w0 = _cpu(resource.RUSAGE_CHILDREN), time.perf_counter()
            subprocess.run(
                [sys.executable, "-m", "phri", "study", "--out", tmp, *args.extra],
                env=env,
                cwd=ROOT,
                check=True,
                capture_output=True,
            )
            wall, cpu = time.perf_counter() - w0, _cpu(resource.RUSAGE_CHILDREN) - c0
            whole.append((wall, cpu))
            print(f"run {i + 1}: phri study {wall:5.1f} s wall, {cpu:5.1f} CPU-s, load {load:.2f}")
            done = subprocess.run(
                [sys.executable, __file__, "--inner", tmp, "--", *args.extra],
                env=env,
                cwd=ROOT,
                check=True,
                capture_output=True,
                text=True,
            )
            for phase, value in json.loads(done.stdout.splitlines()[-1]).items():
                phases[phase].append(tuple(value))
    print(f"\nmedian of {args.repeat}: phase, wall [s], main CPU [s], worker CPU [s]")
    for phase in PHASES:
        rows = phases[phase]
        cols = [statistics.median(r[j] for r in rows) for j in range(3)]
        print(f"{phase:>12} {cols[0]:6.2f} {cols[1]:6.2f} {cols[2]:6.2f}")
    wall = statistics.median(w for w, _ in whole)
    cpu = statistics.median(c for _, c in whole)
    print(f"{'phri study':>12} {wall:6.2f} (all processes {cpu:.1f} CPU-s)")
    # What the wall time would be with the cores to itself: this process's CPU time before and
    # after the trials is on one core (Fig. 3's process runs beside it); the trials' CPU time
    # (workers and this process) spreads over all cores.
    cores = os.cpu_count() or 1
    serial = sum(statistics.median(r[1] for r in phases[p]) for p in PHASES if p != "trials")
    trials = statistics.median(r[1] + r[2] for r in phases["trials"])
    estimate = serial + trials / cores
    print(f"{'idle cores':>12} {estimate:6.2f} (estimate from the CPU times, {cores} cores)")


if __name__ == "__main__":
    main()
