"""Any arm: the shipped robots (Jaco-2, Panda, Gen3, iiwa, xArm7), a lab's own URDF, protocols
placed on each arm and checked for reach, and the simulated driver naming its arm over Zenoh.

Each arm runs one short straight-line trial per strategy, shared by the tests that read them.
"""

from __future__ import annotations

import json
import time
from functools import cache
from pathlib import Path

import mujoco
import numpy as np
import pandas as pd
import pytest

from controller.arms import Arm, RobotError, load_robot, shipped_robots
from controller.reach import ReachError, check_path
from controller.simulation import TrialResult, run_trial
from controller.subject import load_subjects
from data.analysis.metrics import trial_metrics
from data.analysis.recorded import AnalysisError, analyze, analyze_by_robot
from data.config import ConfigError, ProtocolConfig, Workspace, strategy_config
from data.synthetic import synthetic_frames
from data.trialfiles.layout import trial_metadata
from data.trialfiles.writer import TrialRecorder
from data.wire.keys import Keys
from phri.cli import main
from phri.commands.common import SUBJECTS_FILE
from protocols.loader import load_protocol
from tests.helpers_zenoh import (
    Collector,
    Proc,
    call,
    controller_args,
    free_ports,
    open_client,
    sim_robot_args,
    unique_rig,
    wait_alive,
)

ARMS = ("jaco2", "panda", "gen3", "iiwa", "xarm7")
STRATEGIES = ("fla", "fha", "fva", "mpva")


@cache
def arm(name: str) -> Arm:
    """Each arm is built once for the module."""
    return load_robot(name)


def short_line() -> ProtocolConfig:
    """The shipped straight line (relative to the home point), one assist and one resist cycle
    of 4 s: about 9 s of simulated trial."""
    data = load_protocol("straight_line").model_dump(exclude_unset=True)
    data.update(cycles=["assist", "resist"], period=4.0, settle=1.0)
    return ProtocolConfig.model_validate(data)


@cache
def trial(robot: str, strategy: str) -> TrialResult:
    """One trial per arm and strategy, shared by the tests."""
    subject = load_subjects(SUBJECTS_FILE).get("V02")
    config = strategy_config(strategy)
    return run_trial(short_line(), config, subject, ft_noise_std=0.1, robot=arm(robot))


def test_every_arm_ships_with_a_description(capsys: pytest.CaptureFixture[str]) -> None:
    """`phri robots --check` builds every shipped arm and prints its home point."""
    assert set(ARMS) <= set(shipped_robots())
    assert main(["robots", "--check"]) == 0
    out = capsys.readouterr().out
    assert "panda  7 joints  robosuite:panda (installed)  home point (0.5, 0.0, 0.35)" in out
    assert "jaco2  7 joints  the project's own model" in out and "cannot load" not in out
    assert main(["robots", "gen3"]) == 0
    assert "joints: 7 (Actuator1, Actuator2" in capsys.readouterr().out


@pytest.mark.parametrize("name", ARMS)
def test_fk_equals_mujoco_on_random_configurations(name: str) -> None:
    """Pinocchio's model of the arm and MuJoCo's plant agree on the grasp point and the sensor
    frame, position and orientation."""
    robot = arm(name)
    kin = robot.kinematics()
    plant = robot.plant()
    model, data = plant.model, plant.data
    rng = np.random.default_rng(17)
    for _ in range(20):
        q = rng.uniform(kin.q_lower, kin.q_upper)
        data.qpos[plant._qadr] = q
        mujoco.mj_kinematics(model, data)
        for site in ("ee", "ft_site"):
            p, R = kin.frame_pose(q, site)
            assert np.allclose(p, data.site(site).xpos, atol=1e-9), (name, site, q)
            assert np.allclose(R, data.site(site).xmat.reshape(3, 3), atol=1e-6), (name, site)
    assert kin.nq == plant.dof == 7
    assert np.allclose(kin.q_lower, plant.q_lower) and np.allclose(kin.q_upper, plant.q_upper)


@pytest.mark.parametrize("name", ARMS)
def test_home_pose_holds_the_handle_down_at_the_home_point(name: str) -> None:
    """At rest at home, the servos hold the arm still and the grasp point sits at the point the
    protocols are placed at (within 1 mm), the handle pointing down."""
    robot = arm(name)
    plant = robot.plant()
    kin = robot.kinematics()
    for _ in range(100):
        plant.step(0.01)
    q = plant.read().q
    assert np.max(np.abs(q - kin.q_home)) < 2e-3
    p, R = kin.fk(q)
    assert np.linalg.norm(p - np.array(robot.home_point())) < 1e-3
    assert R[:, 2] @ np.array([0.0, 0.0, -1.0]) > 0.99


