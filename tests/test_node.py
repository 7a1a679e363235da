"""The controller process on Zenoh: real sessions, separate processes, loopback only.

One controller (in-process MuJoCo plant, console watchdog on) serves the module; each test that
needs the console starts the stand-in console of tests/helpers_zenoh.py and may kill it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from controller.kinematics import Kinematics
from data.wire.events import PhaseEvent, SafetyEvent, TrialEvent
from data.wire.frames import StateFrame
from data.wire.keys import Keys
from protocols.loader import load_protocol
from tests.helpers_zenoh import (
    ControllerRig,
    Proc,
    assert_full_rate,
    call,
    console_args,
    controller_args,
    controller_rig,
    free_ports,
    open_client,
    seq_gaps,
    unique_rig,
    wait_alive,
)
from tests.protocol_support import jaco2_protocol

STREAM_SECONDS = 4.0


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ControllerRig]:
    with controller_rig("node", tmp_path_factory.mktemp("node"), "--strategy", "fla") as r:
        yield r


@pytest.fixture
def console(rig: ControllerRig) -> Iterator[Proc]:
    """The stand-in console, present for the test (killed or stopped at its end)."""
    proc = Proc(console_args(rig.keys.rig, rig.port), rig.tmp / f"console{time.monotonic_ns()}.log")
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if call(rig.session, rig.keys, "status").status.console_present:  # type: ignore[union-attr]
                break
            assert proc.popen.poll() is None, proc.output()
            time.sleep(0.1)
        else:
            raise AssertionError("the controller never saw the console")
        yield proc
    finally:
        proc.stop()


def frames_between(rig: ControllerRig, t0_ns: int, t1_ns: int) -> list[StateFrame]:
    frames, _ = rig.collector.snapshot()
    return [f for f in frames if t0_ns <= f.t_ns <= t1_ns]


def ensure_idle(rig: ControllerRig) -> None:
    """Stop any trial, release any hold, so each test starts from idle/done."""
    call(rig.session, rig.keys, "stop")
    status = call(rig.session, rig.keys, "status").status
    assert status is not None
    if status.holding:
        assert call(rig.session, rig.keys, "release").ok


def test_configure_start_stream_stop(rig: ControllerRig, console: Proc) -> None:
    s, k = rig.session, rig.keys
    ensure_idle(rig)
    rep = call(s, k, "configure", json.dumps({"strategy": "fha"}))
    assert rep.ok, rep.error
    assert rep.status is not None and rep.status.strategy == "fha"
    rep = call(s, k, "force_source", json.dumps({"kind": "subject", "subject": "V01"}))
    assert rep.ok, rep.error
    assert rep.status is not None and rep.status.force_source == "subject:V01"

    t_cmd = time.time_ns()
    rep = call(s, k, "start")
    assert rep.ok, rep.error
    t0 = time.time_ns()
    time.sleep(STREAM_SECONDS)
    t1 = time.time_ns()
    rep = call(s, k, "stop")
    assert rep.ok and "stopped" in rep.message
    assert rep.status is not None and rep.status.trial_state == "done"

    frames = [f for f in frames_between(rig, t0, t1) if f.trial_state == "running"]
    assert len(frames) >= 0.9 * STREAM_SECONDS * 100
    assert_full_rate(frames)
    assert seq_gaps(frames) <= 0.01 * len(frames)  # DROP under congestion, never block
    # The trial clock runs and the gains are FHA's.
    assert frames[-1].t > frames[0].t + 0.9 * STREAM_SECONDS
    assert frames[-1].gains.K == (400.0, 400.0, 400.0)
    assert {f.phase for f in frames} <= {"settle", "assist"}
    assert all(f.timing is not None and f.timing.duration > 0 for f in frames)
    assert not rig.collector.errors

    def trial_events() -> list[TrialEvent]:
        _, events = rig.collector.snapshot()
        return [e for e in events if isinstance(e, TrialEvent) and e.t_ns >= t_cmd]

    rig.collector.wait_for(lambda: len(trial_events()) >= 2, 5, "two trial events")
    trial = trial_events()
    assert [e.state for e in trial] == ["running", "done"]
    assert trial[0].reason == "command start" and trial[1].reason == "command stop"
    assert trial[0].strategy == "fha" and trial[0].protocol == "straight_line"
    _, events = rig.collector.snapshot()
    phases = [e for e in events if isinstance(e, PhaseEvent) and e.t_ns >= t_cmd]
    assert phases[0].phase == "settle" and phases[0].time_left > 30


def test_bad_commands_get_errors_and_the_rate_holds(rig: ControllerRig, console: Proc) -> None:
    s, k = rig.session, rig.keys
    ensure_idle(rig)
    assert call(s, k, "start").ok
    t0 = time.time_ns()
    bad = [
        ("fly", None, "unknown command 'fly'"),
        ("configure", b"{not json", "not valid JSON"),
        ("configure", json.dumps({"strategy": "fha", "gain": 3}), "field 'gain'"),
        ("configure", json.dumps({"strategy": "zzz"}), "unknown strategy 'zzz'"),
        ("configure", json.dumps({"strategy": "fha"}), "while a trial is running"),
        ("force_source", json.dumps({"kind": "subject"}), "needs one of"),
        ("force_source", json.dumps({"kind": "mouse"}), "while a trial is running"),
        ("pause", json.dumps({"now": True}), "field 'now'"),
        ("resume", None, "no paused trial"),
        ("release", None, "no safety hold"),
        ("tare", None, "while a trial is running"),
    ]
    for name, payload, expected in bad:
        rep = call(s, k, name, payload)
        assert not rep.ok, name
        assert expected in rep.error, (name, rep.error)
    # A protocol whose path leaves the workspace is refused with the field named.
    proto = jaco2_protocol("straight_line").model_dump()
    proto["path"]["end"] = [2.0, 0.0, 0.25]
    rep = call(s, k, "load_protocol", json.dumps({"protocol": proto}))
    assert not rep.ok and "field 'protocol'" in rep.error and "outside the workspace" in rep.error
    time.sleep(1.0)
    t1 = time.time_ns()
    status = call(s, k, "status").status
    assert status is not None and status.trial_state == "running"
    frames = frames_between(rig, t0, t1)
    assert_full_rate(frames)
    assert seq_gaps(frames) <= 0.01 * len(frames)  # DROP under congestion, never block
    assert call(s, k, "stop").ok


def test_stop_wins_over_a_start_sent_with_it(rig: ControllerRig, console: Proc) -> None:
    s, k = rig.session, rig.keys
    ensure_idle(rig)
    # Both queries leave at once; whichever tick they land in, the trial must end stopped.
    h_start = s.get(k.cmd("start"), timeout=15)
    h_stop = s.get(k.cmd("stop"), timeout=15)
    stop_reply = next(iter(h_stop))
    start_reply = next(iter(h_start))
    assert stop_reply.ok is not None
    if start_reply.ok is None:
        assert b"a stop arrived" in start_reply.err.payload.to_bytes()
    time.sleep(0.1)
    status = call(s, k, "status").status
    assert status is not None and status.trial_state in ("idle", "done")


def test_pause_resume_and_reconfigure(rig: ControllerRig, console: Proc) -> None:
    s, k = rig.session, rig.keys
    ensure_idle(rig)
    proto = load_protocol("straight_line").model_dump()
    proto["name"] = "short_line"
    proto["cycles"] = ["resist"]
    rep = call(s, k, "load_protocol", json.dumps({"protocol": proto}))
    assert rep.ok, rep.error
    assert rep.status is not None and rep.status.protocol == "short_line"
    rep = call(
        s,
        k,
        "configure",
        json.dumps({"strategy": "fla", "params": {"fixed": {"stiffness": 60, "damping": 40}}}),
    )
    assert rep.ok, rep.error
    assert call(s, k, "force_source", json.dumps({"kind": "none"})).ok
    assert call(s, k, "start").ok
    time.sleep(0.3)
    rep = call(s, k, "pause")
    assert rep.ok and rep.status is not None and rep.status.trial_state == "paused"
    t_paused = rep.status.t
    time.sleep(0.3)
    assert call(s, k, "status").status.t == pytest.approx(t_paused, abs=0.02)  # type: ignore[union-attr]
    assert call(s, k, "resume").ok
    time.sleep(0.3)
    rep = call(s, k, "stop")
    assert rep.ok and rep.status is not None and rep.status.t > t_paused
    frames, _ = rig.collector.snapshot()
    assert frames[-1].gains.K == (60.0, 60.0, 60.0)
    assert call(
        s,
        k,
        "load_protocol",
        json.dumps({"protocol": load_protocol("straight_line").model_dump(mode="json")}),
    ).ok


def test_killing_the_console_during_a_trial_holds_and_reports(
    rig: ControllerRig, console: Proc
) -> None:
    s, k = rig.session, rig.keys
    ensure_idle(rig)
    assert call(s, k, "force_source", json.dumps({"kind": "subject", "subject": "V02"})).ok
    assert call(s, k, "start").ok
    time.sleep(0.5)
    n_before = len(rig.collector.safety("console_lost"))
    console.kill()  # SIGKILL: no goodbye, the token vanishes with the connection
    rig.collector.wait_for(
        lambda: len(rig.collector.safety("console_lost")) > n_before, 20, "a console_lost event"
    )
    ev = rig.collector.safety("console_lost")[-1]
    assert ev.holding and "console presence lost" in ev.reason
    time.sleep(0.5)  # longer than the hold ramp
    status = call(s, k, "status").status
    assert status is not None
    assert status.trial_state == "holding" and status.holding and not status.console_present
    assert "console_lost" in status.hold_reason
    frames, events = rig.collector.snapshot()
    last = frames[-1]
    assert last.holding and last.trial_state == "holding"
    assert max(abs(v) for v in last.robot.dq_cmd) < 0.05  # the motion stopped
    trial = [e for e in events if isinstance(e, TrialEvent)][-1]
    assert trial.state == "holding" and "console_lost" in trial.reason
    # No new trial without the console; release is allowed (the arm only idles).
    rep = call(s, k, "start")
    assert not rep.ok and "release it first" in rep.error
    assert call(s, k, "release").ok
    rep = call(s, k, "start")
    assert not rep.ok and "no console presence" in rep.error
    assert any(
        isinstance(e, SafetyEvent) and e.kind == "released" for e in rig.collector.snapshot()[1]
    )


def test_killing_the_controller_drops_its_liveliness_token(tmp_path: Path) -> None:
    (port,) = free_ports(1)
    keys = Keys(unique_rig("kill"))
    proc = Proc(controller_args(keys.rig, port, "--no-console-watchdog"), tmp_path / "c.log")
    session = open_client(port)
    seen: list[zenoh.SampleKind] = []
    sub = session.liveliness().declare_subscriber(
        keys.controller_alive, lambda smp: seen.append(smp.kind), history=True
    )
    try:
        wait_alive(session, keys.controller_alive, proc)
        deadline = time.monotonic() + 10
        while zenoh.SampleKind.PUT not in seen and time.monotonic() < deadline:
            time.sleep(0.05)
        assert zenoh.SampleKind.PUT in seen
        proc.kill()
        deadline = time.monotonic() + 20
        while zenoh.SampleKind.DELETE not in seen and time.monotonic() < deadline:
            time.sleep(0.05)
        assert seen[-1] == zenoh.SampleKind.DELETE
        assert not any(
            r.ok is not None for r in session.liveliness().get(keys.controller_alive, timeout=1.0)
        )
    finally:
        sub.undeclare()
        proc.stop()
        session.close()


def test_session_flags_and_config_file(tmp_path: Path) -> None:
    import argparse

    from data.wire.session import (
        ZenohSessionError,
        add_zenoh_arguments,
        make_config,
        settings_from_args,
    )

    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    s = settings_from_args(parser.parse_args(["--zenoh-port", "7600"]), "controller")
    assert s.listen == ["tcp/127.0.0.1:7600"] and s.connect == [] and not s.multicast
    s = settings_from_args(parser.parse_args([]), "driver")
    assert s.connect == ["tcp/127.0.0.1:7447"] and s.listen == []
    lab = ["--zenoh-mode", "client", "--connect", "tcp/192.168.1.2:7447"]
    s = settings_from_args(parser.parse_args(lab), "controller")
    assert s.mode == "client" and s.connect == ["tcp/192.168.1.2:7447"] and s.listen == []
    cfg_file = tmp_path / "zenoh.json5"
    cfg_file.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7601"] } }')
    s = settings_from_args(parser.parse_args(["--zenoh-config", str(cfg_file)]), "controller")
    cfg = make_config(s)
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7601"]
    s = settings_from_args(
        parser.parse_args(["--zenoh-config", str(cfg_file), "--connect", "tcp/10.0.0.1:7447"]),
        "controller",
    )
    cfg = make_config(s)
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447"]
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7601"]
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(ZenohSessionError, match="bad.json5"):
        make_config(settings_from_args(parser.parse_args(["--zenoh-config", str(bad)]), "console"))
    with pytest.raises(ZenohSessionError, match="not found"):
        make_config(
            settings_from_args(
                parser.parse_args(["--zenoh-config", str(tmp_path / "none")]), "console"
            )
        )


def test_robot_model_is_served_for_the_trial_files(rig: ControllerRig) -> None:
    rep = call(rig.session, rig.keys, "robot_model")
    assert rep.ok
    assert rep.message.startswith("<mujoco") and 'name="ee"' in rep.message


def test_robot_geometry_is_served_and_every_frame_carries_its_link_poses(
    rig: ControllerRig, kin: Kinematics
) -> None:
    from data.wire.geometry import RobotGeometry

    rep = call(rig.session, rig.keys, "robot_geometry")
    assert rep.ok, rep.error
    geometry = RobotGeometry.model_validate_json(rep.message)
    assert geometry.link_names[0] == "base" and geometry.ee_parent == "handle"
    assert geometry.triangles > 0
    t0 = time.time_ns()
    time.sleep(0.3)
    frames = frames_between(rig, t0, time.time_ns())
    assert frames
    for frame in frames[::10]:
        poses = np.array(frame.robot.link_poses)
        assert poses.shape == (len(geometry.links), 7)
        assert np.allclose(poses, kin.frame_poses(np.array(frame.robot.q), geometry.link_names))


def test_sigterm_while_starting_up_exits_cleanly(tmp_path: Path) -> None:
    """A stop that comes while the controller is still starting (its Zenoh port open, the plant
    and loop being built, as when `phri demo` gives up at once) ends it cleanly: exit code 0,
    not death by the signal."""
    import signal
    import socket

    (port,) = free_ports(1)
    args = controller_args(unique_rig("term"), port, "--no-console-watchdog")
    proc = Proc(args, tmp_path / "controller.log")
    try:
        deadline = time.monotonic() + 60
        while True:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert proc.popen.poll() is None, proc.output()
            assert time.monotonic() < deadline, "the controller never listened"
            time.sleep(0.01)
        proc.popen.send_signal(signal.SIGTERM)
        code = proc.popen.wait(timeout=60)
    finally:
        proc.stop()
    assert code == 0, proc.output()
    assert "Traceback" not in proc.output()
