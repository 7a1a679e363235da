"""Analysis of recorded trials: archive == data folder == live metrics; bad files skipped."""

import shutil
import zipfile
from pathlib import Path

import pandas as pd
import pytest
from test_export import build_study

from data.analysis.metrics import trial_metrics
from data.analysis.recorded import AnalysisError, analyze, load_trials
from data.study.export import export_subject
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
    assert outcomes == ["aborted", "complete", "complete", "complete", "complete", "interrupted"]
    with pytest.raises(AnalysisError, match="unknown outcomes"):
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