@pytest.mark.parametrize("name", ARMS)
def test_straight_line_per_strategy_keeps_the_papers_orderings(name: str) -> None:
    """A full straight-line trial per strategy at 100 Hz: every one runs to its end without a
    stop, FHA tracks better than FLA and takes more force, MPVA's solves keep to its budget."""
    results = {s: trial(name, s) for s in STRATEGIES}
    metrics = {s: trial_metrics(r.frame) for s, r in results.items()}
    for s, r in results.items():
        assert r.robot == name
        assert {"assist", "resist"} <= set(r.frame["phase"]), (name, s)
        assert r.frame["t"].iloc[-1] >= short_line().duration  # plus the transit to the start
        assert np.allclose(np.diff(r.frame["t"]), 0.01)
        assert r.stats.failures == 0, (name, s)
    assert metrics["fha"]["rmse"] < metrics["fla"]["rmse"], metrics
    assert metrics["fha"]["force"] > metrics["fla"]["force"], metrics
    mpva = results["mpva"]
    budget = strategy_config("mpva").mpva.max_solve_time
    solves = int((mpva.frame["t_comp"] > 0).sum())
    assert solves > 500
    # Wall-clock solve times on a shared machine: the typical solve keeps well within the
    # budget (≈ 1 ms of 8 ms measured alone). The late share depends on what else runs on the
    # cores (0 alone, up to 5 % with three other jobs on two cores): bench/robots.py reports it.
    median = float(mpva.frame.loc[mpva.frame["t_comp"] > 0, "t_comp"].median())
    assert median < 0.5 * budget, (median, budget)
    # The trial follows the line: the arm moved along y by most of the line's 0.4 m.
    p_y = mpva.frame["p_y"].to_numpy()
    home_y = arm(name).home_point()[1]
    assert np.ptp(p_y) > 0.3 and abs(np.median(p_y) - home_y) < 0.1


def test_the_arms_agree_on_the_metrics() -> None:
    """The same subject on the same line gives close metrics on every arm: the admittance sets
    them, the arm's joint speed limits and servo dynamics only shade them (measured: within
    12 % for the compliant FLA, 2 % for the others)."""
    for strategy in STRATEGIES:
        rmse = [trial_metrics(trial(a, strategy).frame)["rmse"] for a in ARMS]
        assert max(rmse) - min(rmse) < 0.2 * min(rmse), (strategy, rmse)


def test_an_unreachable_path_is_refused() -> None:
    """A path out of the arm's reach is refused before the trial, naming the first point that
    misses and by how much; one out of the workspace names the distance outside it."""
    panda = arm("panda")
    subject = load_subjects(SUBJECTS_FILE).get("V02")
    # Down to z = 0.01 m: the 41 points are 8.5 mm apart, the first below the workspace's
    # floor (z >= 0.05 m) is point 36.
    low = short_line().model_dump(exclude_unset=True)
    low["path"] = {"kind": "line", "start": [0.0, 0.0, 0.0], "end": [0.0, 0.0, -0.34]}
    with pytest.raises(
        ConfigError, match=r"point 36 \(0\.5, 0\.0, 0\.044\) m lies 0\.006 m outside the workspace"
    ):
        run_trial(ProtocolConfig.model_validate(low), strategy_config("fla"), subject, robot=panda)
    far = short_line().model_dump(exclude_unset=True)
    far["path"] = {"kind": "line", "start": [0.0, 0.0, 0.0], "end": [0.3, 0.0, 0.3]}
    protocol = ProtocolConfig.model_validate(far)
    with pytest.raises(ReachError, match="out of reach by"):
        run_trial(protocol, strategy_config("fla"), subject, robot=panda)
    # With a wider workspace the same path reaches the workspace test and fails on reach.
    placement = panda.placement()
    wide = type(placement)(
        placement.robot, placement.home_point, Workspace(max_radius=3.0), placement.kinematics
    )
    with pytest.raises(ReachError) as err:
        wide.place(protocol)
    message = str(err.value)
    assert "on panda: path point" in message and "out of reach by" in message
    by = float(message.split("out of reach by ")[1].split(" m")[0])
    first = int(message.split("path point ")[1].split(" ")[0])
    # The line ends 0.86 m from the Panda's shoulder with the handle pointing down: the flange
    # would have to be 0.95 m away, beyond its ≈ 0.855 m reach.
    assert 0 < first < 41 and 0 < by < 0.5
    assert "path point 0 (0.5, 0.0, 0.35) m" not in message  # the home point is reached
    # The first half of the way to the first unreachable point is reached.
    reachable = protocol.model_dump(exclude_unset=True)
    reachable["path"]["end"] = [0.3 * first / 80, 0.0, 0.3 * first / 80]
    check_path(panda.kinematics(), wide.place(ProtocolConfig.model_validate(reachable)), "panda")


