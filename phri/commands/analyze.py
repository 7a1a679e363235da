"""`phri analyze SOURCE... [--out DIR]`: the study report from recorded MCAP files.

Reads the recorded trial files of one or several sources (data folders, export zips or their
folders, single .mcap files) as one study, never a running process, and writes the same report
as `phri study` (data/analysis/report.py) plus Fig. 5, the statistics across subjects and
report.html (data/analysis/publication.py).
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from .common import fail

if TYPE_CHECKING:
    from data.analysis.recorded import AnalysisResult


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    p = subparsers.add_parser(
        "analyze",
        help="the study report (tables, Figs. 3-5, statistics, report.html) from recorded trials",
        description="Read recorded trials of one or several sources as one study and write "
        "Table I (one subject), Table II (per strategy), per-trial, per-subject and per-cycle "
        "(assist/resist) tables as CSV and Markdown, Figs. 3-5 as PNG (Fig. 5: NASA TLX), the "
        "statistics across subjects (Friedman / Wilcoxon, Holm post-hoc, effect sizes) and one "
        "self-contained report.html. Bad files are reported and left untouched.",
    )
    p.add_argument(
        "sources",
        nargs="+",
        metavar="SOURCE",
        help="data folder, export zip (or its folder), or one .mcap file; several are read as "
        "one study",
    )
    p.add_argument("--out", default="out/analysis", help="output folder (default out/analysis)")
    p.add_argument(
        "--include",
        default="complete",
        help="what to analyse, comma-separated: the trial outcomes complete, aborted, "
        "interrupted, unknown, and practice to keep practice trials (left out by default); "
        "naming only practice keeps the complete trials (default: complete)",
    )
    p.add_argument("--table1-subject", help="subject of Table I and Fig. 3 (default: the first)")


def run(args: argparse.Namespace) -> int:
    """Analyse; exit code 2 when the source is unusable or holds no trial to analyse."""
    from data.analysis.metrics import to_markdown
    from data.analysis.recorded import OUTCOMES, AnalysisError, analyze_by_robot

    include = [s.strip() for s in args.include.split(",") if s.strip()]
    if not any(s in OUTCOMES for s in include):
        include.append("complete")
    try:
        results, by_robot = analyze_by_robot(
            args.sources,
            args.out,
            include=include,
            table1_subject=args.table1_subject,
            progress=print,
        )
    except AnalysisError as exc:
        return fail(str(exc))
    except ValueError as exc:  # e.g. --table1-subject not among the trials
        return fail(str(exc))
    for robot, result in results.items():
        if len(results) > 1:
            print(f"\n===== {robot} =====")
        show(result)
    if len(results) > 1:
        print("\nTable II by robot (trials of different robots are not averaged together):")
        print(to_markdown(by_robot))
    return 0


def show(result: AnalysisResult) -> None:
    """Print one robot's report: what was read, Tables I/II, per subject, statistics."""
    from data.analysis.metrics import to_markdown

    report = result.report
    print("\nRead:")
    for line in result.read:
        print(f"  {line}")
    print("\nTable I:")
    print(to_markdown(report.table1))
    print("Table II (mean over subjects):")
    print(to_markdown(report.table2))
    print("Per subject (mean over each subject's runs):")
    print(to_markdown(result.per_subject))
    if result.loaded.skipped:
        print(f"{len(result.loaded.skipped)} file(s) left out:")
        for why in result.loaded.skipped:
            print(f"  {why}")
    tests = result.publication.stats.tests
    print("Statistics across subjects:")
    for _, t in tests.iterrows():
        if t["test"] != "none":
            print(
                f"  {t['measure']}: {t['test']} n={t['n']} statistic={t['statistic']:.4g} "
                f"p={t['p']:.4g} {t['effect']}={t['effect_size']:.3g}"
            )
    for line in result.publication.stats.missing:
        print(f"  {line}")
    print("written:", ", ".join(str(f) for f in result.files if f.suffix != ".md"))
