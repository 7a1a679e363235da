"""The MuJoCo plant: velocity tracking, joint limits, long-run stability, F/T sign, noise, bias."""

from __future__ import annotations

import numpy as np
import pytest

from controller.kinematics import Kinematics
from controller.mujoco_plant import MujocoPlant, MujocoPlantError
from controller.plant import Plant
from controller.robot import Jaco2Params

DT = 0.01  # the controller's loop period [s]
G = 9.81


def settle(plant: MujocoPlant, seconds: float) -> None:
    plant.command(np.zeros(plant.dof))
    for _ in range(int(round(seconds / DT))):
        plant.step(DT)


def test_is_a_plant_at_rest_after_reset(kin: Kinematics) -> None:
    plant = MujocoPlant()
    assert isinstance(plant, Plant)
    assert plant.dof == 7
    r = plant.reset(kin.q_home)
    assert (r.t, r.seq) == (0.0, 0)
    np.testing.assert_array_equal(r.q, kin.q_home)
    np.testing.assert_array_equal(r.dq, np.zeros(7))
    assert r.wrench.shape == (6,)
    settle(plant, 1.0)
    r = plant.read()
    assert r.seq == 100
    assert r.t == pytest.approx(1.0)
    # Gravity is on and compensated: the arm holds its pose.
    np.testing.assert_allclose(r.q, kin.q_home, atol=1e-6)


def test_mujoco_and_pinocchio_agree_on_ee_pose(kin: Kinematics) -> None:
    plant = MujocoPlant()
    rng = np.random.default_rng(0)
    margin = 0.05
    for _ in range(20):
        plant.reset(rng.uniform(kin.q_lower + margin, kin.q_upper - margin))
        p_mj, R_mj = plant.ee_pose()
        p, R = kin.fk(plant.read().q)
        np.testing.assert_allclose(p_mj, p, atol=1e-10)
        np.testing.assert_allclose(R_mj, R, atol=1e-10)


def test_tracks_a_velocity_command(kin: Kinematics) -> None:
    plant = MujocoPlant()
    plant.reset(kin.q_home)
    dq = np.array([0.3, -0.2, 0.25, 0.2, -0.4, 0.3, 0.5])
    plant.command(dq)
    for _ in range(100):
        plant.step(DT)
    r = plant.read()
    np.testing.assert_allclose(r.dq, dq, atol=1e-3)
    # q advances by dq * t, up to the servo's start-up transient (a few mrad).
    np.testing.assert_allclose(r.q, kin.q_home + dq * 1.0, atol=3e-3)
    # Then stops and holds when commanded zero.
    settle(plant, 0.5)
    q_stop = plant.read().q
    settle(plant, 1.0)
    np.testing.assert_allclose(plant.read().q, q_stop, atol=1e-6)
    np.testing.assert_allclose(plant.read().dq, 0.0, atol=1e-5)


def test_command_is_clipped_to_joint_speed_limits(kin: Kinematics) -> None:
    plant = MujocoPlant()
    plant.reset(kin.q_home)
    plant.command(np.array([5.0, 0, 0, 0, 0, 0, -5.0]))
    for _ in range(50):
        plant.step(DT)
    dq = plant.read().dq
    assert dq[0] == pytest.approx(kin.v_max[0], abs=1e-3)
    assert dq[6] == pytest.approx(-kin.v_max[6], abs=1e-3)


def test_joint_limits_respected_when_commanded_past_them(kin: Kinematics) -> None:
    plant = MujocoPlant()
    q0 = kin.q_home.copy()
    q0[1] = kin.q_lower[1] + 0.1  # joint 2 near its lower limit
    q0[5] = kin.q_upper[5] - 0.1  # joint 6 near its upper limit
    plant.reset(q0)
    cmd = np.zeros(7)
    cmd[1] = -0.6
    cmd[5] = 0.8
    plant.command(cmd)
    worst = 0.0
    for _ in range(200):
        plant.step(DT)
        q = plant.read().q
        worst = max(worst, float(np.max(kin.q_lower - q)), float(np.max(q - kin.q_upper)))
    q = plant.read().q
    assert worst < 1e-3  # rad beyond a limit, at any sample
    assert q[1] == pytest.approx(kin.q_lower[1], abs=2e-3)
    assert q[5] == pytest.approx(kin.q_upper[5], abs=2e-3)
    # Commanding away from the limit moves the joint at once.
    plant.command(-cmd)
    for _ in range(10):
        plant.step(DT)
    assert plant.read().q[1] > kin.q_lower[1] + 0.04


def test_long_run_is_stable_without_drift(kin: Kinematics) -> None:
    """10 simulated minutes of random small velocity commands and human forces."""
    plant = MujocoPlant(ft_noise_std=0.2, seed=3)
    plant.reset(kin.q_home)
    rng = np.random.default_rng(7)
    worst_lag = 0.0
    for tick in range(60_000):
        if tick % 50 == 0:
            # Steer back toward home so the run explores around it rather than the limits.
            q = plant.read().q
            plant.command(np.clip(0.1 * rng.standard_normal(7) + 0.2 * (kin.q_home - q), -0.3, 0.3))
            plant.apply_human_force(rng.normal(0.0, 5.0, 3))
        plant.step(DT)
        if tick % 100 == 0:
            worst_lag = max(worst_lag, float(np.max(np.abs(plant.q_ref - plant.read().q))))
    r = plant.read()
    assert r.t == pytest.approx(600.0)
    assert np.all(np.isfinite(r.q)) and np.all(np.isfinite(r.dq)) and np.all(np.isfinite(r.wrench))
    assert worst_lag < 0.02  # rad between commanded (integrated) and actual position
    assert kin.within_limits(r.q, tol=1e-3)
    plant.apply_human_force(np.zeros(3))
    settle(plant, 1.0)
    q_hold = plant.read().q
    settle(plant, 10.0)
    np.testing.assert_allclose(plant.read().q, q_hold, atol=1e-5)


