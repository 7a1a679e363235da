"""Process faults on the controller side, with every process started for real.

A stand-in console (this file run as a script: ``python tests/test_faults_controller.py recorder
...``) declares the console's liveliness token, subscribes to the controller's state and events
and feeds a data.trialfiles.writer.TrialRecorder, as the console's recorder does. The test
process drives the controller (commands) and watches the stream with its own subscriber, so what the
file holds can be compared with what the controller published.

Faults tried:
- SIGKILL of the controller mid-trial: the recorder sees the controller's token vanish (within
  1 s), closes its file as aborted, and the file holds every frame it received up to the kill.
- SIGKILL of the console (the recorder): the controller holds within 200 ms and stands still;
  the unfinished file is recovered (all but at most the last second), the ledger marks the
  trial interrupted and the session resumes at that plan slot with a new run number.
- SIGKILL of both at once (the lab's power or the host fails): the file is recovered, all but
  at most the last second of what the controller published is kept.

SIGKILL of ``phri sim-robot`` under ``--plant zenoh`` is tested in tests/test_sim_robot.py
(test_sigkill_of_the_sim_robot_holds_and_reports).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import pytest  # noqa: E402
import zenoh  # noqa: E402

from data.study.ledger import Ledger  # noqa: E402
from data.trialfiles.file_state import check_file  # noqa: E402
from data.trialfiles.layout import trial_metadata  # noqa: E402
from data.trialfiles.reader import read_trial  # noqa: E402
from data.trialfiles.recovery import recover_data_dir  # noqa: E402
from data.trialfiles.writer import TrialRecorder  # noqa: E402
from data.wire.events import TrialEvent, decode_event  # noqa: E402
from data.wire.frames import StateFrame  # noqa: E402
from data.wire.keys import Keys  # noqa: E402
from data.wire.records import MessageError, decode  # noqa: E402
from tests.helpers_zenoh import (  # noqa: E402
    ControllerRig,
    Proc,
    call,
    controller_rig,
    open_client,
)

RATE = 100
RUN_SECONDS = 3.0


# --------------------------------------------------------------------------------------------
# The recorder stand-in (a console that records)
# --------------------------------------------------------------------------------------------


def _recorder_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=("recorder",))
    p.add_argument("--rig", required=True)
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--close-on-loss", action="store_true")
    args = p.parse_args(argv)
    keys = Keys(args.rig)
    session = open_client(args.port)
    rec = TrialRecorder(
        args.out, trial_metadata("sub-01", "ses-01", 1, "fla", "straight_line"), flush_interval=0.5
    )
    lock = threading.Lock()
    state = {"frames": 0, "phase": None, "closed": False}
    done = threading.Event()

    def on_state(sample: zenoh.Sample) -> None:
        try:
            frame = decode(StateFrame, sample.payload.to_bytes())
        except MessageError:
            return
        with lock:
            if state["closed"]:
                return
            if frame.phase != state["phase"]:  # as the console does at every phase change
                state["phase"] = frame.phase
                rec.mark_phase(frame.phase, t=frame.t, log_time_ns=frame.t_ns)
            rec.write_frame(frame)
            state["frames"] += 1
            if state["frames"] == 1:
                print("recording", flush=True)

    def on_event(sample: zenoh.Sample) -> None:
        try:
            rec.write_event(decode_event(sample.payload.to_bytes()))
        except (MessageError, TypeError):
            pass

    def on_alive(sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.DELETE:
            return
        lost = time.time_ns()
        print(f"lost {lost}", flush=True)
        if args.close_on_loss:
            with lock:
                state["closed"] = True
            rec.console_event("trial", "controller_lost", log_time_ns=lost)
            stats = rec.close(outcome="aborted", note="the controller's presence was lost")
            print(f"closed {stats.written} {state['frames']}", flush=True)
            done.set()

    token = session.liveliness().declare_token(keys.console_alive)
    subs = [
        session.declare_subscriber(keys.state, on_state),
        session.declare_subscriber(keys.events, on_event),
        session.liveliness().declare_subscriber(keys.controller_alive, on_alive),
    ]
    print("ready", flush=True)
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    done.wait()
    for s in subs:
        s.undeclare()
    token.undeclare()
    rec.close()
    session.close()
    return 0


def recorder_args(rig: str, port: int, out: Path, *extra: str) -> list[str]:
    """Command line of the recorder stand-in."""
    return [
        sys.executable,
        str(Path(__file__).resolve()),
        "recorder",
        "--rig",
        rig,
        "--port",
        str(port),
        "--out",
        str(out),
        *extra,
    ]


# --------------------------------------------------------------------------------------------
# Fixtures
# --------------------------------------------------------------------------------------------


@pytest.fixture
def setup(tmp_path: Path) -> Iterator[ControllerRig]:
    """A controller with the console watchdog on, and the test's own client and collector."""
    with controller_rig("fault", tmp_path, "--strategy", "fla") as rig:
        yield rig


