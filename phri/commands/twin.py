"""`phri twin fit|check`: digital twins of recorded subjects.

``phri twin fit SOURCE... --out twins.yaml`` fits the virtual-subject hand model to each
recorded subject's complete trials (controller/twin.py) and writes a virtual-subjects file
(``--virtual-subjects`` reads it; each twin ``twin-<pseudonym>`` with its provenance) and
``twin_report.html`` beside it. ``phri twin check SOURCE... --fit-on fla,fva --held-out mpva``
fits each subject's twin on some strategies' trials, runs the held-out strategy's trials with
it and compares their Table I metrics with the recorded ones (controller/twin_check.py).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .common import add_engine_options, engine_from_args, fail

if TYPE_CHECKING:
    from controller.runner import Engine
    from controller.twin import TwinFit
    from data.analysis.recorded import LoadedTrials


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "sources",
        nargs="+",
        metavar="SOURCE",
        help="data folder, export zip (or its folder), or .mcap file, as phri analyze reads",
    )
    p.add_argument(
        "--subject",
        action="append",
        metavar="ID",
        help="a subject to fit (repeat or comma-separate; default: every subject)",
    )
    p.add_argument(
        "--robot",
        metavar="NAME",
        help="fit only the trials recorded on this arm (needed when the trials ran on several)",
    )
    add_engine_options(p)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the subcommand and its two actions."""
    p = subparsers.add_parser(
        "twin",
        help="fit virtual subjects to recorded subjects (twins) and cross-validate them",
        description="Digital twins: the virtual-subject hand model fitted to each recorded "
        "subject's complete trials, its fit quality in twin_report.html, and a "
        "cross-validation across strategies.",
    )
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    f = sub.add_parser(
        "fit",
        help="fit a twin per subject and write a virtual-subjects file and twin_report.html",
        description="Fit the hand model of controller/subject.py to each subject's recorded "
        "trials; write the twins as a virtual-subjects file and twin_report.html (parameters, "
        "R² of force and position error per mode and trial, overlay figures, what was left "
        "out) beside it.",
    )
    _common(f)
    f.add_argument(
        "--trials",
        metavar="LIST",
        help="the trials to fit: strategies or STRATEGY:RUN, comma-separated (e.g. fla,fva or "
        "fla:2); default: all complete trials",
    )
    f.add_argument("--out", required=True, metavar="FILE", help="the twins file to write (YAML)")
    f.add_argument(
        "--report",
        metavar="DIR",
        help="folder of twin_report.html and its tables (default: the twins file's folder)",
    )
    f.add_argument(
        "--hand",
        choices=("one", "per-mode"),
        default="one",
        help="one: one hand (K, D, lateral offset) for both modes (default); per-mode: a hand "
        "per mode for each subject whose recorded trials say so (BIC lower by more than 10, K "
        "or D more than 10 %% apart; see the report's 'One hand model or one per mode')",
    )
    f.add_argument(
        "--no-replay",
        action="store_true",
        help="do not run the trials again with the twins (no position error, no loop overlay)",
    )
    c = sub.add_parser(
        "check",
        help="fit on some strategies' trials, predict the held-out strategy's metrics",
        description="For each subject: fit its twin on the trials of --fit-on, simulate its "
        "--held-out trials with the twin (same protocol, strategy parameters and arm) and "
        "compare the Table I metrics (RMSE, mean |F|, |Kdot|, max P_out) with the recorded.",
    )
    _common(c)
    c.add_argument("--fit-on", default="fla,fva", help="strategies to fit on (default fla,fva)")
    c.add_argument("--held-out", default="mpva", help="strategy to predict (default mpva)")
    c.add_argument(
        "--out",
        default="out/twin_check",
        metavar="DIR",
        help="output folder (default out/twin_check)",
    )


def _subjects(args: argparse.Namespace) -> list[str] | None:
    if not args.subject:
        return None
    return [s.strip() for part in args.subject for s in part.split(",") if s.strip()]


