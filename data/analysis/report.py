"""The study report: Table I (one subject), Table II (means over subjects), the assist/resist
split, and Figs. 3 and 4, from the time series of a set of trials. `phri study` (live
simulations) and `phri analyze` (recorded MCAP files) both write their report with this code.

Repeated runs of a strategy (a plan with Repetitions > 1, a rerun after an abort) stay apart
in the per-trial tables (the run is a level of their index, with its repetition: 1 for the
subject's first run of that strategy, 2 for the second, ...). Every subject weighs the same:
``per_subject`` averages a subject's runs of each strategy, Table I is one subject's row of it,
Table II the mean of the subjects' means, and ``table2_by_repetition`` Table II per repetition
(written when some strategy was run more than once by a subject)."""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from .metrics import cycle_metrics, summary_table, to_markdown, trial_metrics
from .plots import figure_3, figure_4

#: a trial's key in a report: (subject, strategy, run)
TrialKey = tuple[str, str, int]


@dataclass
class Report:
    """Tables of a report (also written to disk by write_report)."""

    per_trial: pd.DataFrame
    per_cycle: pd.DataFrame
    table1: pd.DataFrame
    table2: pd.DataFrame
    files: list[Path]
    #: means per subject and strategy over the runs, with ``runs``: how many
    per_subject: pd.DataFrame
    #: means per strategy and mode (assist, resist)
    assist_resist: pd.DataFrame
    #: the subject of Table I and Fig. 3
    table1_subject: str


#: a trial's metrics (data.analysis.metrics.trial_metrics) and its assist/resist split
TrialTables = tuple[dict[str, float], pd.DataFrame]


def trial_tables(frame: pd.DataFrame) -> TrialTables:
    """One trial's metrics and its per-cycle split, as metrics_tables gathers them."""
    return trial_metrics(frame), cycle_metrics(frame)


def metrics_tables(
    trials: Mapping[TrialKey, pd.DataFrame],
    computed: Mapping[TrialKey, TrialTables] | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per-trial metrics and the per-cycle (assist/resist) split, one row per trial (and mode);
    `computed` holds trial_tables already computed (e.g. while the other trials ran)."""
    per_trial, per_cycle = [], []
    for (subject, strategy, run), frame in trials.items():
        key = (subject, strategy, run)
        metrics, split = computed[key] if computed and key in computed else trial_tables(frame)
        per_trial.append({"subject": subject, "strategy": strategy, "run": run, **metrics})
        split = split.reset_index()
        split.insert(0, "run", run)
        split.insert(0, "strategy", strategy)
        split.insert(0, "subject", subject)
        per_cycle.append(split)
    trials_table = pd.DataFrame(per_trial)
    trials_table.insert(
        3, "repetition", trials_table.groupby(["subject", "strategy"])["run"].rank().astype(int)
    )
    return trials_table, pd.concat(per_cycle, ignore_index=True)


def per_subject_table(per_trial: pd.DataFrame) -> pd.DataFrame:
    """Means per subject and strategy over their runs, with the number of runs (``runs``)."""
    table = summary_table(per_trial, ["subject", "strategy"])
    runs = per_trial.groupby(["subject", "strategy"], sort=False)["run"].count()
    table.insert(0, "runs", runs)
    return table


def write_report(
    trials: Mapping[TrialKey, pd.DataFrame],
    out_dir: str | Path,
    table1_subject: str | None = None,
    label: str = "",
    computed: Mapping[TrialKey, TrialTables] | None = None,
    fork_figure: bool = False,
) -> Report:
    """Write per_trial/per_cycle/table1/table2 as CSV and Markdown and fig3/fig4 as PNG;
    `computed`: trial_tables of some of the trials, already computed. `fork_figure`: render
    Fig. 3 in a forked process meanwhile (for a command-line process of its own: forking a
    process whose other threads may hold locks, such as the console server, is not safe)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    subjects = list(dict.fromkeys(subj for subj, _, _ in trials))
    subject = table1_subject or subjects[0]
    if subject not in subjects:
        raise ValueError(f"no trials of subject {subject!r} for Table I; have {subjects}")
    latest: dict[str, tuple[int, pd.DataFrame]] = {}
    for (subj, strategy, run), frame in trials.items():
        if subj == subject and run >= latest.get(strategy, (-1, None))[0]:
            latest[strategy] = (run, frame)
    fig3_args = ({s: f for s, (_, f) in latest.items()}, out / f"fig3_{subject}.png")
    fig3_title = f"{label} subject {subject}: deviation, force, stiffness, damping".strip()
    with _figure_process(fork_figure) as aside:
        # Fig. 3 renders in a second process while this one makes the tables and Fig. 4.
        fig3 = aside.submit(figure_3, *fig3_args, title=fig3_title) if aside else None
        per_trial, per_cycle = metrics_tables(trials, computed)
        per_subject = per_subject_table(per_trial)
        means = per_subject.drop(columns=["runs"]).reset_index()
        table1 = summary_table(means[means["subject"] == subject], ["strategy"])
        table2 = summary_table(means, ["strategy"])
        split = per_cycle.groupby(["strategy", "phase"], sort=False).mean(numeric_only=True)
        split = split.drop(columns=["run"], errors="ignore")
        tables = [
            ("per_trial", per_trial.set_index(["subject", "strategy", "run"])),
            ("per_cycle", per_cycle.set_index(["subject", "strategy", "run", "phase"])),
            ("table1", table1),
            ("table2", table2),
            ("assist_resist", split),
        ]
        if per_trial["repetition"].max() > 1:
            tables.append(("table2_by_repetition", repetition_table(per_trial)))
        files = []
        for name, table in tables:
            csv = out / f"{name}.csv"
            table.to_csv(csv)
            md = out / f"{name}.md"
            md.write_text(to_markdown(table))
            files += [csv, md]
        fig4 = figure_4(means, out / "fig4.png", title=f"{label} per subject".strip())
        files.append(fig3.result() if fig3 else figure_3(*fig3_args, title=fig3_title))
        files.append(fig4)
    return Report(per_trial, per_cycle, table1, table2, files, per_subject, split, subject)


def _figure_process(fork: bool) -> AbstractContextManager[ProcessPoolExecutor | None]:
    """A process to render a figure in, forked so that it starts with this process's imports
    (matplotlib included) at once; None unless `fork` on Linux (a spawned process would
    import matplotlib first, for longer than the figure takes)."""
    if not fork or sys.platform != "linux":
        return nullcontext()
    return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("fork"))


def repetition_table(per_trial: pd.DataFrame) -> pd.DataFrame:
    """Table II per repetition: the mean over subjects of each strategy's n-th run."""
    means = summary_table(per_trial, ["repetition", "subject", "strategy"]).reset_index()
    return summary_table(means, ["strategy", "repetition"])
