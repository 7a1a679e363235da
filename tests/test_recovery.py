"""Recovery of unfinished trial files: SIGKILL mid-trial, truncation anywhere, bad files."""

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from data.study.ledger import Ledger
from data.synthetic import synthetic_frames
from data.trialfiles.file_state import check_file
from data.trialfiles.layout import TOPIC_CONSOLE
from data.trialfiles.reader import read_trial
from data.trialfiles.recovery import RecoveryError, find_unfinished, recover_data_dir, recover_file
from data.trialfiles.writer import TrialRecorder

ROOT = Path(__file__).resolve().parents[1]
T0 = 1_765_000_000_000_000_000
RATE = 100

RECORD_100HZ = textwrap.dedent(
    """
    import sys, time
    from data.trialfiles.writer import TrialRecorder
    from data.synthetic import synthetic_frames
    rec = TrialRecorder(sys.argv[1], {"subject": "sub-01", "session": "ses-01", "run": 1},
                        [("protocol.yaml", "application/yaml", b"name: line_y")])
    start = time.monotonic()
    for i, frame in enumerate(synthetic_frames(100_000)):
        delay = start + i / 100 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        rec.write_frame(frame)
        if i == 50:
            rec.mark_phase("assist", t=frame.t)
        print(frame.seq, flush=True)
    """
)


def sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_sigkill_mid_trial_loses_at_most_the_last_second(tmp_path):
    path = tmp_path / "sub-01_ses-01_task-liney_acq-mpva_run-01.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", RECORD_100HZ, str(path)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    last = -1
    try:
        for line in proc.stdout:
            last = int(line)
            if last >= 3 * RATE:  # about 3 s into the trial
                break
        proc.send_signal(signal.SIGKILL)
        for line in proc.stdout.read().split():  # what it wrote before it died
            last = int(line)
    finally:
        proc.kill()
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    assert last >= 3 * RATE
    assert check_file(path) == "unfinished"
    original = sha(path)

    assert find_unfinished(tmp_path) == [path]
    report = recover_file(path)
    assert check_file(path) == "finished"
    partial = Path(report.original)
    assert partial.name == path.name + ".partial" and sha(partial) == original

    td = read_trial(path, validate=True)
    seqs = list(td.timeseries["seq"])
    # Every frame from the first on, with no hole, up to at most one second before the kill.
    assert seqs == list(range(len(seqs)))
    assert seqs[-1] >= last - RATE, (seqs[-1], last)
    assert report.frames == len(seqs) and report.messages == td.message_count
    assert td.trial == {"subject": "sub-01", "session": "ses-01", "run": 1}
    assert td.attachments["protocol.yaml"] == ("application/yaml", b"name: line_y")
    assert [m.data["name"] for m in td.channels[TOPIC_CONSOLE].messages] == ["assist"]
    rec_md = td.metadata["phri.recovery"]
    assert rec_md["original_file"] == partial.name and rec_md["frames"] == len(seqs)
    assert find_unfinished(tmp_path) == []


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    path = tmp_path_factory.mktemp("src") / "full.mcap"
    with TrialRecorder(path, {"subject": "sub-02"}, [("a.txt", "text/plain", b"A")]) as rec:
        for i, f in enumerate(synthetic_frames(600, t0_ns=T0)):
            rec.write_frame(f)
            if i % 100 == 99:
                rec.mark_phase(f"p{i}")  # one chunk per phase
    return path