def tared_reading(plant: MujocoPlant, force: np.ndarray, q0: np.ndarray) -> np.ndarray:
    plant.reset(q0)
    settle(plant, 0.3)
    tare = plant.read().wrench.copy()
    plant.apply_human_force(force)
    settle(plant, 1.0)
    return plant.read().wrench - tare


@pytest.mark.parametrize("pose", ["home", "tilted"])
def test_wrench_sign_and_magnitude(kin: Kinematics, pose: str) -> None:
    """A known force on the handle reads back, after a tare, as that force in the sensor frame."""
    q0 = kin.q_home.copy()
    if pose == "tilted":
        q0 += np.array([0.4, -0.2, 0.3, 0.3, 0.5, -0.4, 0.7])
    plant = MujocoPlant()
    f = np.array([6.0, -4.0, 9.0])
    w = tared_reading(plant, f, q0)
    _, R = plant.ft_pose()
    np.testing.assert_allclose(R @ w[:3], f, atol=0.05)  # N
    r = np.array([0.0, 0.0, Jaco2Params().d7])  # ee point in the sensor frame [m]
    np.testing.assert_allclose(w[3:], np.cross(r, R.T @ f), atol=0.01)  # N m about the sensor
    # Pushing the other way flips the reading (compared in the base frame: the servo yields a
    # little under the force, which turns the sensor by a few mrad).
    w_neg = tared_reading(plant, -f, q0)
    _, R_neg = plant.ft_pose()
    np.testing.assert_allclose(R_neg @ w_neg[:3], -f, atol=0.05)


def test_untared_reading_contains_the_handle_weight(kin: Kinematics) -> None:
    plant = MujocoPlant()
    plant.reset(kin.q_home)
    settle(plant, 0.3)
    w = plant.read().wrench
    _, R = plant.ft_pose()
    weight = np.array([0.0, 0.0, -Jaco2Params().handle_mass * G])
    np.testing.assert_allclose(R @ w[:3], weight, atol=1e-3)


def test_noise_and_bias_statistics(kin: Kinematics) -> None:
    bias = np.array([1.5, -2.0, 2.5, 0.1, -0.2, 0.05])
    std = np.array([0.5, 0.5, 0.8, 0.02, 0.02, 0.03])
    plant = MujocoPlant(ft_noise_std=std, ft_bias=bias, seed=11)
    plant.reset(kin.q_home)
    n = 4000
    err = np.empty((n, 6))
    for i in range(n):
        plant.step(DT)
        err[i] = plant.read().wrench - plant.true_wrench()
    standard_error = std / np.sqrt(n)
    assert np.all(np.abs(err.mean(axis=0) - bias) < 4 * standard_error), err.mean(axis=0)
    np.testing.assert_allclose(err.std(axis=0), std, rtol=0.06)
    # One sample per loop step: read() repeats it until the next step.
    assert np.array_equal(plant.read().wrench, plant.read().wrench)
    # Seeded: the same seed gives the same samples, another seed others.
    a, b, c = (MujocoPlant(ft_noise_std=0.5, seed=s) for s in (1, 1, 2))
    for p in (a, b, c):
        p.reset(kin.q_home)
        p.step(DT)
    assert np.array_equal(a.read().wrench, b.read().wrench)
    assert not np.allclose(a.read().wrench, c.read().wrench)


def test_bad_input_gets_clear_errors(kin: Kinematics) -> None:
    plant = MujocoPlant()
    with pytest.raises(MujocoPlantError, match=r"dq: expected shape \(7,\)"):
        plant.command(np.zeros(6))
    with pytest.raises(MujocoPlantError, match="NaN"):
        plant.command(np.full(7, np.nan))
    with pytest.raises(MujocoPlantError, match="whole number of physics steps"):
        plant.step(0.0105)
    with pytest.raises(MujocoPlantError, match=r"outside the joint limits: joint_2"):
        plant.reset(np.zeros(7))
    with pytest.raises(MujocoPlantError, match="force must be 3"):
        plant.apply_human_force(np.zeros(2))
    with pytest.raises(MujocoPlantError, match="ft_bias"):
        MujocoPlant(ft_bias=np.zeros(3))
    with pytest.raises(MujocoPlantError, match="ft_noise_std"):
        MujocoPlant(ft_noise_std=-1.0)
    bare = "<mujoco><worldbody><body><joint/><geom size='0.1'/></body></worldbody></mujoco>"
    with pytest.raises(MujocoPlantError, match="no actuator named 'servo_pos_1'"):
        MujocoPlant(bare)
    # The plant stays usable after refused calls.
    plant.step(DT)
    assert plant.read().seq == 1
