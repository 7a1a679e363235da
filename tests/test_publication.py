"""Analysis for publication: several sources read as one study, Fig. 5 (NASA TLX), the
statistics across subjects (checked against scipy.stats and a case worked by hand), missing
cells reported, and report.html (opened in headless Chromium)."""

from __future__ import annotations

import zipfile

import numpy as np
import pandas as pd
import pytest
import scipy.stats
from test_export import record, tlx

from data.analysis.stats import study_statistics
from data.study.export import export_subject
from data.study.ledger import Ledger
from data.study.questionnaires import TLX_INSTRUMENT
from data.study.tlx_table import read_tsv
from phri.cli import main
from tests.console_support import browser, need_browser, screenshot

STRATEGIES = ["fla", "fva", "mpva"]
SUBJECTS = ["sub-01", "sub-02", "sub-03"]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """Three subjects x three strategies recorded with the project's recorder, a TLX after
    each strategy; sub-02 skipped its FVA TLX; sub-03 aborted one trial before completing it.
    sub-03's data comes as an export archive, the others as a data folder."""
    root = tmp_path_factory.mktemp("publication")
    lab, other = root / "lab-data", root / "other-data"
    seed = 0
    for data, subjects in ((lab, SUBJECTS[:2]), (other, SUBJECTS[2:])):
        with Ledger(data) as led:
            for sid in subjects:
                led.add_subject(sid)
                led.plan_session(sid, "ses-01", "line_y", STRATEGIES)
                if sid == "sub-03":
                    aborted = led.next_pending_trial(sid, "ses-01")
                    record(led, aborted, seed=99, outcome="aborted", n=150)
                while (trial := led.next_pending_trial(sid, "ses-01")) is not None:
                    t, _ = record(led, trial, seed=seed)
                    if (sid, t.strategy) == ("sub-02", "fva"):
                        led.record_questionnaire_skip(t.trial_id, TLX_INSTRUMENT, "tablet lost")
                    else:
                        led.record_tlx(sid, "ses-01", tlx(seed), trial_id=t.trial_id)
                    seed += 1
    archive = export_subject(other, "sub-03", root / "sub-03.zip", progress=None).path
    out = root / "report"
    return root, lab, archive, out


