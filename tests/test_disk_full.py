"""Disk trouble: the data folder on a small filesystem that fills up during a trial.

A tmpfs of 1 MiB is mounted (as root) on a fresh temporary folder, partly filled with
a ballast file so that the trial's recording fills it within seconds at 100 Hz. What must hold:

- the recorder reports the error (``RecorderError``-free: ``.error`` is the OSError ENOSPC and
  ``on_error`` is called once), stops accepting, and never blocks the caller;
- the file written so far stays a valid, recoverable MCAP file holding every frame up to the
  last flush (at most about one second lost); recovery on the still-full disk says why it cannot
  write and leaves the original untouched; once space is freed it recovers in place;
- the ledger's SQLite on the full disk gives a LedgerError naming the file and loses no row
  written before, and works again once space is freed.

Skipped when not root or when tmpfs cannot be mounted.
"""

from __future__ import annotations

import errno
import hashlib
import os
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from data.study.ledger import Ledger, LedgerError
from data.synthetic import synthetic_frames
from data.trialfiles.file_state import check_file
from data.trialfiles.layout import trial_metadata
from data.trialfiles.reader import read_trial
from data.trialfiles.recovery import RecoveryError, recover_data_dir, recover_file
from data.trialfiles.writer import TrialRecorder

RATE = 100  # Hz
PACE = 1.0 / RATE


def _mount_tmpfs(size: str) -> Path:
    if os.geteuid() != 0:
        pytest.skip("mounting a small filesystem needs root")
    d = Path(tempfile.mkdtemp(prefix="phri-diskfull-"))
    res = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size},mode=0755", "tmpfs", str(d)],
        capture_output=True,
        text=True,
    )
    if res.returncode != 0:
        d.rmdir()
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip()}")
    return d


def _umount(d: Path) -> None:
    if subprocess.run(["umount", str(d)], capture_output=True).returncode != 0:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)
    d.rmdir()


@pytest.fixture
def small_fs() -> Iterator[Path]:
    """A 1 MiB tmpfs (the tests fill most of it with a ballast file, then free it)."""
    d = _mount_tmpfs("1m")
    try:
        yield d
    finally:
        _umount(d)


def free_bytes(d: Path) -> int:
    st = os.statvfs(d)
    return st.f_bavail * st.f_frsize


def ballast(d: Path, leave: int) -> Path:
    """A file that fills `d` up to `leave` bytes free."""
    path = d / "ballast.bin"
    size = max(0, free_bytes(d) - leave)
    with open(path, "wb") as f:
        f.write(b"\0" * size)
        f.flush()
        os.fsync(f.fileno())
    return path


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def record_until_full(rec: TrialRecorder, limit_s: float = 60.0) -> dict:
    """Feed 100 Hz frames until the recorder fails; what was accepted, call times, errors."""
    accepted = []
    refused = 0
    slowest = 0.0
    t0 = time.monotonic()
    frames = synthetic_frames(RATE * int(limit_s), t0_ns=time.time_ns(), period=2.0)
    for i, frame in enumerate(frames):
        delay = t0 + i * PACE - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        c0 = time.perf_counter()
        ok = rec.write_frame(frame)
        if i % 50 == 0:
            rec.mark_phase(frame.phase, t=frame.t)  # the console's phase marks: also no blocking
        slowest = max(slowest, time.perf_counter() - c0)
        if ok:
            accepted.append(frame.seq)
        else:
            refused += 1
            if rec.error is not None and refused > 20:
                break
    return {"accepted": accepted, "refused": refused, "slowest": slowest}


def test_recorder_on_a_disk_that_fills_up(small_fs: Path) -> None:
    ballast_file = ballast(small_fs, leave=200_000)  # about 3 s of a trial at 100 Hz
    errors: list[BaseException] = []
    called = threading.Event()

    def on_error(exc: BaseException) -> None:
        errors.append(exc)
        called.set()

    path = small_fs / "sub-01_ses-01_task-straightline_acq-fla_run-01.mcap"
    rec = TrialRecorder(path, {"subject": "sub-01", "session": "ses-01"}, on_error=on_error)
    out = record_until_full(rec)

    # Reported once, with the OS's reason; not accepting any more; never blocked the caller.
    assert called.wait(10)
    assert len(errors) == 1 and errors[0] is rec.error
    assert isinstance(rec.error, OSError) and rec.error.errno == errno.ENOSPC
    assert not rec.accepting and not rec.write_frame(next(iter(synthetic_frames(1))))
    assert out["refused"] > 0 and len(out["accepted"]) > RATE  # it recorded for a while first
    assert out["slowest"] < 1.0, f"a write call blocked for {out['slowest']:.3f} s"
    stats = rec.close(timeout=10)
    assert stats.error is not None and "No space left" in stats.error
    accepted = out["accepted"]

    # What is on disk is an unfinished but valid MCAP file.
    assert check_file(path) == "unfinished"
    original = sha(path)
    # Recovery cannot write its output on the full disk: a clear error, the original untouched,
    # no temporary file left behind.
    with pytest.raises(RecoveryError, match="No space left on device.*left untouched"):
        recover_file(path)
    assert sha(path) == original
    assert sorted(p.name for p in small_fs.iterdir()) == sorted([path.name, ballast_file.name])

    # Space freed (the experimenter moves data away): recovery rewrites it in place.
    ballast_file.unlink()
    report = recover_file(path)
    td = read_trial(path, validate=True)
    kept = list(td.timeseries["seq"])
    assert kept == accepted[: len(kept)], "the kept frames are a prefix of those accepted"
    lost = len(accepted) - len(kept)
    assert lost <= RATE, f"{lost} frames lost, more than the last second"
    assert report.frames == len(kept) and td.trial["subject"] == "sub-01"
    print(
        f"disk full after {len(accepted)} frames ({len(accepted) / RATE:.1f} s); kept "
        f"{len(kept)}, lost {lost}; slowest write call {out['slowest'] * 1e3:.2f} ms; {rec.error}"
    )
    assert sha(Path(report.original)) == original


