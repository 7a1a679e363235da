"""Any arm: a robot description (data/robot_description.py) made into a MuJoCo plant and a
Pinocchio model that agree.

``load_robot(NAME|FILE)`` reads a shipped description (controller/robots/<name>.yaml) or a file
and builds the :class:`Arm`. The project's Jaco-2 keeps its own generated model
(controller/robot.py). Any other model, MJCF or URDF, goes through ``mujoco.MjSpec``: its
actuators are replaced by the project's joint velocity servos (``servo_pos_<i>``: integrated
velocity, ``servo_vel_<i>``: velocity feed-forward), the F/T sensor body ``ft_sensor`` and the
``handle`` body (sites ``ft_site`` and ``ee``, sensors ``ft_force``/``ft_torque``) are attached
at the flange, gravity is compensated per body and contacts are off, as on the Jaco-2 model.
The compiled spec is written back as MJCF text (mesh paths made absolute) and Pinocchio loads
that text, so kinematics and simulation read one model. Body and joint names stay the model's.
"""

from __future__ import annotations

import importlib.util
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from data.config import ConfigError, Workspace, load_model, resolve_shipped, shipped_files
from data.robot_description import RobotDescription, ServoGains
from data.timeseries import N_JOINTS
from data.wire.geometry import RobotGeometry

from .kinematics import CONTINUOUS_LIMIT, Kinematics
from .mujoco_plant import MujocoPlant
from .reach import Placement
from .robot import EE_FRAME, FT_SITE, HANDLE_BODY, Jaco2Params, jaco2_mjcf
from .robot_geometry import robot_geometry

ROBOTS_DIR = Path(__file__).resolve().parent / "robots"
DEFAULT_ROBOT = "jaco2"
SENSOR_BODY = "ft_sensor"
LIMIT_TIMECONST = 0.004  # s, MuJoCo's joint-limit time constant (as on the Jaco-2 model)
ROBOSUITE_HINT = (
    "install it with `pip install --no-deps robosuite` (only its model files are used), or "
    "give the arm's own MJCF or URDF in a robot description (model: {source: file, file: ...})"
)


class RobotError(ConfigError):
    """A robot description or model that cannot be used; the message names what is wrong."""


def shipped_robots() -> dict[str, Path]:
    """The robot descriptions that ship with the controller, by name (file stem)."""
    return shipped_files(ROBOTS_DIR)


def resolve_robot(name_or_path: str | Path) -> Path:
    """A shipped description by name, or a path to a description file."""
    return resolve_shipped(name_or_path, ROBOTS_DIR, "robot", RobotError)


def load_description(name_or_path: str | Path) -> tuple[RobotDescription, Path]:
    """The validated description and the file it came from."""
    path = resolve_robot(name_or_path)
    return load_model(RobotDescription, path), path


def robosuite_model(name: str) -> Path:
    """robosuite's MJCF of arm `name`, found without importing robosuite (its own
    dependencies need not be installed)."""
    spec = importlib.util.find_spec("robosuite")
    if spec is None or not spec.submodule_search_locations:
        raise RobotError(
            f"robot model robosuite:{name} needs the robosuite package: " + ROBOSUITE_HINT
        )
    root = Path(next(iter(spec.submodule_search_locations)))
    path = root / "models" / "assets" / "robots" / name / "robot.xml"
    if not path.is_file():
        available = sorted(p.parent.name for p in root.glob("models/assets/robots/*/robot.xml"))
        raise RobotError(
            f"robosuite has no robot model {name!r} (at {path}); available: {', '.join(available)}"
        )
    return path


def model_path(desc: RobotDescription, origin: Path) -> Path:
    """The model file a (non-project) description names."""
    if desc.model.source == "robosuite":
        return robosuite_model(desc.model.name)
    path = Path(desc.model.file)
    if not path.is_absolute():
        path = origin.parent / path
    if not path.is_file():
        raise RobotError(f"{origin}: field 'model.file': no such file {path}")
    return path