def run(args: argparse.Namespace) -> int:
    """Fit or check; exit code 2 on bad input."""
    from controller.runner import software_version
    from controller.twin import TwinError
    from data.analysis.recorded import AnalysisError, load_sources
    from data.config import ConfigError

    if args.action == "check":
        args.fit_on = [s.strip().lower() for s in args.fit_on.split(",") if s.strip()]
        args.held_out = args.held_out.strip().lower()
        if args.held_out in args.fit_on:
            return fail(f"--held-out {args.held_out} is also in --fit-on")
    try:
        engine = engine_from_args(args)
        loaded, read = load_sources(args.sources)
        if args.action == "fit":
            return _fit(args, loaded, read, engine, software_version())
        return _check(args, loaded, read, engine, software_version())
    except (AnalysisError, ConfigError, TwinError) as exc:
        return fail(str(exc))
    except OSError as exc:  # the twins file or the report cannot be written
        return fail(f"{exc.filename or 'output'}: cannot write: {exc.strerror or exc}")


def _write_report(
    folder: Path,
    title: str,
    fits: list[TwinFit],
    read: list[str],
    left_out: list[str],
    notes: list[str],
    **parts: Any,
) -> list[Path]:
    """The twin report in `folder`: the fits' estimates and twins, what was read and left out,
    the notes and the versions, with `parts` (the fit's quality and overlays, or a check's
    tables); the files written."""
    from controller.twin import estimates_table
    from data.analysis.twin_report import TwinReportContent, write_twin_report
    from data.trialfiles.layout import software_versions

    content = TwinReportContent(
        title=title,
        estimates=estimates_table(fits),
        read=read,
        left_out=left_out,
        notes=notes,
        twins=[f.params for f in fits],
        software=software_versions(),
        **parts,
    )
    return write_twin_report(content, folder)


def _fit(
    args: argparse.Namespace, loaded: LoadedTrials, read: list[str], engine: Engine, software: str
) -> int:
    from controller.twin import model_choice_table, quality_table, write_twins_file
    from controller.twin_check import fit_recorded, parse_trials, select_trials

    selection = select_trials(loaded, _subjects(args), parse_trials(args.trials), args.robot)
    result = fit_recorded(
        selection,
        engine,
        not args.no_replay,
        software,
        progress=print,
        hand_per_mode=args.hand == "per-mode",
    )
    if not result.fits:
        why = "; ".join(result.left_out[-3:]) or "no subject"
        return fail(f"no twin could be fitted ({why})")
    out = write_twins_file([f.params for f in result.fits], args.out)
    folder = Path(args.report) if args.report else out.parent
    files = _write_report(
        folder,
        "Twins of recorded subjects",
        result.fits,
        read,
        result.left_out,
        result.notes,
        quality=quality_table(result.fits),
        model_choice=model_choice_table(result.fits),
        recovery=result.recovery,
        overlays=result.overlays,
    )
    for fit in result.fits:
        unknown = fit.not_identified
        print(
            f"{fit.params.name}: K {fit.params.hand_stiffness:.1f} N/m, D "
            f"{fit.params.hand_damping:.2f} N s/m, lead {fit.params.assist_lead:.3f} s, lag "
            f"{fit.params.resist_lag:.3f} s"
            + (
                f"; resisting: K {rh.hand_stiffness:.1f} N/m, D {rh.hand_damping:.2f} N s/m"
                if (rh := fit.params.resist_hand) is not None
                else ""
            )
            + (f"; not identifiable: {', '.join(unknown.values())}" if unknown else "")
        )
    for line in result.left_out:
        print(f"left out: {line}")
    print(f"written: {out}, {files[-1]}")
    return 0


def _check(
    args: argparse.Namespace, loaded: LoadedTrials, read: list[str], engine: Engine, software: str
) -> int:
    from controller.twin_check import cross_validate, select_trials

    fit_on, held_out = args.fit_on, args.held_out
    selection = select_trials(
        loaded, _subjects(args), [(s, None) for s in [*fit_on, held_out]], args.robot
    )
    result = cross_validate(
        selection.frames,
        selection.metadata,
        fit_on,
        held_out,
        engine=engine,
        software=software,
        progress=print,
    )
    if result.table.empty:
        return fail("nothing to check (" + ("; ".join(result.notes[-3:]) or "no subject") + ")")
    files = _write_report(
        Path(args.out),
        f"Twins cross-validated: fitted on {'+'.join(s.upper() for s in fit_on)}, "
        f"predicting {held_out.upper()}",
        result.fits,
        read,
        selection.left_out,
        result.notes,
        check=result.table,
        check_summary=result.summary,
    )
    print(result.table.to_markdown(index=False, floatfmt=".4g"))
    print()
    print(result.summary.to_markdown(floatfmt=".4g"))
    print(f"written: {files[-1]}")
    return 0
