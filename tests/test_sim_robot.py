"""`phri sim-robot` and `phri controller --plant zenoh`: the driver contract of controller/DRIVER.md
over real Zenoh sessions in separate processes on loopback."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from controller.kinematics import Kinematics
from data.wire.driver import (
    DriverCommand,
    DriverInfo,
    DriverJointState,
    DriverResetRequest,
    DriverWrench,
)
from data.wire.events import Status
from data.wire.keys import Keys, ZenohSettings
from data.wire.records import decode, now_ns
from tests.helpers_zenoh import (
    Collector,
    Proc,
    call,
    controller_args,
    free_ports,
    open_client,
    seq_gaps,
    sim_robot_args,
    stream_rate,
    unique_rig,
    wait_alive,
)

Q_HOME = Kinematics.jaco2().q_home


class DriverListener:
    """Collects the driver's joint state and wrench, validated."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.states: list[DriverJointState] = []
        self.wrenches: list[DriverWrench] = []
        self._subs = [
            session.declare_subscriber(
                keys.driver_joint_state,
                lambda s: self.states.append(decode(DriverJointState, s.payload.to_bytes())),
            ),
            session.declare_subscriber(
                keys.driver_wrench,
                lambda s: self.wrenches.append(decode(DriverWrench, s.payload.to_bytes())),
            ),
        ]

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def test_driver_contract(tmp_path: Path) -> None:
    """State and wrench out, commands in, command timeout, reset and info queryables."""
    (port,) = free_ports(1)
    keys = Keys(unique_rig("drv"))
    # The test plays the controller: it listens, the driver connects.
    session = zenoh.open(ZenohSettings.for_role("controller", port).apply(zenoh.Config()))
    listener = DriverListener(session, keys)
    proc = Proc(sim_robot_args(keys.rig, port, "--cmd-timeout", "0.1"), tmp_path / "sim.log")
    cmd_pub = session.declare_publisher(keys.driver_cmd)
    try:
        wait_alive(session, keys.driver_alive, proc)
        time.sleep(1.5)
        states = list(listener.states)
        assert len(states) > 100 and len(listener.wrenches) > 100
        assert stream_rate(states) > 90  # type: ignore[arg-type]
        assert seq_gaps(states) <= 0.01 * len(states)  # type: ignore[arg-type]
        assert np.allclose(states[-1].q, Q_HOME, atol=0.02)
        assert len(listener.wrenches[-1].wrench) == 6

        info = [r for r in session.get(keys.driver_info, timeout=5) if r.ok is not None]
        d = decode(DriverInfo, info[0].ok.payload.to_bytes())
        assert d.dof == 7 and d.simulated and d.rate_hz == 100

        # Joint 1 turns while commands keep coming ...
        q0 = listener.states[-1].q[0]
        for i in range(50):
            cmd_pub.put(DriverCommand(t_ns=now_ns(), seq=i, dq=[0.3, 0, 0, 0, 0, 0, 0]).to_json())
            time.sleep(0.01)
        assert listener.states[-1].q[0] > q0 + 0.05
        assert listener.states[-1].dq[0] > 0.1
        # ... a malformed command is ignored ...
        cmd_pub.put(b'{"t_ns": 1, "dq": [1, 2]}')
        # ... and when they stop, the driver stands still after its command timeout.
        time.sleep(0.5)
        assert abs(listener.states[-1].dq[0]) < 0.02
        n = len(listener.states)
        time.sleep(0.2)
        assert len(listener.states) > n  # still streaming

        # reset: a bad request is refused with the field named, a good one moves the arm home.
        bad = list(session.get(keys.driver_reset, payload=b'{"q0": [0, 0]}', timeout=5))
        assert bad[0].ok is None and b"q0 has 2 joints" in bad[0].err.payload.to_bytes()
        req = DriverResetRequest(q0=Q_HOME.tolist()).model_dump_json()
        good = list(session.get(keys.driver_reset, payload=req, timeout=5))
        js = decode(DriverJointState, good[0].ok.payload.to_bytes())
        assert np.allclose(js.q, Q_HOME, atol=1e-9)
    finally:
        listener.close()
        cmd_pub.undeclare()
        proc.stop()
        session.close()
    assert "Traceback" not in proc.output()