def test_a_path_near_a_joint_limit_is_refused() -> None:
    """The Gen3's home pose keeps every joint 0.6 rad from its limits: with every joint held
    0.7 rad inside them the line is out of reach from its first point, naming the joint held at
    its bound; 0.5 rad inside them it is followed to its end."""
    gen3 = arm("gen3")
    kin = gen3.kinematics()
    placed = gen3.placement().place(short_line())
    with pytest.raises(
        ReachError,
        match=r"path point 0 \(0\.5, -0\.2, 0\.3\) m is out of reach by 0\.\d+ m with every "
        r"joint 0\.7 rad inside its limits \(joint \d held at its bound\)",
    ):
        check_path(kin, placed, "gen3", joint_margin=0.7)
    assert len(check_path(kin, placed, "gen3", joint_margin=0.5)) == 41


def test_origin_home_protocols_refuse_a_workspace_of_their_own() -> None:
    data = short_line().model_dump(exclude_unset=True)
    data["workspace"] = {"min_radius": 0.1}
    with pytest.raises(ValueError, match="takes the robot's workspace"):
        ProtocolConfig.model_validate(data)


def test_jaco2_places_straight_line_where_it_always_was() -> None:
    """On the default arm, the shipped line lands exactly on its former base-frame points."""
    placed = arm("jaco2").placement().place(load_protocol("straight_line"))
    assert placed.origin == "base"
    assert placed.path.start == (0.45, -0.2, 0.25) and placed.path.end == (0.45, 0.2, 0.25)
    assert placed.workspace == Workspace()


# --------------------------------------------------------------------------------------------
# A lab's own URDF
# --------------------------------------------------------------------------------------------

URDF_AXES = ("0 0 1", "0 1 0", "0 0 1", "0 1 0", "0 0 1", "0 1 0", "0 0 1")
URDF_OFFSETS = ("0 0 0.2", "0 0 0.1", "0 0 0.2", "0 0 0.2", "0 0 0.2", "0 0 0.2", "0 0 0.1")


def lab_urdf() -> str:
    """A 7-joint arm as a vendor's ROS description gives it: links with inertia and a visual,
    revolute joints with limits, the last one continuous, a fixed 'tool0' flange link."""
    inertia = '<inertia ixx="0.005" iyy="0.005" izz="0.002" ixy="0" ixz="0" iyz="0"/>'
    links = [
        f'<link name="base_link"><inertial><origin xyz="0 0 0.05"/><mass value="2"/>{inertia}'
        "</inertial></link>"
    ]
    joints = []
    parent = "base_link"
    for i, (axis, offset) in enumerate(zip(URDF_AXES, URDF_OFFSETS, strict=True)):
        name = f"link{i + 1}"
        links.append(
            f'<link name="{name}"><inertial><origin xyz="0 0 0.05"/><mass value="1"/>{inertia}'
            '</inertial><visual><geometry><cylinder radius="0.04" length="0.1"/></geometry>'
            "</visual></link>"
        )
        last = i == len(URDF_AXES) - 1
        kind = "continuous" if last else "revolute"
        limit = (
            '<limit effort="20" velocity="1.0"/>'
            if last
            else '<limit lower="-2.8" upper="2.8" effort="50" velocity="0.8"/>'
        )
        joints.append(
            f'<joint name="lab_j{i + 1}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{name}"/><origin xyz="{offset}" rpy="0 0 0"/><axis xyz="{axis}"/>'
            f"{limit}</joint>"
        )
        parent = name
    links.append('<link name="tool0"/>')
    joints.append(
        f'<joint name="flange" type="fixed"><parent link="{parent}"/><child link="tool0"/>'
        '<origin xyz="0 0 0.05" rpy="0 0 0"/></joint>'
    )
    return '<robot name="labarm">' + "".join(links + joints) + "</robot>"


