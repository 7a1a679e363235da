"""Analysis of recorded trials: archive == data folder == live metrics; bad files skipped."""

import shutil
import zipfile
from pathlib import Path

import pandas as pd
import pytest
from test_export import build_study, record

from data.analysis.metrics import trial_metrics
from data.analysis.recorded import AnalysisError, analyze, load_trials
from data.study.export import export_subject
from data.study.ledger import Ledger
from data.wire.frames import frames_to_dataframe
from phri.cli import main


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("analysis")
    data = root / "phri-data"
    live = build_study(data)
    archive = root / "archive.zip"
    # One archive of the whole study: the two subjects' exports merged.
    with zipfile.ZipFile(archive, "w") as out:
        for subject in ("sub-01", "sub-02"):
            part = export_subject(data, subject, root / f"{subject}.zip", progress=None)
            with zipfile.ZipFile(part.path) as zf:
                for name in zf.namelist():
                    if name.startswith(("sourcedata/", subject)):
                        out.writestr(name, zf.read(name))
    return root, data, archive, live


def test_archive_and_data_dir_give_the_same_tables(study):
    root, data, archive, live = study
    lines = []
    a = analyze(data, root / "from-dir", progress=lines.append)
    b = analyze(archive, root / "from-zip")
    for name in ("per_trial", "per_cycle", "table1", "table2"):
        left = getattr(a.report, name).reset_index(drop=True)
        right = getattr(b.report, name).reset_index(drop=True)
        pd.testing.assert_frame_equal(left, right)
    pd.testing.assert_frame_equal(a.per_subject, b.per_subject)
    assert len(a.report.per_trial) == 4  # the complete trials only
    assert set(a.report.table2.index) == {"fla", "mpva"}
    assert set(a.report.per_cycle["phase"]) == {"assist", "resist"}
    assert set(a.per_subject.index) == {
        (s, k) for s in ("sub-01", "sub-02") for k in ("fla", "mpva")
    }
    for f in a.files:
        assert f.exists() and f.stat().st_size > 0
    assert {f.name for f in a.files} >= {"fig3_sub-01.png", "fig4.png", "table2.csv"}
    assert any("left out" in why and "aborted" in why for why in a.loaded.skipped)
    assert any("interrupted" in why for why in a.loaded.skipped)
    assert any(line.startswith("[1/") for line in lines)


def test_recorded_metrics_equal_live_metrics(study):
    _, data, _, live = study
    loaded = load_trials(data)
    assert set(loaded.series) == set(live)
    for key, frames in live.items():
        live_df = frames_to_dataframe(frames)
        pd.testing.assert_frame_equal(loaded.series[key], live_df)
        assert trial_metrics(loaded.series[key]) == trial_metrics(live_df)


def test_include_other_outcomes(study):
    _, data, _, _ = study
    loaded = load_trials(data, include=("complete", "aborted", "interrupted"))
    outcomes = sorted(s.outcome for s in loaded.sources)
    assert outcomes == ["aborted", "complete", "complete", "complete", "complete"]
    assert any("practice trial; left out" in why for why in loaded.skipped)
    loaded = load_trials(data, include=("complete", "aborted", "interrupted", "practice"))
    assert [s.outcome for s in loaded.sources if s.practice] == ["interrupted"]
    with pytest.raises(AnalysisError, match="unknown --include values"):
        load_trials(data, include=("done",))