def model_origin(desc: RobotDescription, origin: Path) -> str:
    """Where the arm's model comes from, in words (for `phri robots`)."""
    if desc.model.source == "project":
        return "the project's own model (controller/robot.py)"
    if desc.model.source == "robosuite":
        spec = importlib.util.find_spec("robosuite")
        where = "installed" if spec is not None else "NOT installed"
        return f"robosuite:{desc.model.name} ({where})"
    return str(Path(origin.parent / desc.model.file))


# --------------------------------------------------------------------------------------------
# Building the model
# --------------------------------------------------------------------------------------------


def _per_joint(value: float | list[float], n: int, what: str) -> list[float]:
    if isinstance(value, list):
        if len(value) != n:
            raise RobotError(f"servo.{what}: {len(value)} values for {n} joints")
        return [float(v) for v in value]
    return [float(value)] * n


def _override(values: list[float], n: int, what: str) -> list[float] | None:
    if not values:
        return None
    if len(values) != n:
        raise RobotError(f"joints.{what}: {len(values)} values for {n} joints")
    return [float(v) for v in values]


def build_spec(desc: RobotDescription, path: Path) -> mujoco.MjSpec:
    """The arm of `path` (MJCF or URDF) with the project's sensor, handle and servos."""
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # mujoco raises ValueError with the parser's message
        raise RobotError(f"cannot load the robot model {path}: {exc}") from exc
    spec.meshdir = str((path.parent / spec.meshdir).resolve()) if spec.meshdir else str(path.parent)
    spec.texturedir = str((path.parent / spec.texturedir).resolve())
    spec.compiler.degree = False  # everything below is in radians
    spec.compiler.fusestatic = False  # keep the flange, sensor and handle bodies (URDF fuses them)
    spec.option.timestep = Jaco2Params().timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    # Names the project adds must be free (xArm7's MJCF has an "ee" site of its own).
    for site in list(spec.sites):
        if site.name in (EE_FRAME, FT_SITE):
            spec.delete(site)
    for actuator in list(spec.actuators):
        spec.delete(actuator)
    for sensor in list(spec.sensors):
        spec.delete(sensor)
    for key in list(spec.keys):
        spec.delete(key)

    joints = [j for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_HINGE]
    if len(joints) != len(spec.joints) or not joints:
        raise RobotError(f"{path}: the model must have hinge joints only (a fixed-base arm)")
    n = len(joints)
    if n != N_JOINTS:
        raise RobotError(
            f"{path}: the arm has {n} joints; the time series, trial files and wire frames "
            f"carry {N_JOINTS} (data/timeseries.py), so only {N_JOINTS}-joint arms are supported"
        )
    servo: ServoGains = desc.servo
    kp = _per_joint(servo.kp, n, "kp")
    kv = _per_joint(servo.kv, n, "kv")
    armature = _per_joint(servo.armature, n, "armature")
    damping = _per_joint(servo.damping, n, "damping")
    lower = _override(desc.joints.lower, n, "lower")
    upper = _override(desc.joints.upper, n, "upper")
    for i, joint in enumerate(joints):
        lo, hi = (float(joint.range[0]), float(joint.range[1]))
        if joint.limited == mujoco.mjtLimited.mjLIMITED_FALSE or hi <= lo:
            lo, hi = -CONTINUOUS_LIMIT, CONTINUOUS_LIMIT
        if lower is not None:
            lo = lower[i]
        if upper is not None:
            hi = upper[i]
        if hi <= lo:
            raise RobotError(f"joint {joint.name}: lower limit {lo} not below upper {hi}")
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.range = [lo, hi]
        joint.armature = max(float(joint.armature), armature[i])
        # MuJoCo keeps the damping as a polynomial in the speed: its first term is the linear one.
        coeffs = np.atleast_1d(np.array(joint.damping, dtype=float))
        coeffs[0] = max(float(coeffs[0]), damping[i])
        joint.damping = coeffs if np.ndim(joint.damping) else float(coeffs[0])
        joint.frictionloss = 0.0
        joint.solref_limit = [LIMIT_TIMECONST, 1.0]

    flange = spec.body(desc.flange)
    if flange is None:
        bodies = ", ".join(b.name for b in spec.bodies if b.name and b.name != "world")
        raise RobotError(f"{path}: no flange body {desc.flange!r}; bodies: {bodies}")
    for body in spec.bodies:
        if body.name != "world":
            body.gravcomp = 1.0
    _attach_sensor_and_handle(desc, flange)

    for i, joint in enumerate(joints):
        act = _joint_actuator(spec, f"servo_pos_{i + 1}", joint)
        act.set_to_intvelocity(kp=kp[i])
        act.actlimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.actrange = list(joint.range)
    for i, joint in enumerate(joints):
        _joint_actuator(spec, f"servo_vel_{i + 1}", joint).set_to_velocity(kv=kv[i])
    force = spec.add_sensor()
    force.name = "ft_force"
    force.type = mujoco.mjtSensor.mjSENS_FORCE
    force.objtype = mujoco.mjtObj.mjOBJ_SITE
    force.objname = FT_SITE
    torque = spec.add_sensor()
    torque.name = "ft_torque"
    torque.type = mujoco.mjtSensor.mjSENS_TORQUE
    torque.objtype = mujoco.mjtObj.mjOBJ_SITE
    torque.objname = FT_SITE
    return spec