@pytest.fixture(scope="module")
def lab_arm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The lab's URDF and a description naming it, as a lab would write them."""
    folder = tmp_path_factory.mktemp("labarm")
    (folder / "labarm.urdf").write_text(lab_urdf(), encoding="utf-8")
    description = folder / "labarm.yaml"
    description.write_text(
        "name: labarm\n"
        "description: the lab's own 7-joint arm, from its URDF\n"
        "model: {source: file, file: labarm.urdf}\n"
        "flange: tool0\n"
        "home: [0.0, 0.6, 0.0, 1.2, 0.0, 1.3, 0.0]\n"
        "workspace: {center: [0.0, 0.0, 0.3], min_radius: 0.1, max_radius: 1.0, min_z: 0.05}\n",
        encoding="utf-8",
    )
    return description


def test_a_labs_urdf_works_the_same_way(lab_arm: Path) -> None:
    """The URDF gets the sensor, handle and servos; FK agrees with MuJoCo; its speed limits
    are read from the URDF; a straight-line trial runs on it at its home point."""
    robot = load_robot(str(lab_arm))
    kin = robot.kinematics()
    plant = robot.plant()
    assert robot.name == "labarm" and kin.nq == 7
    assert kin.joint_names == [f"lab_j{i}" for i in range(1, 8)]
    assert np.allclose(kin.v_max, [0.8] * 6 + [1.0])
    assert kin.q_upper[6] == pytest.approx(6.28319)  # the continuous joint: ±2π
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.uniform(kin.q_lower, kin.q_upper)
        plant.data.qpos[plant._qadr] = q
        mujoco.mj_kinematics(plant.model, plant.data)
        p, R = kin.fk(q)
        assert np.allclose(p, plant.data.site("ee").xpos, atol=1e-9)
        assert np.allclose(R, plant.data.site("ee").xmat.reshape(3, 3), atol=1e-9)
    subject = load_subjects(SUBJECTS_FILE).get("V02")
    result = run_trial(short_line(), strategy_config("fha"), subject, robot=robot)
    assert result.robot == "labarm" and {"assist", "resist"} <= set(result.frame["phase"])
    assert np.ptp(result.frame["p_y"]) > 0.3


def test_without_robosuite_the_error_says_how_to_install_it(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The robosuite arms need its installed model files; without the package the error says
    how to install it or how to give a model file, and `phri robots` still lists every arm."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "robosuite" else real(name)
    )
    with pytest.raises(RobotError, match=r"pip install --no-deps robosuite.*model: \{source: file"):
        load_robot("panda")
    assert load_robot("jaco2").name == "jaco2"  # the project's own model needs nothing
    assert main(["robots"]) == 0
    listing = capsys.readouterr().out
    assert "robosuite:panda (NOT installed)" in listing and "jaco2" in listing


def test_bad_descriptions_get_clear_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nmodel: {source: file, file: nothere.urdf}\nflange: t\nhome: [0]\n")
    with pytest.raises(RobotError, match=r"field 'model.file': no such file"):
        load_robot(str(bad))
    bad.write_text("name: x\nmodel: {source: robosuite, name: panda}\nhome: [0]\n")
    with pytest.raises(ConfigError, match="flange is required"):
        load_robot(str(bad))
    bad.write_text(
        "name: x\nmodel: {source: robosuite, name: panda}\nflange: hand\nhome: [0, 0, 0, 0, 0, "
        "0, 0]\n"
    )
    with pytest.raises(RobotError, match=r"no flange body 'hand'; bodies: .*right_hand"):
        load_robot(str(bad))
    bad.write_text("name: j\nmodel: {source: project, name: jaco2}\nsensor: {mass: 1}\nhome: [0]\n")
    with pytest.raises(ConfigError, match=r"sensor: the project's own model has these built in"):
        load_robot(str(bad))
    with pytest.raises(RobotError, match=r"not a file, nor a shipped robot \(gen3, iiwa, jaco2"):
        load_robot("ur5")


# --------------------------------------------------------------------------------------------
# Recorded trials of several arms: `phri analyze` groups by robot
# --------------------------------------------------------------------------------------------


