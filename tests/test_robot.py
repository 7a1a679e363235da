"""The Jaco-2 model and the Pinocchio kinematics: FK, Jacobian, other arms, errors."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from controller.kinematics import Kinematics, KinematicsError
from controller.robot import Jaco2Params, jaco2_mjcf, write_jaco2_mjcf

Q_CHECK = np.array([0.0, np.pi, 0.0, np.pi, 0.0, np.pi, 0.0])
RIGHT_HAND_AT_Q_CHECK = np.array([0.0, -0.0098, 1.1003])  # robosuite's right_hand (design-notes §3)


def robosuite_jaco_mjcf() -> Path:
    """Path of robosuite's Jaco MJCF, found without importing robosuite (its deps are absent)."""
    spec = importlib.util.find_spec("robosuite")
    if spec is None or spec.origin is None:
        pytest.skip("robosuite is not installed (pip install --no-deps robosuite)")
    path = Path(spec.origin).parent / "models" / "assets" / "robots" / "jaco" / "robot.xml"
    if not path.is_file():
        pytest.skip(f"robosuite is installed but has no Jaco MJCF at {path}")
    return path


def random_configs(k: Kinematics, n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(k.q_lower, k.q_upper, size=(n, k.nq))


def test_model_parameters_and_limits(kin: Kinematics) -> None:
    p = Jaco2Params()
    assert kin.nq == 7
    assert 5.2 < p.total_mass < 5.8
    np.testing.assert_allclose(kin.q_lower, p.q_lower)
    np.testing.assert_allclose(kin.q_upper, p.q_upper)
    np.testing.assert_allclose(kin.q_lower[[0, 2, 4, 6]], -6.28319)
    np.testing.assert_allclose(kin.v_max, np.radians([36, 36, 36, 36, 48, 48, 48]))
    assert kin.within_limits(kin.q_home)
    # Kinova's lengths: the arm stretched straight up reaches D1+...+D6 to the flange.
    flange, _ = kin.frame_pose(Q_CHECK, "ft_site")
    reach = p.d1 + p.d2 + p.d3 + p.d4 + p.d5 + p.d6
    np.testing.assert_allclose(flange, [0.0, -p.e2, reach], atol=1e-12)


def test_ee_is_d7_beyond_the_flange(kin: Kinematics) -> None:
    d7 = Jaco2Params().d7
    for q in random_configs(kin, 20, seed=1):
        p_ee, R_ee = kin.fk(q)
        p_ft, R_ft = kin.frame_pose(q, "ft_site")
        np.testing.assert_allclose(R_ee, R_ft, atol=1e-12)  # sensor frame aligned with ee frame
        np.testing.assert_allclose(p_ee, p_ft + d7 * R_ft[:, 2], atol=1e-12)


def test_home_pose_in_front_with_tool_down(kin: Kinematics) -> None:
    p, R = kin.fk(kin.q_home)
    np.testing.assert_allclose(p, [0.45, 0.0, 0.25], atol=1e-3)
    np.testing.assert_allclose(R, np.diag([1.0, -1.0, -1.0]), atol=1e-3)


def test_jacobian_matches_finite_differences(kin: Kinematics) -> None:
    h = 1e-6
    for q in random_configs(kin, 30, seed=2):
        J = kin.jacobian(q)
        assert J.shape == (6, 7)
        J_fd = np.zeros((6, 7))
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            p1, R1 = kin.fk(q + dq)
            p0, R0 = kin.fk(q - dq)
            J_fd[:3, i] = (p1 - p0) / (2 * h)
            J_fd[3:, i] = pin.log3(R1 @ R0.T) / (2 * h)  # world-frame angular velocity
        np.testing.assert_allclose(J, J_fd, atol=1e-6)


def test_cached_results_follow_q(kin: Kinematics) -> None:
    q1, q2 = random_configs(kin, 2, seed=3)
    p1, _ = kin.fk(q1)
    J1 = kin.jacobian(q1)
    p2, _ = kin.fk(q2)
    assert not np.allclose(p1, p2)
    np.testing.assert_array_equal(kin.fk(q1)[0], p1)
    np.testing.assert_array_equal(kin.jacobian(q1), J1)
    p, R, J = kin.fk_jacobian(q2)
    np.testing.assert_array_equal(p, p2)
    assert not np.allclose(J, J1)


def test_fk_matches_robosuite_reference_mjcf(kin: Kinematics) -> None:
    """Our flange/handle frame equals robosuite's right_hand, to 1e-9 m, over 300 configurations.

    Both follow Kinova's URDF joint frames, so agreement is to rounding (measured ≈ 1e-14 m);
    the end effector "ee" is robosuite's right_hand translated by D7 along its z axis.
    """
    ref = Kinematics.from_mjcf(str(robosuite_jaco_mjcf()), "right_hand")
    np.testing.assert_allclose(ref.q_lower, kin.q_lower, atol=1e-5)
    np.testing.assert_allclose(ref.q_upper, kin.q_upper, atol=1e-5)
    d7 = Jaco2Params().d7
    for q in random_configs(kin, 300, seed=4):
        p_ref, R_ref = ref.fk(q)
        p_handle, R_handle = kin.frame_pose(q, "handle")
        np.testing.assert_allclose(p_handle, p_ref, atol=1e-9)
        np.testing.assert_allclose(R_handle, R_ref, atol=1e-9)
        p_ee, R_ee = kin.fk(q)
        np.testing.assert_allclose(p_ee, p_ref + d7 * R_ref[:, 2], atol=1e-9)
        np.testing.assert_allclose(R_ee, R_ref, atol=1e-9)


def test_robosuite_mjcf_loads_with_its_right_hand_frame() -> None:
    path = robosuite_jaco_mjcf()
    for source in (str(path), path.read_text(encoding="utf-8")):
        ref = Kinematics.from_mjcf(source, "right_hand")
        assert ref.nq == 7
        assert ref.joint_names[0] == "j2s7s300_joint_1"
        p, _ = ref.fk(Q_CHECK)
        np.testing.assert_allclose(p, RIGHT_HAND_AT_Q_CHECK, atol=1e-9)
        assert ref.jacobian(Q_CHECK).shape == (6, 7)
        assert ref.within_limits(ref.q_home)


def test_unknown_frame_lists_available_frames(kin: Kinematics) -> None:
    with pytest.raises(KinematicsError, match=r"unknown frame 'tool0'.*link_7.*ft_site.*ee"):
        kin.frame_pose(kin.q_home, "tool0")
    with pytest.raises(KinematicsError, match=r"unknown frame 'gripper'.*right_hand"):
        Kinematics.from_mjcf(str(robosuite_jaco_mjcf()), "gripper")


def test_bad_inputs_are_named(kin: Kinematics, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"q: expected shape \(7,\)"):
        kin.fk(np.zeros(6))
    with pytest.raises(ValueError, match="NaN"):
        kin.jacobian(np.full(7, np.nan))
    with pytest.raises(KinematicsError, match="not found"):
        Kinematics.from_mjcf(str(tmp_path / "missing.xml"), "ee")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link", encoding="utf-8")
    with pytest.raises(KinematicsError, match="bad.urdf"):
        Kinematics.from_urdf(str(bad), "ee")


URDF = """<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"/>
  <link name="l1"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01"
    ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l2"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01"
    ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="tool"/>
  <joint name="j1" type="continuous"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="10" velocity="1.5"/></joint>
  <joint name="j3" type="fixed"><parent link="l2"/><child link="tool"/>
    <origin xyz="0.2 0 0"/></joint>
</robot>
"""


def test_urdf_arm_loads_with_continuous_joint_bounded(tmp_path: Path) -> None:
    path = tmp_path / "two_link.urdf"
    path.write_text(URDF, encoding="utf-8")
    k = Kinematics.from_urdf(str(path), "tool")
    assert k.nq == 2
    np.testing.assert_allclose(k.q_lower, [-6.28319, -2.0])
    np.testing.assert_allclose(k.q_upper, [6.28319, 2.0])
    np.testing.assert_allclose(k.v_max[1], 1.5)
    q = np.array([np.pi / 2, -np.pi / 2])
    p, _ = k.fk(q)
    np.testing.assert_allclose(p, [0.2, 0.3, 0.1], atol=1e-12)
    J = k.jacobian(q)
    # Planar arm: v = ω1 × p + ω2 × (p - p_j2), about z.
    np.testing.assert_allclose(J[:3, 0], [-0.3, 0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(J[:3, 1], [0.0, 0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(J[5], [1.0, 1.0], atol=1e-12)


def test_one_source_of_truth_for_pinocchio_and_mujoco(kin: Kinematics, tmp_path: Path) -> None:
    path = write_jaco2_mjcf(tmp_path / "jaco2.xml")
    assert path.read_text(encoding="utf-8") == jaco2_mjcf()
    from_file = Kinematics.from_mjcf(str(path), "ee")
    model = mujoco.MjModel.from_xml_string(jaco2_mjcf())
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "ee")
    np.testing.assert_allclose(model.jnt_range, np.c_[kin.q_lower, kin.q_upper])
    np.testing.assert_allclose(model.dof_armature, kin.model.armature)
    for q in random_configs(kin, 100, seed=5):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        p, R = kin.fk(q)
        np.testing.assert_allclose(data.site_xpos[site], p, atol=1e-10)
        np.testing.assert_allclose(data.site_xmat[site].reshape(3, 3), R, atol=1e-10)
        np.testing.assert_allclose(from_file.fk(q)[0], p, atol=1e-12)
    # Same masses too: Pinocchio merges the welded handle into link 7.
    pin_mass = sum(kin.model.inertias[i].mass for i in range(1, kin.model.njoints))
    np.testing.assert_allclose(pin_mass, model.body_subtreemass[1] - Jaco2Params().base_mass)