def _joint_actuator(spec: mujoco.MjSpec, name: str, joint: mujoco.MjsJoint) -> mujoco.MjsActuator:
    """A new actuator of `spec` named `name`, transmitting to `joint`."""
    act = spec.add_actuator()
    act.name = name
    act.target = joint.name
    act.trntype = mujoco.mjtTrn.mjTRN_JOINT
    return act


def _attach_sensor_and_handle(desc: RobotDescription, flange: mujoco.MjsBody) -> None:
    """The F/T sensor body (flange side) and the handle (measuring side) at the flange."""
    s, h = desc.sensor, desc.handle
    sensor = flange.add_body()
    sensor.name = SENSOR_BODY
    sensor.pos = list(s.offset)
    sensor.quat = list(s.quat)
    sensor.gravcomp = 1.0
    # A 0.035 m radius disc behind the measuring origin: 0.03 m thick.
    r, length = 0.035, 0.03
    mass = max(s.mass, 1e-3)
    sensor.mass = mass
    sensor.ipos = [0.0, 0.0, -length / 2]
    sensor.inertia = [
        mass * (3 * r * r + length * length) / 12,
        mass * (3 * r * r + length * length) / 12,
        mass * r * r / 2,
    ]
    sensor.explicitinertial = True
    disc = sensor.add_geom()
    disc.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    disc.fromto = [0.0, 0.0, -length, 0.0, 0.0, 0.0]
    disc.size = [r, 0.0, 0.0]
    disc.rgba = [0.6, 0.6, 0.6, 1.0]
    _visual_only(disc)

    handle = sensor.add_body()
    handle.name = HANDLE_BODY
    handle.gravcomp = 1.0
    hmass = max(h.mass, 1e-3)
    handle.mass = hmass
    handle.ipos = list(h.offset)
    # A 0.02 m radius grip, 0.12 m long, along the handle's z.
    handle.inertia = [
        hmass * (3 * 0.02**2 + 0.12**2) / 12,
        hmass * (3 * 0.02**2 + 0.12**2) / 12,
        hmass * 0.02**2 / 2,
    ]
    handle.explicitinertial = True
    ft = handle.add_site()
    ft.name = FT_SITE
    ft.size = [0.01, 0.0, 0.0]
    ft.rgba = [1.0, 0.5, 0.0, 1.0]
    ee = handle.add_site()
    ee.name = EE_FRAME
    ee.pos = list(h.offset)
    ee.size = [0.012, 0.0, 0.0]
    ee.rgba = [1.0, 0.0, 0.0, 1.0]
    grip = handle.add_geom()
    grip.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    axis = np.asarray(h.offset, dtype=float)
    length_h = float(np.linalg.norm(axis))
    unit = axis / length_h if length_h > 0 else np.array([0.0, 0.0, 1.0])
    a = axis - 0.06 * unit
    b = axis + 0.06 * unit
    grip.fromto = [*a.tolist(), *b.tolist()]
    grip.size = [0.02, 0.0, 0.0]
    grip.rgba = [0.9, 0.9, 0.9, 1.0]
    _visual_only(grip)
    if float(np.linalg.norm(a)) > 0.0:  # a stem from the sensor to the grip (drawn only)
        stem = handle.add_geom()
        stem.type = mujoco.mjtGeom.mjGEOM_CAPSULE
        stem.fromto = [0.0, 0.0, 0.0, *a.tolist()]
        stem.size = [0.008, 0.0, 0.0]
        stem.rgba = [0.5, 0.5, 0.5, 1.0]
        _visual_only(stem)