def test_truncated_anywhere_keeps_a_prefix_of_complete_records(finished, tmp_path):
    full = read_trial(finished)
    frames = full.frames()
    data = finished.read_bytes()
    cuts = sorted({40, 200, 1000, *range(3000, len(data) - 40, len(data) // 17), len(data) - 38})
    kept = []
    for cut in cuts:
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(data[:cut])
        try:
            report = recover_file(path)
        except RecoveryError as exc:
            assert "header" in str(exc) and cut < 100
            assert path.read_bytes() == data[:cut]  # untouched
            continue
        td = read_trial(path, validate=cut == cuts[len(cuts) // 2])
        n = len(td.timeseries)
        assert td.frames() == frames[:n]  # a prefix, in order, content equal
        assert report.frames == n and report.bytes_kept <= cut
        assert td.metadata["phri.trial"] == {"subject": "sub-02"}
        kept.append(n)
    assert kept == sorted(kept) and kept[-1] == len(frames) and 0 < kept[len(kept) // 2]


@pytest.mark.parametrize(
    "content,match",
    [
        (b"", "empty"),
        (b"subject,score\n1,2\n", "not an MCAP"),
        (b"\x89MCAP0\r\n\x01\x10\x00", "truncated before its MCAP header"),
    ],
)
def test_bad_files_get_a_clear_message_and_stay_untouched(tmp_path, content, match):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    mtime = path.stat().st_mtime_ns
    with pytest.raises(RecoveryError, match=match):
        recover_file(path)
    assert path.read_bytes() == content and path.stat().st_mtime_ns == mtime
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap"]


def test_finished_and_in_use_files_are_left_alone(finished, tmp_path):
    copy = tmp_path / "done.mcap"
    shutil.copy(finished, copy)
    with pytest.raises(RecoveryError, match="already a finished"):
        recover_file(copy)
    live = tmp_path / "live.mcap"
    rec = TrialRecorder(live, {})
    try:
        for f in synthetic_frames(20, t0_ns=T0):
            rec.write_frame(f)
        rec.mark_phase("x")
        assert check_file(live) == "unfinished"
        assert find_unfinished(tmp_path) == []
        with pytest.raises(RecoveryError, match="still writing"):
            recover_file(live)
    finally:
        rec.close()
    assert check_file(live) == "finished"


def test_recorded_data_is_recoverable_while_recording_goes_on(tmp_path):
    live = tmp_path / "live.mcap"
    rec = TrialRecorder(live, {}, flush_interval=1.0)
    try:
        frames = list(synthetic_frames(40, t0_ns=T0))
        for f in frames:
            rec.write_frame(f)
        rec.mark_phase("resist", t=0.4)
        deadline = time.monotonic() + 20
        while True:  # a crash now would leave a copy like this one
            snap = tmp_path / "snapshot.mcap"
            snap.unlink(missing_ok=True)
            for p in tmp_path.glob("snapshot.mcap.partial*"):
                p.unlink()
            shutil.copy(live, snap)
            try:
                td = read_trial(snap) if recover_file(snap).messages else None
            except RecoveryError:
                td = None
            if td is not None and TOPIC_CONSOLE in td.channels:
                break
            assert time.monotonic() < deadline, "the phase change was never flushed"
            time.sleep(0.05)
        assert td.frames() == frames
    finally:
        rec.close()


def test_recover_data_dir_marks_the_ledger(tmp_path, finished, monkeypatch):
    monkeypatch.chdir(tmp_path)
    data = Path("phri-data")  # the default: relative to the working directory
    with Ledger(data) as led:
        a = led.start_trial(led.add_trial("sub-01", "ses-01", "line", "fla").trial_id)
        b = led.start_trial(led.add_trial("sub-01", "ses-01", "line", "fha").trial_id)
        c = led.start_trial(led.add_trial("sub-01", "ses-01", "line", "fva").trial_id)
        # a: cut mid-recording; b: never created a file; c: an empty file.
        cut = finished.read_bytes()
        led.mcap_file(a).write_bytes(cut[: len(cut) // 2])
        led.mcap_file(c).write_bytes(b"")
        lines = []
        outcomes = recover_data_dir(data, led, progress=lines.append)
        assert [Path(o.path).name for o in outcomes] == [Path(a.mcap_path).name]
        ta = led.trial(a.trial_id)
        assert ta.status == "interrupted" and ta.message_count == outcomes[0].report.messages > 0
        assert ta.kept_seconds == pytest.approx(outcomes[0].report.kept_seconds)
        assert "recovered" in ta.note
        assert (outcomes[0].trial_id, outcomes[0].status) == (a.trial_id, "interrupted")
        td = read_trial(led.mcap_file(a))
        assert td.outcome == outcomes[0].report.outcome == "interrupted"
        assert "cut short" in td.metadata["phri.outcome"]["note"]
        tb = led.trial(b.trial_id)
        assert (tb.status, tb.message_count, tb.kept_seconds) == ("interrupted", 0, 0.0)
        assert "no such file" in tb.note
        tc = led.trial(c.trial_id)
        assert tc.status == "interrupted" and "empty" in tc.note
        assert led.mcap_file(c).read_bytes() == b""  # untouched
        assert any("recovered" in line for line in lines)
        assert recover_data_dir(data, led) == []  # nothing left to do


def test_recover_file_writes_the_outcome_once(finished, tmp_path):
    data = finished.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="outcome must be one of"):
        recover_file(cut, "crashed")  # type: ignore[arg-type]
    assert cut.read_bytes() == data[: len(data) // 2] and check_file(cut) == "unfinished"
    report = recover_file(cut, "complete", "ended before the crash")
    td = read_trial(cut, validate=True)
    assert report.outcome == td.outcome == "complete"
    assert td.metadata["phri.outcome"]["note"] == "ended before the crash"
    assert td.metadata["phri.outcome"]["source"] == "recovery"
    assert len(td.timeseries) == report.frames > 0

    # A writer that died while finishing the file had already written its outcome: kept as is.
    path = tmp_path / "closing.mcap"
    with TrialRecorder(path, {}) as rec:
        for f in synthetic_frames(30, t0_ns=T0):
            rec.write_frame(f)
        rec.close(outcome="aborted", note="stopped by the experimenter")
    whole = path.read_bytes()
    # Cut just after the outcome record: the recorder closed its last chunk before writing it.
    path.write_bytes(whole[: whole.index(b"phri.outcome") + 200])
    assert check_file(path) == "unfinished"
    report = recover_file(path, "complete", "would be wrong")
    td = read_trial(path)
    assert report.outcome == td.outcome == "aborted"
    assert td.metadata["phri.outcome"]["note"] == "stopped by the experimenter"
    assert len(td.timeseries) == 30


RECORD_THEN_WAIT = textwrap.dedent(
    """
    import sys, time
    from data.trialfiles.layout import trial_metadata
    from data.trialfiles.writer import TrialRecorder
    from data.synthetic import synthetic_frames
    rec = TrialRecorder(sys.argv[1], trial_metadata("sub-01", "ses-01", 1, "fla", "line"),
                        flush_interval=1.0)
    for frame in synthetic_frames(int(sys.argv[2]), t0_ns=time.time_ns(), period=1.0):
        rec.write_frame(frame)
    rec.mark_phase("trial_complete")  # as the trial manager does when the trial ends
    while rec.stats().queued:
        time.sleep(0.01)
    synced = rec.stats().syncs  # wait for a sync after the last write, not merely two syncs
    while rec.stats().syncs <= synced:
        time.sleep(0.01)
    print(rec.stats().written, flush=True)
    rec.console_event("prompt", "nasa-tlx", text="the subject answers the TLX")
    time.sleep(600)  # the recorder stays open for the questionnaire
    """
)


def test_a_trial_that_ended_before_the_crash_stays_complete(tmp_path):
    """SIGKILL while the recorder is open after the trial ended (the NASA TLX): the recovered
    file says complete, as the ledger does, and keeps every frame; analysis takes it."""
    from data.analysis.recorded import load_trials

    data = tmp_path / "phri-data"
    n = 2000
    with Ledger(data) as led:
        led.plan_session("sub-01", "ses-01", "line", ["fla"])
        trial = led.start_trial(led.next_pending_trial("sub-01", "ses-01").trial_id)
        path = led.mcap_file(trial)
        proc = subprocess.Popen(
            [sys.executable, "-c", RECORD_THEN_WAIT, str(path), str(n)],
            stdout=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
        try:
            written = int(proc.stdout.readline())
            led.finish_trial(trial.trial_id, "complete", written, note="")
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        finally:
            proc.kill()
            proc.wait(10)
        # 10 messages a frame: the header, the parts of a synthetic frame, /tf and /scene
        assert proc.returncode == -signal.SIGKILL and written == 10 * n + 1
        assert check_file(path) == "unfinished"

        (outcome,) = recover_data_dir(data, led)
        assert (outcome.trial_id, outcome.status) == (trial.trial_id, "complete")
        after = led.trial(trial.trial_id)
        assert (after.status, after.message_count) == ("complete", written)
        td = read_trial(path, validate=True)
        assert td.outcome == outcome.report.outcome == "complete"
        assert "from the ledger" in td.metadata["phri.outcome"]["note"]
        assert list(td.timeseries["seq"]) == list(range(n))  # nothing lost
        assert outcome.report.messages >= written
        loaded = load_trials(data)
        assert [(s.strategy, s.run, s.outcome, s.rows) for s in loaded.sources] == [
            ("fla", 1, "complete", n)
        ], loaded.skipped
        assert recover_data_dir(data, led) == []