def test_ledger_on_a_full_disk_keeps_its_rows(small_fs: Path) -> None:
    data = small_fs / "phri-data"
    with Ledger(data) as led:
        led.plan_session("sub-01", "ses-01", "line_y", ["fla", "fha"])
        first = led.next_pending_trial("sub-01", "ses-01")
        assert first is not None
        started = led.start_trial(first.trial_id)
        ballast_file = ballast(small_fs, leave=8_000)
        stored = 0
        with pytest.raises(LedgerError) as info:
            for i in range(10_000):
                led.record_questionnaire(
                    "sub-01", "ses-01", "note", "v1", {"i": i, "text": "x" * 500}, {}
                )
                stored += 1
        text = str(info.value)
        assert str(led.path) in text and "full" in text and "rows already written are kept" in text
        # Reads still work and nothing written before is lost; a refused write left no trace.
        assert len(led.questionnaires()) == stored
        # A small update may still fit in pages SQLite holds already; if not, it is refused
        # whole (the trial stays running), never half-done.
        try:
            led.finish_trial(started.trial_id, "complete", 100)
        except LedgerError as exc:
            assert "full" in str(exc)
            assert led.trial(started.trial_id).status == "running"
        # Space freed: the same connection writes again.
        ballast_file.unlink()
        if led.trial(started.trial_id).status == "running":
            led.finish_trial(started.trial_id, "complete", 100)
        led.record_questionnaire("sub-01", "ses-01", "note", "v1", {"i": -1}, {})
    with Ledger(data) as led:  # and everything is there after reopening
        assert len(led.questionnaires()) == stored + 1
        assert led.trial(started.trial_id).status == "complete"
        assert [t.status for t in led.trials()] == ["complete", "planned"]


def test_opening_a_ledger_on_a_full_disk_is_a_clear_error(small_fs: Path) -> None:
    ballast(small_fs, leave=0)
    with pytest.raises(LedgerError, match="phri-data"):
        Ledger(small_fs / "phri-data")


def test_a_trial_on_a_disk_that_fills_up_end_to_end(small_fs: Path) -> None:
    """The console's sequence: ledger start, recording until the disk is full, the ledger
    update that fails too, then (space freed) the start-up recovery marks the trial
    interrupted with what was kept."""
    data = small_fs / "phri-data"
    with Ledger(data) as led:
        led.plan_session("sub-01", "ses-01", "straight_line", ["fla"])
        trial = led.start_trial(led.next_pending_trial("sub-01", "ses-01").trial_id)  # type: ignore[union-attr]
        md = trial_metadata(trial.subject_id, trial.session_id, trial.run, "fla", "straight_line")  # type: ignore[arg-type]
        ballast_file = ballast(small_fs, leave=150_000)
        rec = TrialRecorder(led.mcap_file(trial), md)
        out = record_until_full(rec)
        rec.close(timeout=10)
        assert isinstance(rec.error, OSError)
        try:  # what the console tries after the recorder's error (it may or may not fit)
            led.finish_trial(trial.trial_id, "aborted", len(out["accepted"]), note="disk full")
        except LedgerError as exc:
            assert "full" in str(exc)
            assert led.trial(trial.trial_id).status == "running"
        ballast_file.unlink()
        outcomes = recover_data_dir(data, led)
        assert len(outcomes) == 1 and outcomes[0].error is None
        report = outcomes[0].report
        assert report is not None and len(out["accepted"]) - report.frames <= RATE
        status = led.trial(trial.trial_id).status
        assert status in ("interrupted", "aborted")
        if status == "interrupted":
            assert led.trial(trial.trial_id).message_count == report.messages
        assert check_file(led.mcap_file(trial)) == "finished"
        # The file says what the ledger says, whichever of the two the full disk allowed.
        assert outcomes[0].status == report.outcome == status
        assert read_trial(led.mcap_file(trial)).outcome == status