@pytest.mark.parametrize(
    "name,content,match",
    [
        ("empty.mcap", b"", "empty"),
        ("notes.mcap", b"not an mcap file at all\n", "not an MCAP"),
        ("cut.mcap", None, "never finished"),
    ],
)
def test_bad_files_are_reported_and_left_untouched(study, tmp_path, name, content, match):
    _, data, _, _ = study
    good = Path(load_trials(data).sources[0].file)
    folder = tmp_path / "mixed"
    folder.mkdir()
    shutil.copy(good, folder / good.name)
    bad = folder / name
    bad.write_bytes(content if content is not None else good.read_bytes()[:5000])
    before = (bad.read_bytes(), bad.stat().st_mtime_ns)
    loaded = load_trials(folder)
    assert len(loaded.series) == 1
    (why,) = loaded.skipped
    assert name in why and match in why
    assert (bad.read_bytes(), bad.stat().st_mtime_ns) == before
    assert sorted(p.name for p in folder.iterdir()) == sorted([good.name, name])
    # Alone, the bad file is a clear error, from the library and from the command line.
    with pytest.raises(AnalysisError, match=match):
        analyze(bad, tmp_path / "out")
    assert main(["analyze", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert (bad.read_bytes(), bad.stat().st_mtime_ns) == before


def test_not_a_source(tmp_path):
    junk = tmp_path / "junk.zip"
    junk.write_bytes(b"PK not really")
    with pytest.raises(AnalysisError, match="not a data folder, an export zip or an MCAP"):
        load_trials(junk)
    with pytest.raises(AnalysisError, match="no such file"):
        load_trials(tmp_path / "missing")
    with pytest.raises(AnalysisError, match="no MCAP files found"):
        analyze(tmp_path, tmp_path / "out")


def test_cli_on_an_archive(study, tmp_path, capsys):
    _, _, archive, _ = study
    out = tmp_path / "report"
    assert main(["analyze", str(archive), "--out", str(out), "--table1-subject", "sub-02"]) == 0
    text = capsys.readouterr().out
    assert "Table I" in text and "Table II" in text and "| mpva |" in text
    assert (out / "fig4.png").exists() and (out / "sources.csv").exists()
    sources = pd.read_csv(out / "sources.csv")
    assert set(sources["file"].str.split(":").str[-1].str.startswith("sourcedata/")) == {True}
    assert main(["analyze", str(archive), "--out", str(out), "--table1-subject", "sub-07"]) == 2


def test_repeated_runs_and_a_practice_run(tmp_path, capsys):
    """A session planned with Repetitions = 2, plus a practice run: the archive analyses with
    both runs of each strategy kept apart and the practice run left out unless asked for."""
    data = tmp_path / "phri-data"
    with Ledger(data) as led:
        led.add_subject("sub-03")
        led.plan_session("sub-03", "ses-01", "line_y", ["fla", "mpva"], repetitions=2)
        practice = led.add_trial("sub-03", "ses-01", "line_y", "fla")
        record(led, practice, seed=1)
        seed = 2
        while (trial := led.next_pending_trial("sub-03", "ses-01")) is not None:
            record(led, trial, seed=seed)
            seed += 1
        assert led.mcap_file(led.trial(practice.trial_id)).parent.name == "practice"
    archive = export_subject(data, "sub-03", tmp_path / "sub-03.zip", progress=None).path
    out = tmp_path / "report"
    assert main(["analyze", str(archive), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "practice trial; left out (include it with --include practice)" in text
    per_trial = pd.read_csv(out / "per_trial.csv")
    assert sorted(zip(per_trial["strategy"], per_trial["repetition"], strict=True)) == [
        ("fla", 1),
        ("fla", 2),
        ("mpva", 1),
        ("mpva", 2),
    ]
    assert per_trial["run"].is_unique and 1 not in set(per_trial["run"])  # run 1: practice
    per_subject = pd.read_csv(out / "per_subject.csv", index_col=[0, 1])
    assert list(per_subject["runs"]) == [2, 2]
    fla = per_trial[per_trial["strategy"] == "fla"]
    assert per_subject.loc[("sub-03", "fla"), "rmse"] == pytest.approx(fla["rmse"].mean())
    by_rep = pd.read_csv(out / "table2_by_repetition.csv", index_col=[0, 1])
    assert by_rep.loc[("fla", 2), "rmse"] == pytest.approx(fla["rmse"].iloc[1])
    assert main(["analyze", str(archive), "--out", str(out), "--include", "practice"]) == 0
    assert len(pd.read_csv(out / "per_trial.csv")) == 5
    assert pd.read_csv(out / "sources.csv")["practice"].sum() == 1