def record_trial(folder: Path, run: int, strategy: str, robot: str, seed: int) -> None:
    """A synthetic recorded trial of sub-01 on `robot`, as the console writes it."""
    md = trial_metadata("sub-01", "ses-01", run, strategy, "straight_line", robot=robot)
    path = folder / f"sub-01_ses-01_task-straight_line_acq-{strategy}_run-{run:02d}.mcap"
    recorder = TrialRecorder(path, md, [])
    stiffness = 40.0 if strategy == "fla" else None
    t0 = 1_765_000_000_000_000_000 + run * 10**10
    phase = None
    for frame in synthetic_frames(700, t0_ns=t0, period=2.0, stiffness=stiffness, seed=seed):
        if frame.phase != phase:
            phase = frame.phase
            recorder.mark_phase(phase, t=frame.t, log_time_ns=frame.t_ns, cycle=frame.cycle)
        recorder.write_frame(frame)
    recorder.close(outcome="complete")


def test_analyze_groups_trials_by_robot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Trials of the Jaco-2 and of the Panda: one report per robot, never averaged together,
    and Table II with a robot column."""
    data = tmp_path / "data"
    data.mkdir()
    record_trial(data, 1, "fla", "jaco2", seed=1)
    record_trial(data, 2, "mpva", "jaco2", seed=2)
    record_trial(data, 3, "fla", "panda", seed=3)
    record_trial(data, 4, "mpva", "panda", seed=4)
    with pytest.raises(AnalysisError, match=r"several robots \(jaco2, panda\)"):
        analyze(data, tmp_path / "mixed")
    out = tmp_path / "report"
    results, table = analyze_by_robot(data, out)
    assert set(results) == {"jaco2", "panda"}
    assert set(table.index) == {(r, s) for r in ("jaco2", "panda") for s in ("fla", "mpva")}
    for robot, runs in (("jaco2", {1, 2}), ("panda", {3, 4})):
        per_trial = results[robot].report.per_trial
        assert set(per_trial["run"]) == runs
        assert (out / robot / "table2.csv").is_file()
        assert set(pd.read_csv(out / robot / "sources.csv")["robot"]) == {robot}
        fla = per_trial[per_trial["strategy"] == "fla"]
        assert table.loc[(robot, "fla"), "rmse"] == pytest.approx(float(fla["rmse"].iloc[0]))
    assert table.loc[("jaco2", "fla"), "rmse"] != table.loc[("panda", "fla"), "rmse"]
    by_robot = pd.read_csv(out / "table2_by_robot.csv")
    assert list(by_robot.columns[:2]) == ["robot", "strategy"]
    assert main(["analyze", str(data), "--out", str(tmp_path / "cli")]) == 0
    text = capsys.readouterr().out
    assert "===== panda =====" in text and "Table II by robot" in text


def test_the_console_draws_a_home_relative_path_at_the_controllers_home_point(
    tmp_path: Path,
) -> None:
    """The dashboard's scene (a real viser server) draws the shipped line nowhere until the
    controller's status gives a home point, then along y through that point; a base-frame
    protocol is drawn where it is."""
    import viser

    from server.protocol_library import ProtocolLibrary
    from server.scene_paths import ScenePaths
    from server.trial_state import ManagerSnapshot
    from ui.dashboard import Dashboard

    (port,) = free_ports(1)
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        library = ProtocolLibrary(tmp_path)
        dashboard = Dashboard(
            server, lambda action, client: None, pnf_presets={}, protocols=library.names()
        )
        home: list[tuple[float, float, float] | None] = [None]
        scene = ScenePaths(dashboard, library, lambda p: None, lambda: home[0])
        dashboard.study.protocol.options = ("straight_line", "pnf_d2")
        dashboard.study.protocol.value = "straight_line"
        scene.update(ManagerSnapshot(), None, reviewing=False)
        assert not dashboard.scene._path.visible  # no home point yet: nothing drawn
        home[0] = (0.5, 0.0, 0.35)  # the Panda's, as its controller reports it
        scene.update(ManagerSnapshot(), None, reviewing=False)
        drawn = np.asarray(dashboard.scene._path.points).reshape(-1, 3)
        assert np.allclose(drawn[:, 0], 0.5) and np.allclose(drawn[:, 2], 0.35)
        assert drawn[:, 1].min() == pytest.approx(-0.2) and drawn[:, 1].max() == pytest.approx(0.2)
        dashboard.study.protocol.value = "pnf_d2"  # a path in the base frame: drawn as given
        scene.update(ManagerSnapshot(), None, reviewing=False)
        points = np.asarray(library.get("pnf_d2").config.path.points)
        drawn = np.asarray(dashboard.scene._path.points).reshape(-1, 3)
        assert np.allclose(drawn.min(axis=0), points.min(axis=0), atol=1e-6)
    finally:
        server.stop()


# --------------------------------------------------------------------------------------------
# Over Zenoh: `sim-robot --robot panda` and `controller --plant zenoh --robot ...`
# --------------------------------------------------------------------------------------------


def test_sim_robot_panda_and_controller_run_a_trial_over_zenoh(tmp_path: Path) -> None:
    """The simulated Panda served on the driver keys, a controller for the Panda driving it: the
    status names the robot and its home point, and a trial on the straight line runs."""
    (port,) = free_ports(1)
    keys = Keys(unique_rig("panda"))
    sim = Proc(sim_robot_args(keys.rig, port, "--robot", "panda"), tmp_path / "sim.log")
    ctl = Proc(
        controller_args(
            keys.rig,
            port,
            "--plant",
            "zenoh",
            "--robot",
            "panda",
            "--no-console-watchdog",
            "--strategy",
            "fha",
            "--cycles",
            "assist",
        ),
        tmp_path / "controller.log",
    )
    session = open_client(port)
    collector = Collector(session, keys)
    try:
        wait_alive(session, keys.controller_alive, ctl)
        deadline = time.monotonic() + 60
        while True:
            status = call(session, keys, "status").status
            assert status is not None
            if status.plant_ok:
                break
            assert time.monotonic() < deadline, ctl.output()
            time.sleep(0.1)
        if status.holding:  # a busy machine may have starved the driver at start
            assert call(session, keys, "release").ok
        assert status.robot == "panda" and status.home_point == (0.5, 0.0, 0.35)
        assert call(
            session, keys, "force_source", json.dumps({"kind": "subject", "subject": "V01"})
        ).ok
        # The console sends the shipped protocol as it is: the controller places it on the Panda.
        proto = load_protocol("straight_line").model_dump(mode="json")
        rep = call(session, keys, "load_protocol", json.dumps({"protocol": proto}))
        assert rep.ok, rep.error
        assert call(session, keys, "start").ok
        t0 = time.time_ns()
        time.sleep(4.0)
        frames = [f for f in collector.snapshot()[0] if f.t_ns >= t0]
        running = [f for f in frames if f.trial_state == "running"]
        assert len(running) > 250
        p = np.array([f.ee.p for f in running])
        p_r = np.array([f.poses.p_r for f in running])
        assert np.ptp(p_r[:, 1]) > 0.01 and np.ptp(p[:, 1]) > 0.01
        assert abs(float(np.median(p[:, 0])) - 0.5) < 0.05
        assert abs(float(np.median(p[:, 2])) - 0.35) < 0.05
        assert max(f.ee.error for f in running[-100:]) < 0.05
        # A path the Panda cannot follow is refused, naming the point.
        far = dict(proto, path={"kind": "line", "start": [0, 0, 0], "end": [0.6, 0, 0]})
        assert call(session, keys, "stop").ok
        rep = call(session, keys, "load_protocol", json.dumps({"protocol": far}))
        assert not rep.ok and "on panda: path point" in rep.error
    finally:
        collector.close()
        ctl.stop()
        sim.stop()
        session.close()
    assert "Traceback" not in ctl.output() + sim.output()


def test_a_controller_for_one_arm_refuses_a_driver_serving_another(tmp_path: Path) -> None:
    """`sim-robot --robot panda` names its arm in driver/info; a controller started for the
    Jaco-2 (the default) exits with an error naming both."""
    (port,) = free_ports(1)
    keys = Keys(unique_rig("mix"))
    sim = Proc(sim_robot_args(keys.rig, port, "--robot", "panda"), tmp_path / "sim.log")
    args = ["--plant", "zenoh", "--plant-wait", "20", "--no-console-watchdog"]
    ctl = Proc(controller_args(keys.rig, port, *args), tmp_path / "controller.log")
    try:
        code = ctl.popen.wait(timeout=120)
    finally:
        ctl.stop()
        sim.stop()
    out = ctl.output()
    assert code == 1, out
    assert "serves the robot 'panda', this controller was started for 'jaco2'" in out, out
    assert "Traceback" not in out
