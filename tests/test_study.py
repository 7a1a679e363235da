"""The paper's comparison on the shipped virtual subjects (issue: adaptive strategies).

Runs the full straight-line protocol (2 assist + 1 resist cycles) for every strategy on S01..S05
and checks the paper's qualitative results (section 4.C, Tables I and II)."""

import pytest

from controller.study import run_study
from controller.subject import load_subjects
from data.config import strategy_config
from data.report import write_report
from phri.commands.common import SUBJECTS_FILE
from protocols.loader import load_protocol


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    subjects = load_subjects(SUBJECTS_FILE)
    names = ["S01", "S02", "S03", "S04", "S05"]
    trials, fallbacks = run_study(
        load_protocol("straight_line"),
        [strategy_config(n) for n in ("fla", "fha", "fva", "mpva")],
        [subjects.get(n) for n in names],
    )
    assert all(failed == 0 for failed, _ in fallbacks.values())
    return write_report(trials, tmp_path_factory.mktemp("study"))


@pytest.mark.slow
def test_tracking_order_of_the_paper(report):
    t2 = report.table2
    assert t2.loc["fha", "rmse"] < t2.loc["mpva", "rmse"] < t2.loc["fla", "rmse"]
    assert t2.loc["fha", "rmse"] < t2.loc["fva", "rmse"] < t2.loc["fla", "rmse"]


@pytest.mark.slow
def test_fha_needs_the_most_force(report):
    t2 = report.table2
    assert t2["force"].idxmax() == "fha"


@pytest.mark.slow
def test_mpva_adapts_smoother_than_fva_and_stays_passive(report):
    per = report.per_trial.set_index(["subject", "strategy"])
    t2 = report.table2
    assert t2.loc["mpva", "kdot"] <= 0.5 * t2.loc["fva", "kdot"]
    for subject in per.index.get_level_values("subject").unique():
        assert per.loc[(subject, "mpva"), "p_out_max"] <= 0.05
        assert per.loc[(subject, "fva"), "p_out_max"] > 10 * per.loc[(subject, "mpva"), "p_out_max"]