@pytest.fixture(scope="module")
def remote(
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[tuple[Keys, int, zenoh.Session, Collector, Proc, Path]]:
    """A controller with --plant zenoh (console watchdog off) and its first sim-robot."""
    tmp = tmp_path_factory.mktemp("remote")
    (port,) = free_ports(1)
    keys = Keys(unique_rig("rem"))
    sim = Proc(sim_robot_args(keys.rig, port), tmp / "sim0.log")
    ctl = Proc(
        controller_args(
            keys.rig, port, "--plant", "zenoh", "--no-console-watchdog", "--strategy", "fha"
        ),
        tmp / "controller.log",
    )
    session = open_client(port)
    collector = Collector(session, keys)
    try:
        wait_alive(session, keys.controller_alive, ctl)
        yield keys, port, session, collector, sim, tmp
    finally:
        collector.close()
        ctl.stop()
        sim.stop()
        session.close()


def ready(s: zenoh.Session, keys: Keys) -> Status:
    """Status once the driver's state arrives, with any hold from a slow start released and
    any trial a failed test before this one left running stopped (so a rerun starts clean)."""
    if (first := call(s, keys, "status").status) is not None and first.trial_state in (
        "running",
        "paused",
    ):
        assert call(s, keys, "stop").ok
    deadline = time.monotonic() + 30
    while True:
        status = call(s, keys, "status").status
        assert status is not None
        if status.plant_ok:
            break
        assert time.monotonic() < deadline, "the driver's state never arrived"
        time.sleep(0.1)
    if status.holding:  # a busy machine may have starved the driver for > plant_timeout
        assert call(s, keys, "release").ok
        status = call(s, keys, "status").status
        assert status is not None
    return status


def test_controller_drives_the_sim_robot(remote: tuple) -> None:
    keys, _, s, collector, _, _ = remote
    status = ready(s, keys)
    assert status.plant == "zenoh" and status.plant_ok
    assert call(s, keys, "force_source", json.dumps({"kind": "subject", "subject": "V01"})).ok
    assert call(s, keys, "start").ok
    t0 = time.time_ns()
    time.sleep(4.0)  # 2 s settling, then the reference moves along the line
    t1 = time.time_ns()
    frames = [f for f in collector.snapshot()[0] if t0 <= f.t_ns <= t1]
    tm0, tm1 = frames[0].timing, frames[-1].timing
    assert stream_rate(frames) >= 99.0, (
        f"{stream_rate(frames):.2f} Hz, {seq_gaps(frames)} lost, "
        f"{tm1.missed - tm0.missed} missed, overruns={tm1.overruns - tm0.overruns}"
    )
    assert seq_gaps(frames) <= 0.01 * len(frames)  # DROP under congestion, never block
    running = [f for f in frames if f.trial_state == "running"]
    assert len(running) > 300
    p = np.array([f.ee.p for f in running])
    p_r = np.array([f.poses.p_r for f in running])
    assert np.ptp(p_r[:, 1]) > 0.01  # the reference moved ...
    assert np.ptp(p[:, 1]) > 0.01  # ... and the remote arm followed it
    assert max(f.ee.error for f in running[-100:]) < 0.05
    assert any(abs(v) > 1e-3 for f in running[-50:] for v in f.robot.dq)
    rep = call(s, keys, "stop")
    assert rep.ok


def test_sigkill_of_the_sim_robot_holds_and_reports(remote: tuple) -> None:
    keys, port, s, collector, sim, tmp = remote
    ready(s, keys)
    assert call(s, keys, "start").ok
    time.sleep(0.5)
    n = len(collector.safety("plant_lost"))
    sim.kill()  # SIGKILL
    collector.wait_for(lambda: len(collector.safety("plant_lost")) > n, 10, "a plant_lost event")
    ev = collector.safety("plant_lost")[-1]
    assert ev.holding and "stopped arriving" in ev.reason and ev.limit == pytest.approx(0.15)
    status = call(s, keys, "status").status
    assert status is not None and status.trial_state == "holding" and not status.plant_ok
    rep = call(s, keys, "release")
    assert not rep.ok and "still not arriving" in rep.error
    rep = call(s, keys, "start")
    assert not rep.ok
    # The frames keep coming (the controller stays up) and report the hold.
    frames = collector.snapshot()[0]
    assert frames[-1].holding
    # A new driver comes up: the hold can be released and the arm sent home.
    sim2 = Proc(sim_robot_args(keys.rig, port), tmp / "sim1.log")
    try:
        # Peers connected only to the controller do not see each other's keys: ask the controller.
        deadline = time.monotonic() + 90
        while not call(s, keys, "status").status.plant_ok:  # type: ignore[union-attr]
            assert time.monotonic() < deadline, sim2.output()
            assert sim2.popen.poll() is None, sim2.output()
            time.sleep(0.1)
        rep = call(s, keys, "release")
        assert rep.ok, rep.error
        rep = call(s, keys, "reset")
        assert rep.ok, rep.error
        time.sleep(0.3)
        after = [f for f in collector.snapshot()[0] if f.t_ns > rep.t_ns]
        assert after and np.allclose(after[-1].robot.q, Q_HOME, atol=0.02)
        assert after[-1].trial_state == "idle"
    finally:
        sim2.stop()


@pytest.mark.parametrize("mismatch", ["joint_state", "info"])
def test_controller_refuses_a_driver_of_another_joint_count(tmp_path: Path, mismatch: str) -> None:
    """A stand-in driver for a 6-joint arm: its joint states (or its driver/info) say so, and
    `phri controller --plant zenoh` for the 7-joint Jaco-2 exits with an error naming it."""
    (port,) = free_ports(1)
    keys = Keys(unique_rig("dof"))
    session = open_client(port)  # connects once the controller listens
    dof = 6 if mismatch == "joint_state" else 7
    info = DriverInfo(t_ns=now_ns(), seq=1, name="six-axis", dof=6, rate_hz=100, simulated=True)
    stop = threading.Event()

    def serve_info(query: zenoh.Query) -> None:
        query.reply(query.key_expr, info.to_json())

    def publish() -> None:
        js_pub = session.declare_publisher(keys.driver_joint_state)
        w_pub = session.declare_publisher(keys.driver_wrench)
        seq = 0
        while not stop.is_set():
            seq += 1
            js = DriverJointState(t_ns=now_ns(), seq=seq, q=[0.1] * dof, dq=[0.0] * dof)
            js_pub.put(js.to_json())
            w_pub.put(DriverWrench(t_ns=now_ns(), seq=seq, wrench=[0.0] * 6).to_json())
            time.sleep(0.01)

    info_q = session.declare_queryable(keys.driver_info, serve_info)
    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    # The refused joint states run the wait out: 15 s, so that on a loaded machine the first
    # message (this session connects only once the controller listens) arrives within it.
    args = ["--plant", "zenoh", "--plant-wait", "15", "--no-console-watchdog"]
    ctl = Proc(controller_args(keys.rig, port, *args), tmp_path / "controller.log")
    try:
        code = ctl.popen.wait(timeout=120)
    finally:
        stop.set()
        thread.join(5)
        ctl.stop()
        info_q.undeclare()
        session.close()
    out = ctl.output()
    assert code == 1, out
    assert "Traceback" not in out
    if mismatch == "joint_state":
        assert f"{keys.driver_joint_state}: 6 joints, expected 7" in out, out
        assert "the last message was refused" in out
    else:
        assert "the driver 'six-axis' has 6 joints, the robot model 7" in out, out