def test_several_sources_one_study_with_fig5_and_statistics(study, capsys):
    root, lab, archive, out = study
    assert main(["analyze", str(lab), str(archive), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"{lab}: 6 trial(s) of 2 subject(s) (sub-01, sub-02" in text
    assert "sub-03.zip: 3 trial(s) of 1 subject(s) (sub-03" in text
    assert "trial aborted; left out" in text  # sub-03's aborted attempt, with why
    for name in ("fig5.png", "report.html", "tlx.csv", "stats_tests.csv", "stats_posthoc.csv"):
        assert (out / name).stat().st_size > 0, name
    tests = pd.read_csv(out / "stats_tests.csv").set_index("measure")
    assert tests.loc["rmse", "test"] == "Friedman" and tests.loc["rmse", "n"] == 3
    # |Kdot| only between the variable strategies: Wilcoxon.
    assert (
        tests.loc["kdot", "test"] == "Wilcoxon signed-rank" and tests.loc["kdot", "strategies"] == 2
    )
    # The skipped TLX: sub-02 is left out of the TLX tests, and the report says why.
    assert tests.loc["raw_tlx", "n"] == 2 and tests.loc["raw_tlx", "left_out"] == 1
    stats_md = (out / "stats.md").read_text()
    assert "NASA TLX sub-02 FVA: skipped (tablet lost)" in stats_md
    assert "raw_tlx: sub-02 left out of the test (no value for FVA)" in stats_md
    posthoc = pd.read_csv(out / "stats_posthoc.csv")
    rmse = posthoc[posthoc["measure"] == "rmse"]
    assert len(rmse) == 3 and (rmse["p_holm"] >= rmse["p"]).all()
    tlx_table = pd.read_csv(out / "tlx.csv", index_col=0)
    assert list(tlx_table.columns) == ["FLA", "FVA", "MPVA"]
    assert tlx_table.loc["Raw TLX", "FVA"].endswith("(n=2)")


def test_friedman_equals_scipy_and_kendalls_w(study):
    root, lab, archive, out = study
    per_subject = pd.read_csv(out / "per_subject.csv", index_col=[0, 1])
    wide = per_subject["rmse"].unstack("strategy")[STRATEGIES]
    expected = scipy.stats.friedmanchisquare(*(wide[s] for s in STRATEGIES))
    tests = pd.read_csv(out / "stats_tests.csv").set_index("measure")
    assert tests.loc["rmse", "statistic"] == pytest.approx(expected.statistic)
    assert tests.loc["rmse", "p"] == pytest.approx(expected.pvalue)
    # Kendall's W = Q / (n (k - 1)).
    n, k = wide.shape
    assert tests.loc["rmse", "effect_size"] == pytest.approx(expected.statistic / (n * (k - 1)))


def test_a_case_worked_by_hand():
    """Five subjects, two strategies, B above A for every subject by 1..5: the signed ranks
    are all positive (T+ = 15, T- = 0), so W = min(T+, T-) = 0, the exact two-sided p is
    2 / 2**5 = 0.0625, and the rank-biserial r = (T- - T+) / 15 = -1 (A below B).
    Three strategies where C is always largest and A smallest: every subject ranks them 1, 2,
    3, so Friedman's Q = 12 / (n k (k + 1)) * sum(R_j^2) - 3 n (k + 1) with R = 5, 10, 15:
    12 / 60 * 350 - 60 = 10, and Kendall's W = Q / (n (k - 1)) = 1."""
    rows = []
    for i in range(5):
        base = 10.0 * i
        rows += [
            (f"sub-{i + 1:02d}", "a", "m", base),
            (f"sub-{i + 1:02d}", "b", "m", base + i + 1),
            (f"sub-{i + 1:02d}", "c", "m", base + 20),
        ]
    long = pd.DataFrame(rows, columns=["subject", "strategy", "measure", "value"])
    two = study_statistics(long, ["a", "b"]).tests.iloc[0]
    assert two["test"] == "Wilcoxon signed-rank"
    assert (two["statistic"], two["p"], two["effect_size"]) == pytest.approx((0.0, 0.0625, -1.0))
    three = study_statistics(long, ["a", "b", "c"])
    row = three.tests.iloc[0]
    assert row["test"] == "Friedman"
    assert (row["statistic"], row["effect_size"]) == pytest.approx((10.0, 1.0))
    assert row["p"] == pytest.approx(np.exp(-10.0 / 2))  # chi-square, 2 dof: exp(-Q/2)
    # Missing cells are reported, never dropped in silence.
    gap = long[~((long["subject"] == "sub-03") & (long["strategy"] == "b"))]
    stats = study_statistics(gap, ["a", "b", "c"])
    assert stats.tests.iloc[0]["n"] == 4 and stats.tests.iloc[0]["left_out"] == 1
    assert stats.missing == ["m: sub-03 left out of the test (no value for B)"]


def test_simulated_study_report_says_there_is_no_tlx(tmp_path):
    out = tmp_path / "study"
    args = ["study", "--who", "V01,V02", "--strategies", "fla,mpva", "--cycles", "assist"]
    assert main([*args, "--out", str(out)]) == 0
    page = (out / "report.html").read_text()
    assert "No NASA TLX: virtual subjects do not answer questionnaires" in page
    assert not (out / "fig5.png").exists()
    assert "Table II" in page and "data:image/png;base64," in page


@pytest.mark.browser
def test_report_opens_offline_in_chromium(study):
    need_browser()
    root, lab, archive, out = study
    if not (out / "report.html").exists():
        assert main(["analyze", str(lab), str(archive), "--out", str(out)]) == 0
    with browser(width=1200, height=900) as ctx:
        ctx.route("**/*", lambda route: route.abort() if not route.request.url.startswith(
            ("file:", "data:")) else route.continue_())  # fmt: skip
        page = ctx.new_page()
        page.goto((out / "report.html").as_uri())
        page.get_by_text("Fig. 5: NASA TLX").wait_for(timeout=15000)
        images = page.locator("img")
        assert images.count() == 3  # Figs. 3, 4 and 5, all inline
        for i in range(3):
            assert images.nth(i).evaluate("img => img.naturalWidth") > 0
        screenshot(page, "report_top")
        page.get_by_text("Fig. 5: NASA TLX").scroll_into_view_if_needed()
        screenshot(page, "report_fig5")
    with zipfile.ZipFile(archive) as zf:  # the archive's TLX went into the report
        assert any(n.endswith("phenotype/nasatlx.tsv") for n in zf.namelist())


def test_the_whole_study_as_one_archive(study, tmp_path, capsys):
    root, lab, archive, _ = study
    assert main(["export", "--all", "--data", str(lab), "--out", str(tmp_path / "s.zip")]) == 0
    with zipfile.ZipFile(tmp_path / "s.zip") as zf:
        participants = read_tsv(zf.read("participants.tsv"))
        tlx_rows = read_tsv(zf.read("phenotype/nasatlx.tsv"))
        names = zf.namelist()
    assert list(participants["participant_id"]) == ["sub-01", "sub-02"]
    assert set(tlx_rows["participant_id"]) == {"sub-01", "sub-02"} and len(tlx_rows) == 6
    assert {"sub-01/sub-01_trials.tsv", "sub-02/sub-02_trials.tsv"} <= set(names)
    out = tmp_path / "report"
    assert main(["analyze", str(tmp_path / "s.zip"), str(archive), "--out", str(out)]) == 0
    tests = pd.read_csv(out / "stats_tests.csv").set_index("measure")
    assert tests.loc["rmse", "n"] == 3 and tests.loc["raw_tlx", "n"] == 2
    assert main(["export", "--all", "--data", str(tmp_path / "none")]) == 2
    assert "no study ledger" in capsys.readouterr().err