def _visual_only(geom: mujoco.MjsGeom) -> None:
    """A geom drawn with the arm's visual geoms and colliding with nothing (as the project's
    Jaco-2 and robosuite's visual geoms): the sensor and the handle show in the 3D view."""
    geom.contype = 0
    geom.conaffinity = 0


# --------------------------------------------------------------------------------------------
# The arm
# --------------------------------------------------------------------------------------------


@dataclass
class Arm:
    """A robot ready to simulate and control: its description, MuJoCo model and MJCF text.

    ``mjcf`` is the text both MuJoCo and Pinocchio read (for the Jaco-2: controller/robot.py's);
    ``source`` says where the model came from.
    """

    description: RobotDescription
    mjcf: str
    source: str
    model: mujoco.MjModel | None = None  # None: the Jaco-2, whose plant builds its own
    model_file: Path | None = None  # the MJCF or URDF the model was built from

    @property
    def name(self) -> str:
        """The robot's name (as `--robot` gives it)."""
        return self.description.name

    @property
    def is_default(self) -> bool:
        """Whether this is the project's own Jaco-2 model."""
        return self.description.model.source == "project"

    def kinematics(self) -> Kinematics:
        """A Pinocchio model of the arm, end effector at the handle's grasp point, with the
        description's home pose and speed limits."""
        d = self.description
        if self.is_default:
            kin = Kinematics.jaco2()
            v_max = d.joints.velocity or None
        else:
            kin = Kinematics.from_mjcf(self.mjcf, EE_FRAME)
            assert self.model is not None
            _place_sites(kin, self.model)
            v_max = d.joints.velocity or self._urdf_velocities(kin.joint_names)
        if v_max is not None and len(v_max) != kin.nq:
            raise RobotError(f"robot {d.name}: joints.velocity: {len(v_max)} values for {kin.nq}")
        if len(d.home) != kin.nq:
            raise RobotError(f"robot {d.name}: home has {len(d.home)} joints, the model {kin.nq}")
        home = np.array(d.home, dtype=float)
        if not kin.within_limits(home):
            raise RobotError(f"robot {d.name}: home {d.home} is outside the joint limits")
        kin.q_home = home
        if v_max is not None:
            kin.v_max = np.array(v_max, dtype=float)
        return kin

    def _urdf_velocities(self, joints: list[str]) -> list[float] | None:
        """A URDF's joint speed limits [rad/s] (MuJoCo's MJCF, which Pinocchio reads, has
        none); None unless every joint gives one."""
        if self.model_file is None or self.model_file.suffix.lower() != ".urdf":
            return None
        try:
            root = ET.parse(self.model_file).getroot()
        except ET.ParseError as exc:
            raise RobotError(f"cannot parse URDF {self.model_file}: {exc}") from exc
        found: dict[str, float] = {}
        for joint in root.iter("joint"):
            limit = joint.find("limit")
            speed = limit.get("velocity") if limit is not None else None
            if speed is not None and float(speed) > 0:
                found[str(joint.get("name"))] = float(speed)
        if not all(name in found for name in joints):
            return None
        return [found[name] for name in joints]

    def plant(self, *, ft_noise_std: float = 0.0, seed: int = 0) -> MujocoPlant:
        """A MuJoCo plant of the arm at its home pose."""
        kin = self.kinematics()
        if self.is_default:
            # The Jaco-2's plant keeps its own speed limits unless the description gives some.
            v_max = kin.v_max if self.description.joints.velocity else None
            plant = MujocoPlant(ft_noise_std=ft_noise_std, seed=seed, v_max=v_max)
            if np.array_equal(kin.q_home, plant.read().q):
                return plant  # built at home: another reset would draw the F/T noise again
        else:
            assert self.model is not None
            plant = MujocoPlant(
                model=self.model, ft_noise_std=ft_noise_std, seed=seed, v_max=kin.v_max
            )
        plant.reset(kin.q_home)
        return plant

    def home_point(self) -> tuple[float, float, float]:
        """Where 'origin: home' protocols are placed [m, base frame]."""
        return self.placement().home_point

    def placement(self, kinematics: Kinematics | None = None) -> Placement:
        """What places and checks protocols on this arm (with `kinematics`, or its own)."""
        kin = kinematics or self.kinematics()
        if self.description.protocol_origin is not None:
            home = self.description.protocol_origin
        else:
            p, _ = kin.fk(kin.q_home)
            home = (float(p[0]), float(p[1]), float(p[2]))
        return Placement(self.name, home, self.workspace, kin)

    def geometry(self, kinematics: Kinematics) -> RobotGeometry:
        """The arm's visual geometry (links, meshes, the end effector's body) for the console's
        3D view and the trial files; GeometryError names what is missing."""
        model = self.model
        if model is None:
            model = mujoco.MjModel.from_xml_string(self.mjcf)
        return robot_geometry(model, kinematics.ee_frame, name=self.name)

    @property
    def workspace(self) -> Workspace:
        """The workspace the safety monitor and the protocols use on this arm."""
        return self.description.workspace


