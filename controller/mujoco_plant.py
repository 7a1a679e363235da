"""The simulated arm: MuJoCo at 1 kHz, joint velocity servos, a wrist F/T sensor.

The model is :func:`controller.robot.jaco2_mjcf` unless another MJCF is given; that MJCF must
follow the same conventions: hinge joints each driven by an ``intvelocity`` actuator
``servo_pos_<i>`` and a ``velocity`` actuator ``servo_vel_<i>`` (i = 1..n, in joint order), a body
``handle``, sites ``ft_site`` (origin of a ``force`` sensor ``ft_force`` and a ``torque`` sensor
``ft_torque``, attached to the handle) and ``ee``.

Joint velocity command. Like the real Jaco-2's joint controllers, the command is tracked stiffly:
MuJoCo integrates it into a position reference (the ``intvelocity`` activation) held by a stiff
spring, and the same command drives a velocity feed-forward. Commands are clipped to the joint
speed limits ``v_max`` and, per loop period, so that the reference never leaves the joint range;
the joint ranges are also enforced by MuJoCo's limit constraints.

Wrench. MuJoCo's force/torque sensors give the wrench the handle exerts on the sensor (the
sensor's child is the handle), in the ``ft_site`` frame, about the site origin. The human's
wrench on the handle is its negative minus the handle's own load, ``w_h = -(s) - w_load``; at
rest the load is the handle's weight (0.35 kg on the default model) plus, when moving, its
inertia. :meth:`MujocoPlant.read` reports ``-(s)`` plus bias and noise, i.e. the human's wrench
plus the handle load, which a tare (subtract the reading taken with no human force, at the
working orientation) removes, as with a real wrist sensor. The torque is about the sensor origin
(the flange), not the grasp point: a force f at ee gives a torque ``r × f`` with r = (0, 0, D7)
in the sensor frame.
"""

from __future__ import annotations

import copy

import numpy as np

try:
    import mujoco
except ImportError as exc:  # pragma: no cover - mujoco is a declared dependency
    raise ImportError("controller.mujoco_plant needs the 'mujoco' package") from exc

from controller.plant import Plant, PlantReading
from controller.robot import EE_FRAME, FT_SITE, HANDLE_BODY, Jaco2Params, jaco2_mjcf
from controller.vectors import all_finite, clip


class MujocoPlantError(ValueError):
    """The MJCF does not follow the plant's conventions, or a call got bad input."""


