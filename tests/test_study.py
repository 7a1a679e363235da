"""The paper's comparison on virtual subjects (issues: adaptive strategies; MPVA intent).

Runs the full straight-line protocol (2 assist + 1 resist cycles) for every strategy on the
shipped subjects V01..V05 and on three subjects written here, as a lab would write its own, and
checks the paper's qualitative results (section 4.C, Tables I and II) and the intent-aware
trade-off of MPVA's default preset on both groups, so that it does not hinge on the shipped five.
"""

import pandas as pd
import pytest

from controller.study import run_study
from data.analysis.metrics import cycle_metrics, intent_shares, trial_metrics
from data.analysis.report import write_report
from data.config import SubjectParams, strategy_config
from tests.protocol_support import jaco2_protocol

SHIPPED = ["V01", "V02", "V03", "V04", "V05"]
#: Subjects unlike the shipped ones: a soft hand that leads far, a stiff one that barely leads
#: or lags, one with a large offset and a long lag.
LAB_SUBJECTS = [
    SubjectParams(
        name="L01", seed=7001, hand_stiffness=60, hand_damping=8, assist_lead=1.4,
        resist_lag=1.0, noise_std=0.6, bias=(1.0, 0.8, -2.0), tremor_amplitude=0.4,
        tremor_frequency=6.0, reaction_time=0.35,
    ),
    SubjectParams(
        name="L02", seed=7002, hand_stiffness=250, hand_damping=20, assist_lead=0.6,
        resist_lag=0.6, noise_std=0.25, bias=(-0.3, -0.4, -3.0), reaction_time=0.15,
    ),
    SubjectParams(
        name="L03", seed=7003, hand_stiffness=140, hand_damping=12, assist_lead=0.9,
        resist_lag=1.3, lateral_offset=(0.02, 0.0, -0.01), noise_std=0.5,
        bias=(0.6, 0.3, -1.2), tremor_amplitude=0.3, reaction_time=0.3,
    ),
]  # fmt: skip


@pytest.fixture(scope="module")
def study(tmp_path_factory, shipped_subjects):
    subjects = [shipped_subjects.get(n) for n in SHIPPED] + LAB_SUBJECTS
    trials, fallbacks = run_study(
        jaco2_protocol("straight_line"),
        [strategy_config(n) for n in ("fla", "fha", "fva", "mpva")],
        subjects,
    )
    assert all(failed == 0 for failed, _ in fallbacks.values())
    shipped_trials = {k: v for k, v in trials.items() if k[0] in SHIPPED}
    return {
        "trials": trials,
        "fallbacks": fallbacks,
        "report": write_report(shipped_trials, tmp_path_factory.mktemp("study")),
    }


@pytest.fixture(scope="module")
def report(study):
    return study["report"]


def group_means(study, names):
    """Per strategy, the means over the subjects `names` of the trial metrics and the mean
    stiffness on the axis of motion in the assist and the resist cycles."""
    rows = []
    for (subject, strategy, _), frame in study["trials"].items():
        if subject in names:
            per_mode = cycle_metrics(frame)
            rows.append(
                {
                    "strategy": strategy,
                    **trial_metrics(frame),
                    "k_assist": per_mode.loc["assist", "k_path"],
                    "k_resist": per_mode.loc["resist", "k_path"],
                }
            )
    return pd.DataFrame(rows).groupby("strategy").mean().to_dict(orient="index")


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


@pytest.mark.slow
def test_intent_is_classified_right_once_the_reference_moves(study):
    for (subject, strategy, _), frame in study["trials"].items():
        if subject not in SHIPPED:
            continue
        shares = intent_shares(frame)
        assert shares["intent_assist"] >= 0.97, (subject, strategy, shares)
        assert shares["intent_resist"] >= 0.97, (subject, strategy, shares)


@pytest.mark.slow
@pytest.mark.parametrize("group", ["shipped", "lab"])
def test_mpva_default_reproduces_the_papers_trade_off(study, group):
    names = SHIPPED if group == "shipped" else [s.name for s in LAB_SUBJECTS]
    m = group_means(study, names)
    mpva, fva, fha = m["mpva"], m["fva"], m["fha"]
    assert 0.8 * fva["rmse"] <= mpva["rmse"] <= 1.2 * fva["rmse"]
    assert mpva["force"] <= 1.05 * fva["force"]
    assert mpva["force"] <= 0.85 * fha["force"]
    # Intent: compliant where the subject leads, stiff where it resists.
    assert mpva["k_assist"] <= 0.6 * mpva["k_resist"]
    assert mpva["k_assist"] <= 1.3 * fva["k_assist"]
    assert mpva["kdot"] <= 0.25 * fva["kdot"]
    assert mpva["p_out_max"] <= 0.05
    failed = sum(f for (s, st), (f, _) in study["fallbacks"].items() if st == "mpva" and s in names)
    assert failed == 0