def _place_sites(kin: Kinematics, model: mujoco.MjModel) -> None:
    """Put Pinocchio's site frames where MuJoCo has them.

    Pinocchio 4.1's MJCF parser places a site relative to its body's parent joint and drops the
    placement of the jointless bodies in between (the flange, the sensor, the handle): each
    site frame becomes its body's frame composed with the site's own pose.
    """
    pm = kin.model
    for site in range(model.nsite):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, site)
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.site_bodyid[site]))
        if not name or not body or not pm.existFrame(name) or not pm.existFrame(body):
            continue
        w, x, y, z = (float(c) for c in model.site_quat[site])
        local = pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), model.site_pos[site].copy())
        frame = pm.frames[pm.getFrameId(name)]
        frame.placement = pm.frames[pm.getFrameId(body)].placement * local
        pm.frames[pm.getFrameId(name)] = frame
    kin.data = pm.createData()


def load_robot(name_or_path: str | Path = DEFAULT_ROBOT) -> Arm:
    """The arm a `--robot NAME|FILE` names; RobotError (a ConfigError) says what is wrong."""
    desc, origin = load_description(name_or_path)
    if desc.model.source == "project":
        if desc.model.name != "jaco2":
            raise RobotError(
                f"{origin}: the project's own model is 'jaco2', not {desc.model.name!r}"
            )
        return Arm(desc, jaco2_mjcf(), model_origin(desc, origin))
    path = model_path(desc, origin)
    spec = build_spec(desc, path)
    try:
        model = spec.compile()
    except Exception as exc:
        raise RobotError(f"robot {desc.name}: the model does not compile: {exc}") from exc
    if len(desc.home) != model.njnt:
        raise RobotError(
            f"{origin}: field 'home': {len(desc.home)} joints, the model has {model.njnt}"
        )
    return Arm(desc, spec.to_xml(), model_origin(desc, origin), model, path)


def robot_table() -> list[dict[str, str]]:
    """One row per shipped robot: name, joints (if it loads), where its model comes from."""
    rows = []
    for name, path in shipped_robots().items():
        desc = load_model(RobotDescription, path)
        rows.append(
            {
                "name": name,
                "joints": str(len(desc.home)),
                "model": model_origin(desc, path),
                "description": desc.description,
            }
        )
    return rows