class MujocoPlant(Plant):
    """MuJoCo simulation of a velocity-controlled arm with a wrist F/T sensor.

    xml: MJCF text or file path (default: the project's Jaco-2 model). ft_noise_std: standard
    deviation of the F/T noise [N, N m], a scalar or (6,) (force then torque); ft_bias: constant
    F/T bias (6,) [N, N m]; seed: seed of the noise generator; physics_dt: MuJoCo step [s];
    v_max: joint speed limits [rad/s] (default: the Jaco-2's, or unlimited for another model);
    model: an already compiled model following the same conventions (controller/arms.py), instead
    of the MJCF.
    """

    def __init__(
        self,
        xml: str | None = None,
        *,
        ft_noise_std: float | np.ndarray = 0.0,
        ft_bias: np.ndarray | None = None,
        seed: int = 0,
        physics_dt: float = 0.001,
        v_max: np.ndarray | None = None,
        model: mujoco.MjModel | None = None,
    ) -> None:
        if not (np.isfinite(physics_dt) and physics_dt > 0):
            raise MujocoPlantError(f"physics_dt must be > 0 s, got {physics_dt}")
        if model is not None and xml is not None:
            raise MujocoPlantError("give the MJCF or a compiled model, not both")
        default_model = xml is None and model is None
        if model is not None:
            self.model = copy.copy(model)  # the timestep is set below: keep the caller's intact
        else:
            text = jaco2_mjcf() if xml is None else xml
            try:
                if text.lstrip().startswith("<"):
                    self.model = mujoco.MjModel.from_xml_string(text)
                else:
                    self.model = mujoco.MjModel.from_xml_path(text)
            except Exception as exc:  # mujoco raises ValueError with the parser's message
                raise MujocoPlantError(f"cannot load MJCF: {exc}") from exc
        self.model.opt.timestep = physics_dt
        self.data = mujoco.MjData(self.model)
        self.physics_dt = float(physics_dt)

        m = self.model
        hinge = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        if len(hinge) != m.njnt or m.njnt == 0:
            raise MujocoPlantError("the MJCF must have hinge joints only (a fixed-base arm)")
        self.dof = int(m.njnt)
        self.joint_names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in hinge]
        self._qadr = np.array([m.jnt_qposadr[j] for j in hinge])
        self._dadr = np.array([m.jnt_dofadr[j] for j in hinge])

        def need(obj: mujoco.mjtObj, name: str) -> int:
            idx = mujoco.mj_name2id(m, obj, name)
            if idx < 0:
                kind = str(obj).split("mjOBJ_")[-1].lower()
                raise MujocoPlantError(f"the MJCF has no {kind} named {name!r}")
            return int(idx)

        self._pos_act = np.array(
            [need(mujoco.mjtObj.mjOBJ_ACTUATOR, f"servo_pos_{i + 1}") for i in range(self.dof)]
        )
        self._vel_act = np.array(
            [need(mujoco.mjtObj.mjOBJ_ACTUATOR, f"servo_vel_{i + 1}") for i in range(self.dof)]
        )
        self._act_adr = np.array([m.actuator_actadr[a] for a in self._pos_act])
        if np.any(self._act_adr < 0):
            raise MujocoPlantError("servo_pos_<i> actuators must be intvelocity (with activation)")
        # The per-period reads and writes go through these: a slice where the addresses run on
        # (every model this project builds), a view that costs no copy, else the index array.
        self._qpos_at = _contiguous(self._qadr)
        self._qvel_at = _contiguous(self._dadr)
        self._act_at = _contiguous(self._act_adr)
        self._pos_ctrl_at = _contiguous(self._pos_act)
        self._vel_ctrl_at = _contiguous(self._vel_act)
        self._handle = need(mujoco.mjtObj.mjOBJ_BODY, HANDLE_BODY)
        self._ee_site = need(mujoco.mjtObj.mjOBJ_SITE, EE_FRAME)
        self._ft_site = need(mujoco.mjtObj.mjOBJ_SITE, FT_SITE)
        f_id = need(mujoco.mjtObj.mjOBJ_SENSOR, "ft_force")
        t_id = need(mujoco.mjtObj.mjOBJ_SENSOR, "ft_torque")
        self._f_adr = int(m.sensor_adr[f_id])
        self._t_adr = int(m.sensor_adr[t_id])
        # Force then torque in one slice of the sensor data when they are adjacent.
        self._wrench_at: slice | None = (
            slice(self._f_adr, self._f_adr + 6) if self._t_adr == self._f_adr + 3 else None
        )

        self.q_lower = np.array([m.jnt_range[j, 0] for j in hinge])
        self.q_upper = np.array([m.jnt_range[j, 1] for j in hinge])
        if v_max is None:
            v_max = np.array(Jaco2Params().v_max) if default_model else np.full(self.dof, np.inf)
        self.v_max = np.asarray(v_max, dtype=float).reshape(self.dof).copy()

        noise = np.broadcast_to(np.asarray(ft_noise_std, dtype=float), (6,)).copy()
        if np.any(~np.isfinite(noise)) or np.any(noise < 0):
            raise MujocoPlantError(f"ft_noise_std must be finite and >= 0, got {ft_noise_std}")
        self.ft_noise_std = noise
        self._noisy = bool(np.any(noise > 0))
        bias = np.zeros(6) if ft_bias is None else np.asarray(ft_bias, dtype=float)
        if bias.shape != (6,) or not np.all(np.isfinite(bias)):
            raise MujocoPlantError(f"ft_bias must be 6 finite numbers, got {ft_bias}")
        self.ft_bias = bias.copy()
        self._rng = np.random.default_rng(seed)

        self._cmd = np.zeros(self.dof)
        self._f_human = np.zeros(3)
        self._seq = 0
        self._reading: PlantReading | None = None
        if default_model:
            q_start = Jaco2Params().q_home
        else:
            q_start = np.clip(np.zeros(self.dof), self.q_lower, self.q_upper)
            outside = (self.q_lower > 0) | (self.q_upper < 0)
            q_start[outside] = 0.5 * (self.q_lower[outside] + self.q_upper[outside])
        self.reset(q_start)

    # ------------------------------------------------------------------ Plant interface
    def reset(self, q0: np.ndarray) -> PlantReading:
        """Put the arm at rest at q0 [rad] (within the joint limits), time 0, no human force."""
        q0 = self._vector(q0, "q0")
        if np.any(q0 < self.q_lower) or np.any(q0 > self.q_upper):
            bad = [
                f"{self.joint_names[i]}={q0[i]:.4f} not in [{self.q_lower[i]:.4f}, "
                f"{self.q_upper[i]:.4f}]"
                for i in range(self.dof)
                if not self.q_lower[i] <= q0[i] <= self.q_upper[i]
            ]
            raise MujocoPlantError("q0 outside the joint limits: " + "; ".join(bad))
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = q0
        self.data.qvel[:] = 0.0
        self.data.act[self._act_adr] = q0
        self._cmd[:] = 0.0
        self._f_human[:] = 0.0
        self.data.ctrl[:] = 0.0
        self.data.xfrc_applied[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self._seq = 0
        self._sample()
        assert self._reading is not None
        return self._reading

    def read(self) -> PlantReading:
        """The sample taken at the end of the last step (or reset)."""
        assert self._reading is not None
        return self._reading

    def command(self, dq: np.ndarray) -> None:
        """Joint velocity command [rad/s], clipped to ±v_max, held until the next command."""
        self._cmd = clip(self._vector(dq, "dq"), -self.v_max, self.v_max)

    def step(self, dt: float) -> None:
        """Integrate dt [s] (a whole number of physics steps) and take a new sample."""
        n = int(round(dt / self.physics_dt))
        if n < 1 or abs(n * self.physics_dt - dt) > 1e-9:
            raise MujocoPlantError(
                f"dt={dt} s is not a whole number of physics steps of {self.physics_dt} s"
            )
        d = self.data
        ref = d.act[self._act_at]
        # Keep the integrated reference inside the joint range over this period.
        u = clip(self._cmd, (self.q_lower - ref) / dt, (self.q_upper - ref) / dt)
        d.ctrl[self._pos_ctrl_at] = u
        d.ctrl[self._vel_ctrl_at] = u
        self._apply_force()
        # The state has not moved since the last mj_forward (end of the previous step, or the
        # reset): its position and velocity stages stand, and a new command or force changes
        # only the later stages. So the first physics step is mj_step2 alone (MuJoCo's split
        # step), the same numbers as mj_step for one mj_forward less per loop period.
        mujoco.mj_step2(self.model, d)
        if n > 1:
            mujoco.mj_step(self.model, d, nstep=n - 1)
        # mj_step leaves derived quantities (poses, sensors) at the start of its last substep:
        # recompute them so that q, the pose and the wrench of a sample are of one instant.
        mujoco.mj_forward(self.model, d)
        if not all_finite(d.qpos, d.qvel):
            raise FloatingPointError("MuJoCo state is not finite (simulation diverged)")
        self._seq += 1
        self._sample()

    def apply_human_force(self, force: np.ndarray) -> None:
        """The human's force [N] on the handle at the ee point, base frame; held until changed
        (it acts from the next step on)."""
        f = np.array(force, dtype=float)  # a copy
        if f.shape != (3,) or not all_finite(f):
            raise MujocoPlantError(f"force must be 3 finite numbers [N], got {force}")
        self._f_human = f

    # ------------------------------------------------------------------ helpers
    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] (3,) and rotation (3, 3) of the ee site in the base frame."""
        d = self.data
        return d.site_xpos[self._ee_site].copy(), d.site_xmat[self._ee_site].reshape(3, 3).copy()

    def ft_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] and rotation of the F/T sensor frame (ft_site) in the base frame."""
        d = self.data
        return d.site_xpos[self._ft_site].copy(), d.site_xmat[self._ft_site].reshape(3, 3).copy()

    def true_wrench(self) -> np.ndarray:
        """Noise- and bias-free sensor wrench (6,) [N, N m] in the sensor frame, current state."""
        s: np.ndarray = self.data.sensordata
        if self._wrench_at is not None:
            return -s[self._wrench_at]
        return -np.concatenate([s[self._f_adr : self._f_adr + 3], s[self._t_adr : self._t_adr + 3]])

    @property
    def q_ref(self) -> np.ndarray:
        """The servo's integrated position reference [rad]."""
        q_ref: np.ndarray = self.data.act[self._act_adr].copy()
        return q_ref

    def _apply_force(self) -> None:
        d = self.data
        # xfrc_applied acts at the body's centre of mass: add the moment r × f of f about it.
        # The cross product is written out on floats: np.cross costs ≈ 10 µs on 3-vectors, and
        # these are the same IEEE operations it performs (the same bits).
        rx, ry, rz = (d.site_xpos[self._ee_site] - d.xipos[self._handle]).tolist()
        fx, fy, fz = self._f_human.tolist()
        d.xfrc_applied[self._handle] = (
            fx,
            fy,
            fz,
            ry * fz - rz * fy,
            rz * fx - rx * fz,
            rx * fy - ry * fx,
        )

    def _sample(self) -> None:
        d = self.data
        wrench = self.true_wrench() + self.ft_bias
        if self._noisy:
            wrench = wrench + self._rng.normal(0.0, 1.0, 6) * self.ft_noise_std
        self._reading = PlantReading(
            t=float(d.time),
            seq=self._seq,
            q=d.qpos[self._qpos_at].copy(),
            dq=d.qvel[self._qvel_at].copy(),
            wrench=wrench,
        )

    def _vector(self, x: np.ndarray, what: str) -> np.ndarray:
        arr = np.array(x, dtype=float)  # a copy
        if arr.shape != (self.dof,):
            raise MujocoPlantError(f"{what}: expected shape ({self.dof},), got {arr.shape}")
        if not all_finite(arr):
            raise MujocoPlantError(f"{what}: contains NaN or inf: {arr}")
        return arr


def _contiguous(indices: np.ndarray) -> slice | np.ndarray:
    """``indices`` as a slice when they run on by one, else as they are."""
    first = int(indices[0]) if len(indices) else 0
    if np.array_equal(indices, np.arange(first, first + len(indices))):
        return slice(first, first + len(indices))
    return indices
