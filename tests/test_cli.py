"""The `phri simulate` and `phri study` commands, run as a user would."""

import subprocess
import sys

import pandas as pd

from data.timeseries import COLUMN_NAMES
from phri.commands.common import SUBJECTS_FILE


def phri(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "phri", *args], capture_output=True, text=True, cwd=cwd, timeout=600
    )


def test_simulate_prints_metrics_and_writes_the_time_series(tmp_path):
    out = tmp_path / "sim"
    r = phri(
        "simulate",
        "--strategy",
        "fha",
        "--subject",
        "V03",
        "--cycles",
        "assist,resist",
        "--out",
        str(out),
        "--no-progress",
    )
    assert r.returncode == 0, r.stderr
    assert "FHA on V03" in r.stdout and "rmse" in r.stdout and "resist" in r.stdout
    frame = pd.read_csv(out / "straight_line_fha_V03.csv")
    assert list(frame.columns) == COLUMN_NAMES
    assert set(frame["phase"]) >= {"settle", "assist", "resist"}
    assert (out / "straight_line_fha_V03_metrics.json").is_file()


def test_bad_input_gets_a_clear_error_and_exit_code_2(tmp_path):
    r = phri("simulate", "--strategy", "pid")
    assert r.returncode == 2 and "valid strategies: fla, fha, fva, mpva" in r.stderr
    r = phri("simulate", "--strategy", "fla", "--cycles", "assist,jump")
    assert r.returncode == 2 and "cycles" in r.stderr
    r = phri("simulate", "--strategy", "mpva", "--set", "mpva.k_min=400")
    assert r.returncode == 2 and "k_min (400.0) must be below k_max" in r.stderr
    r = phri("study", "--who", "V01..V77")
    assert r.returncode == 2 and "unknown subject" in r.stderr
    assert "Traceback" not in r.stderr


def test_study_writes_tables_and_figures(tmp_path):
    out = tmp_path / "study"
    r = phri(
        "study",
        "--who",
        "V01,V02",
        "--strategies",
        "fla,fha",
        "--cycles",
        "assist,resist",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    t2 = pd.read_csv(out / "table2.csv", index_col=0)
    assert list(t2.index) == ["fla", "fha"]
    assert t2.loc["fha", "rmse"] < t2.loc["fla", "rmse"]
    per_trial = pd.read_csv(out / "per_trial.csv")
    assert len(per_trial) == 4
    for name in ("table1.md", "assist_resist.csv", "fig3_V01.png", "fig4.png"):
        assert (out / name).stat().st_size > 100
    assert (out / "fig4.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_old_spelling_of_the_subjects_file_option_still_works_with_a_warning(tmp_path, capsys):
    from phri.cli import main

    args = ["simulate", "--strategy", "fla", "--cycles", "assist", "--no-progress"]
    args += ["--out", str(tmp_path / "new"), "--virtual-subjects", str(SUBJECTS_FILE)]
    assert main(args) == 0
    assert "deprecated" not in capsys.readouterr().err
    args[-2:] = ["--subjects", str(SUBJECTS_FILE)]
    args[args.index("--out") + 1] = str(tmp_path / "old")
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "--subjects is deprecated" in err and "use --virtual-subjects" in err