def wait_line(proc: Proc, prefix: str, timeout: float = 60.0) -> str:
    """The first output line of `proc` that starts with `prefix`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in proc.output().splitlines():
            if line.startswith(prefix):
                return line
        if proc.popen.poll() is not None:
            raise AssertionError(f"process exited ({proc.popen.returncode}):\n{proc.output()}")
        time.sleep(0.02)
    raise AssertionError(f"no line {prefix!r} within {timeout} s:\n{proc.output()}")


def start_trial(s: ControllerRig, recorder: Proc) -> None:
    """Wait for the recorder (as the console), then configure and start a trial."""
    wait_line(recorder, "ready")
    deadline = time.monotonic() + 60
    while not call(s.session, s.keys, "status").status.console_present:  # type: ignore[union-attr]
        assert time.monotonic() < deadline, "the controller never saw the recorder's token"
        time.sleep(0.05)
    rep = call(s.session, s.keys, "force_source", json.dumps({"kind": "subject", "subject": "V01"}))
    assert rep.ok, rep.error
    rep = call(s.session, s.keys, "start")
    assert rep.ok, rep.error
    wait_line(recorder, "recording")


@contextlib.contextmanager
def recording_trial(
    s: ControllerRig, out: Path, *extra: str, seconds: float = RUN_SECONDS
) -> Iterator[Proc]:
    """The recorder stand-in (options `extra`) writing `out`, and a trial it records, started and
    run for `seconds` [s]; the recorder is stopped (if still up) at the end of the with-block."""
    recorder = Proc(recorder_args(s.keys.rig, s.port, out, *extra), s.tmp / "rec.log")
    try:
        start_trial(s, recorder)
        time.sleep(seconds)
        yield recorder
    finally:
        recorder.stop()


def running_frames(s: ControllerRig) -> list[StateFrame]:
    frames, _ = s.collector.snapshot()
    return [f for f in frames if f.trial_state == "running"]


# --------------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------------


def test_controller_sigkill_the_recorder_keeps_every_frame(setup: ControllerRig) -> None:
    s = setup
    out = s.tmp / "sub-01_ses-01_task-straightline_acq-fla_run-01.mcap"
    with recording_trial(s, out, "--close-on-loss") as recorder:
        t_kill = time.time_ns()
        s.controller.kill()  # SIGKILL mid-trial
        lost_ns = int(wait_line(recorder, "lost ", 20).split()[1])
        closed = wait_line(recorder, "closed ", 20).split()
        assert recorder.popen.wait(20) == 0, recorder.output()
    detect = (lost_ns - t_kill) / 1e9
    assert detect < 1.0, f"the recorder saw the controller lost after {detect:.3f} s"

    # The file is finished, says the trial was aborted, and holds every frame it received.
    assert check_file(out) == "finished"
    td = read_trial(out, validate=True)
    assert td.outcome == "aborted"
    assert len(td.timeseries) == int(closed[2])
    seen = running_frames(s)
    assert len(seen) > RUN_SECONDS * RATE * 0.9
    kept = set(td.timeseries["seq"])
    missing = [f.seq for f in seen if f.seq not in kept]
    assert len(missing) <= 0.01 * len(seen), f"{len(missing)} published frames not in the file"
    assert max(kept) >= seen[-1].seq - 2  # nothing near the kill was lost
    notes = [m.data["name"] for m in td.channels["/console/events"].messages]
    assert notes[-1] == "controller_lost"
    print(
        f"controller SIGKILL: token lost after {detect * 1e3:.0f} ms; file holds "
        f"{len(td.timeseries)} frames, {len(missing)} of the {len(seen)} running frames missing"
    )


def test_console_sigkill_holds_recovers_and_resumes(setup: ControllerRig) -> None:
    s = setup
    data = s.tmp / "phri-data"
    with Ledger(data) as led:
        led.plan_session("sub-01", "ses-01", "straight_line", ["fla", "fha"])
        slot = led.next_pending_trial("sub-01", "ses-01")
        assert slot is not None
        trial = led.start_trial(slot.trial_id)
        path = led.mcap_file(trial)
    with recording_trial(s, path) as recorder:
        t_kill = time.time_ns()
        recorder.kill()  # SIGKILL of the console: its token and its recorder die with it
    s.collector.wait_for(lambda: s.collector.safety("console_lost"), 10, "console_lost")
    time.sleep(0.5)
    frames, _ = s.collector.snapshot()
    after = [f for f in frames if f.t_ns > t_kill]
    hold = next(f for f in after if f.holding)
    still = next(f for f in after if f.holding and max(map(abs, f.robot.dq_cmd)) < 0.05)
    to_hold = (hold.t_ns - t_kill) / 1e9
    to_still = (still.t_ns - t_kill) / 1e9
    assert to_hold <= 0.2, f"hold {to_hold * 1e3:.0f} ms after the console's death"
    assert to_still <= 0.5, f"stand-still {to_still * 1e3:.0f} ms after the console's death"
    # No unsafe motion: once holding, the commanded joint speed only falls.
    speeds = [max(map(abs, f.robot.dq_cmd)) for f in after if f.t_ns >= hold.t_ns]
    assert max(speeds) <= speeds[0] + 0.02 and max(speeds[-20:]) < 0.01
    status = call(s.session, s.keys, "status").status
    assert status is not None and status.trial_state == "holding"

    # The console restarts: recovery keeps all but the last second, the ledger marks the trial
    # interrupted, and the session resumes at the same plan slot with the next run number.
    assert check_file(path) == "unfinished"
    with Ledger(data) as led:
        outcomes = recover_data_dir(data, led)
        assert [o.trial_id for o in outcomes] == [trial.trial_id], outcomes
        report = outcomes[0].report
        assert report is not None
        rec = led.trial(trial.trial_id)
        assert rec.status == "interrupted" and rec.message_count == report.messages
        resumed = led.next_pending_trial("sub-01", "ses-01")
        assert resumed is not None and resumed.order_index == trial.order_index
        assert resumed.trial_id != trial.trial_id and resumed.strategy == trial.strategy
        assert led.start_trial(resumed.trial_id).run == (trial.run or 0) + 1
    td = read_trial(path, validate=True)
    kept = set(td.timeseries["seq"])
    before = [f for f in running_frames(s) if f.t_ns <= t_kill - 1_000_000_000]
    missing = [f.seq for f in before if f.seq not in kept]
    assert len(before) > RATE and len(missing) <= 0.01 * len(before), missing[:20]
    print(
        f"console SIGKILL: hold after {to_hold * 1e3:.0f} ms, stand-still after "
        f"{to_still * 1e3:.0f} ms; recovered {report.frames} frames "
        f"({report.kept_seconds:.2f} s), {len(missing)} of {len(before)} frames older than 1 s "
        "missing"
    )


def test_power_loss_both_killed_the_file_is_recovered(setup: ControllerRig) -> None:
    s = setup
    data = s.tmp / "phri-data"
    with Ledger(data) as led:
        led.plan_session("sub-01", "ses-01", "straight_line", ["fla"])
        trial = led.start_trial(led.next_pending_trial("sub-01", "ses-01").trial_id)  # type: ignore[union-attr]
        path = led.mcap_file(trial)
    with recording_trial(s, path) as recorder:
        t_kill = time.time_ns()
        s.controller.popen.send_signal(signal.SIGKILL)
        recorder.popen.send_signal(signal.SIGKILL)
        s.controller.kill()
        recorder.kill()
    with Ledger(data) as led:
        outcomes = recover_data_dir(data, led)
        assert len(outcomes) == 1 and outcomes[0].report is not None, outcomes
        assert led.trial(trial.trial_id).status == "interrupted"
    td = read_trial(path, validate=True)
    kept = set(td.timeseries["seq"])
    published = running_frames(s)
    old = [f for f in published if f.t_ns <= t_kill - 1_000_000_000]
    missing = [f.seq for f in old if f.seq not in kept]
    assert len(old) > RATE and len(missing) <= 0.01 * len(old), missing[:20]
    trial_events = [e for e in td.channels["/controller/events/trial"].messages]
    assert trial_events and trial_events[0].data["state"] == "running"
    last_kept = max(f.t_ns for f in published if f.seq in kept)
    print(
        f"power loss: {len(kept)} frames kept, {len(missing)} of {len(old)} older than 1 s "
        f"missing, data kept up to {(t_kill - last_kept) / 1e6:.0f} ms before the kill"
    )


def test_trial_events_reach_the_file_before_the_kill(setup: ControllerRig) -> None:
    """Events are published at higher priority than the state: the recorder has the trial's
    'running' event even when it dies right after the start."""
    s = setup
    out = s.tmp / "events.mcap"
    with recording_trial(s, out, seconds=0.8) as recorder:  # longer than one flush interval
        recorder.kill()
    from data.trialfiles.recovery import recover_file

    recover_file(out)
    td = read_trial(out)
    events = td.channels["/controller/events/trial"].messages
    assert [e.data["state"] for e in events][:1] == ["running"]
    _, published = s.collector.snapshot()
    started = [e for e in published if isinstance(e, TrialEvent) and e.state == "running"]
    assert started and events[0].data["seq"] == started[-1].seq


def test_every_controller_thread_is_real_time(setup: ControllerRig) -> None:
    """Not only the loop: Zenoh's threads of a real-time controller are real-time too, or other
    processes starve them and the frames published on time are dropped (bench/load.py)."""
    import os

    pid = setup.controller.popen.pid
    policies = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            policies[int(tid)] = os.sched_getscheduler(int(tid))
        except OSError:
            continue
    status = call(setup.session, setup.keys, "status").status
    assert status is not None
    if not status.realtime:
        pytest.skip("real-time scheduling not permitted here (needs root or CAP_SYS_NICE)")
    normal = [t for t, p in policies.items() if p not in (os.SCHED_FIFO, os.SCHED_RR)]
    assert len(policies) > 5 and not normal, f"threads at normal priority: {normal} of {policies}"


def test_the_state_stream_rides_out_short_stalls() -> None:
    """The controller's links queue 16 batches at data priority (Zenoh's default is 2): the
    100 Hz state, sent unbatched and dropped when the queue is full, then survives stalls of the
    sending threads (bench/load.py: ~0.2 % of frames lost with 2, none with 16)."""
    from data.wire.session import add_zenoh_arguments, make_config, settings_from_args

    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    for role in ("controller", "driver"):
        cfg = make_config(settings_from_args(parser.parse_args([]), role))  # type: ignore[arg-type]
        assert json.loads(cfg.get_json("transport/link/tx/queue/size/data")) >= 16


if __name__ == "__main__":
    sys.exit(_recorder_main(sys.argv[1:]))
