"""The project's model of the Kinova Jaco-2 7-DoF spherical-wrist arm (j2s7s300).

One source of truth: :func:`jaco2_mjcf` writes the MJCF text from :class:`Jaco2Params`; Pinocchio
(:meth:`controller.kinematics.Kinematics.jaco2`) and MuJoCo (:class:`controller.mujoco_plant.
MujocoPlant`) both load that text, so kinematics and simulation cannot disagree.

Geometry. Kinova's published lengths (DH sheet of the 7-DoF spherical-wrist Jaco-2): D1 0.2755,
D2 0.2050, D3 0.2050, D4 0.2073, D5 0.1038, D6 0.1038, D7 0.1600, e2 0.0098 m. The joint frames
follow Kinova's own URDF (kinova-ros ``j2s7s300.xacro``, BSD), which the robosuite MJCF copies, so
that forward kinematics can be cross-checked against that file: D1 is split into 0.15675 m (base
to the joint-1 frame) + 0.11875 m (to the shoulder axis); the lateral offset e2 is split into
0.0016 m at the shoulder and 0.0114 m at the elbow (0.0114 − 0.0016 = e2); D5 = D6 = 0.10375 m
(the DH sheet rounds them to 0.1038). Joint axes are each body's local z.

Frames (bodies and sites, all names are stable API):

- ``base`` (fixed, on the world origin, z up), ``link_1`` … ``link_7`` (joints ``joint_1`` …
  ``joint_7``);
- ``handle``: a body welded to the flange (the end of link 7), oriented as robosuite's
  ``right_hand`` (z out of the flange). The wrist F/T sensor site ``ft_site`` is its origin: the
  sensor sits between the flange and the handle and measures the wrench the handle exerts on it;
- ``ee``: site D7 = 0.16 m along the handle's z, the tool centre where the human grasps. Its axes
  are those of ``ft_site`` (the sensor frame is aligned with the end-effector frame).

Masses and inertias of links 1–6 are Kinova's URDF values; link 7 carries its actuator ring and
the F/T sensor (0.6 kg), the handle is 0.35 kg centred at the grasp point; with the 0.47 kg base
the arm weighs ≈ 5.5 kg. Geoms are capsules for display only (no contacts). Joint damping and
rotor armature (reflected rotor inertia of the geared actuators) keep MuJoCo stable at 1 ms.

Actuation (MuJoCo only; Pinocchio ignores actuators): per joint an ``intvelocity`` actuator
``servo_pos_<i>`` whose activation integrates the velocity command into a position reference
(stiffness ``kp``, activation clamped to the joint range) plus a ``velocity`` actuator
``servo_vel_<i>`` (gain ``kv``) taking the same command as a feed-forward: together a stiff joint
velocity servo like the Jaco-2's own joint controllers. Gravity is compensated per body
(``gravcomp``), as the real arm's controller does; the F/T sensor still feels the handle's weight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TWO_PI_LIMIT = 6.28319  # Kinova's limit for its continuous joints [rad]

JOINT_NAMES: tuple[str, ...] = tuple(f"joint_{i}" for i in range(1, 8))
EE_FRAME = "ee"
FT_SITE = "ft_site"
HANDLE_BODY = "handle"

# Home pose [rad]: tool centre at ≈ (0.45, 0.00, 0.25) m in front of the base, handle pointing
# down (ee x forward, z down), elbow bent ≈ 90° (joint 4 at 1.55 rad), every joint ≥ 0.8 rad from
# its limits along y ∈ [-0.2, 0.2] m at that x, z. Found by damped least-squares IK from the
# home pose used by others, [3.192, 3.680, 0.0, 1.170, 0.050, 3.760, 3.142] (design-notes §3),
# whose tool centre sits low, at (0.40, -0.02, 0.11) m.
Q_HOME: np.ndarray = np.array([3.1836, 3.5687, -0.0293, 1.5486, 0.0135, 4.2633, 3.1511])
Q_HOME.setflags(write=False)

_S = math.sqrt(0.5)


@dataclass(frozen=True)
class LinkInertia:
    """Mass [kg], centre of mass [m] and principal inertia [kg m^2] (in the frame given by quat)."""

    mass: float
    com: tuple[float, float, float]
    diag: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Jaco2Params:
    """Parameters of the Jaco-2 j2s7s300 model. Lengths in m, angles in rad, SI throughout."""

    d1: float = 0.2755  # base to shoulder (joint-2 axis) along joint 1
    d1_base: float = 0.15675  # base to the joint-1 frame (part of d1, as in Kinova's URDF)
    d2: float = 0.2050  # shoulder to joint 3
    d3: float = 0.2050  # joint 3 to elbow (joint-4 axis)
    d4: float = 0.2073  # elbow to joint 5
    d5: float = 0.10375  # joint 5 to wrist centre (DH sheet: 0.1038)
    d6: float = 0.10375  # wrist centre to flange (DH sheet: 0.1038)
    d7: float = 0.1600  # flange to tool centre (the handle's grasp point, "ee")
    e2: float = 0.0098  # lateral offset between upper arm and forearm
    e2_shoulder: float = 0.0016  # part of the lateral offset at the shoulder (Kinova's URDF)
    q_lower: tuple[float, ...] = (
        -TWO_PI_LIMIT,
        0.820305,
        -TWO_PI_LIMIT,
        0.523599,
        -TWO_PI_LIMIT,
        1.13446,
        -TWO_PI_LIMIT,
    )
    q_upper: tuple[float, ...] = (
        TWO_PI_LIMIT,
        5.46288,
        TWO_PI_LIMIT,
        5.75959,
        TWO_PI_LIMIT,
        5.14872,
        TWO_PI_LIMIT,
    )
    # Kinova's maximum joint speeds: 36 deg/s for the KA-75+ actuators (joints 1-4), 48 deg/s for
    # the KA-58 actuators (joints 5-7) [rad/s].
    v_max: tuple[float, ...] = tuple([math.radians(36.0)] * 4 + [math.radians(48.0)] * 3)
    links: tuple[LinkInertia, ...] = field(
        default_factory=lambda: (
            LinkInertia(0.7477, (0.0, -0.002, -0.0605), (0.00152032, 0.00152032, 0.00059816)),
            LinkInertia(
                0.8447, (0.0, -0.103563, 0.0), (0.00247074, 0.00247074, 0.000380115), (_S, _S, 0, 0)
            ),
            LinkInertia(0.8447, (0.0, 0.0, -0.102245), (0.00247074, 0.00247074, 0.000380115)),
            LinkInertia(
                0.6763, (0.0, 0.081, -0.0086), (0.00142022, 0.00142022, 0.000304335), (_S, _S, 0, 0)
            ),
            LinkInertia(0.463, (0.0, 0.00288489, -0.0541933), (0.000432132, 0.000432132, 9.26e-05)),
            LinkInertia(
                0.463,
                (0.0, 0.0497209, -0.00285628),
                (0.000432132, 0.000432132, 9.26e-05),
                (_S, _S, 0, 0),
            ),
            # Actuator ring + F/T sensor body: a 0.6 kg cylinder r 0.035 m, 0.05 m long, centred
            # 0.025 m behind the flange (link 7's z points back into the wrist).
            LinkInertia(0.6, (0.0, 0.0, 0.025), (0.000309, 0.000309, 0.000368)),
        )
    )
    base_mass: float = 0.46784
    # Handle: 0.35 kg grip centred at the tool centre (a cylinder r 0.02 m, 0.12 m long along z).
    handle_mass: float = 0.35
    handle_diag: tuple[float, float, float] = (0.000455, 0.000455, 0.00007)
    # Reflected rotor inertia [kg m^2] and viscous joint damping [N m s/rad], big / small joints.
    armature: tuple[float, ...] = (0.15, 0.15, 0.15, 0.15, 0.05, 0.05, 0.05)
    damping: tuple[float, ...] = (0.5, 0.5, 0.5, 0.5, 0.2, 0.2, 0.2)
    # Joint velocity servo: position-loop stiffness [N m/rad] and velocity gain [N m s/rad].
    kp: tuple[float, ...] = (3000.0, 3000.0, 3000.0, 3000.0, 1000.0, 1000.0, 1000.0)
    kv: tuple[float, ...] = (80.0, 80.0, 80.0, 80.0, 20.0, 20.0, 20.0)
    # Time constant of MuJoCo's joint-limit constraint [s]: stiffer than MuJoCo's 0.02 s default
    # so a joint driven into its limit at full speed overshoots < 1 mrad (needs ≥ 2 timesteps).
    limit_timeconst: float = 0.004
    timestep: float = 0.001  # MuJoCo physics step [s]

    @property
    def q_home(self) -> np.ndarray:
        """Home pose [rad], shape (7,)."""
        return Q_HOME.copy()

    @property
    def total_mass(self) -> float:
        """Mass of base, links and handle [kg]."""
        return self.base_mass + sum(link.mass for link in self.links) + self.handle_mass


def _fmt(values: tuple[float, ...] | list[float] | np.ndarray) -> str:
    return " ".join(repr(float(v)) for v in values)


def jaco2_mjcf(params: Jaco2Params | None = None) -> str:
    """The MJCF text of the Jaco-2 j2s7s300 arm with handle, F/T sensor site and joint servos."""
    p = params or Jaco2Params()
    # Joint-frame placements (pos in the parent body frame, quat w x y z), Kinova's URDF layout.
    placements: list[tuple[tuple[float, float, float], tuple[float, float, float, float]]] = [
        ((0.0, 0.0, p.d1_base), (0.0, 0.0, 1.0, 0.0)),
        ((0.0, p.e2_shoulder, -(p.d1 - p.d1_base)), (0.0, 0.0, -_S, _S)),
        ((0.0, -p.d2, 0.0), (_S, -_S, 0.0, 0.0)),
        ((0.0, 0.0, -p.d3), (0.0, 0.0, _S, _S)),
        ((0.0, p.d4, -(p.e2 + p.e2_shoulder)), (0.0, 0.0, -_S, _S)),
        ((0.0, 0.0, -p.d5), (0.0, 0.0, _S, _S)),
        ((0.0, p.d6, 0.0), (0.0, 0.0, -_S, _S)),
    ]
    radii = (0.045, 0.04, 0.04, 0.035, 0.03, 0.03, 0.035)
    lines: list[str] = []
    indent = "    "
    depth = 3
    for i in range(7):
        pos, quat = placements[i]
        link = p.links[i]
        ind = indent * depth
        lines.append(
            f'{ind}<body name="link_{i + 1}" pos="{_fmt(pos)}" quat="{_fmt(quat)}" gravcomp="1">'
        )
        lines.append(
            f'{ind}{indent}<inertial pos="{_fmt(link.com)}" quat="{_fmt(link.quat)}" '
            f'mass="{link.mass!r}" diaginertia="{_fmt(link.diag)}"/>'
        )
        lines.append(
            f'{ind}{indent}<joint name="{JOINT_NAMES[i]}" axis="0 0 1" '
            f'range="{p.q_lower[i]!r} {p.q_upper[i]!r}" armature="{p.armature[i]!r}" '
            f'damping="{p.damping[i]!r}" solreflimit="{p.limit_timeconst!r} 1"/>'
        )
        if i < 6:
            nxt = placements[i + 1][0]
            lines.append(
                f'{ind}{indent}<geom type="capsule" fromto="0 0 0 {_fmt(nxt)}" '
                f'size="{radii[i]!r}" rgba="0.1 0.1 0.1 1"/>'
            )
        else:
            lines.append(
                f'{ind}{indent}<geom type="cylinder" fromto="0 0 0 0 0 0.05" '
                f'size="{radii[i]!r}" rgba="0.6 0.6 0.6 1"/>'
            )
        depth += 1
    ind = indent * depth
    # Handle: rotated like robosuite's right_hand (z out of the flange).
    lines += [
        f'{ind}<body name="{HANDLE_BODY}" pos="0 0 0" quat="0 1 0 0" gravcomp="1">',
        f'{ind}{indent}<inertial pos="0 0 {p.d7!r}" mass="{p.handle_mass!r}" '
        f'diaginertia="{_fmt(p.handle_diag)}"/>',
        f'{ind}{indent}<site name="{FT_SITE}" pos="0 0 0" size="0.01" rgba="1 0.5 0 1"/>',
        f'{ind}{indent}<site name="{EE_FRAME}" pos="0 0 {p.d7!r}" size="0.012" rgba="1 0 0 1"/>',
        f'{ind}{indent}<geom type="cylinder" fromto="0 0 0 0 0 0.02" size="0.04" '
        f'rgba="0.8 0.5 0.1 1"/>',
        # The grip's stem from the sensor's face to the grip (display only, like every geom).
        f'{ind}{indent}<geom type="cylinder" fromto="0 0 0.02 0 0 {p.d7 - 0.06!r}" '
        f'size="0.012" rgba="0.6 0.6 0.6 1"/>',
        f'{ind}{indent}<geom type="capsule" fromto="0 0 {p.d7 - 0.06!r} 0 0 {p.d7 + 0.06!r}" '
        f'size="0.02" rgba="0.9 0.9 0.9 1"/>',
        f"{ind}</body>",
    ]
    for _ in range(7):
        depth -= 1
        lines.append(f"{indent * depth}</body>")
    chain = "\n".join(lines)

    actuators = []
    for i, name in enumerate(JOINT_NAMES):
        actuators.append(
            f'    <intvelocity name="servo_pos_{i + 1}" joint="{name}" kp="{p.kp[i]!r}" '
            f'actrange="{p.q_lower[i]!r} {p.q_upper[i]!r}"/>'
        )
    for i, name in enumerate(JOINT_NAMES):
        actuators.append(
            f'    <velocity name="servo_vel_{i + 1}" joint="{name}" kv="{p.kv[i]!r}"/>'
        )
    acts = "\n".join(actuators)

    return f"""<mujoco model="jaco2_j2s7s300">
  <!-- Generated by controller/robot.py:jaco2_mjcf from Jaco2Params; do not edit by hand. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{p.timestep!r}" integrator="implicitfast" gravity="0 0 -9.81"/>
  <default>
    <geom contype="0" conaffinity="0" group="1"/>
  </default>
  <worldbody>
    <light name="top" pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="2 2 0.01" rgba="0.8 0.8 0.8 1" group="0"/>
    <body name="base" pos="0 0 0">
      <inertial pos="0 0 0.1255" mass="{p.base_mass!r}" diaginertia="0.000951 0.000951 0.000374"/>
      <geom type="cylinder" fromto="0 0 0 0 0 {p.d1_base!r}" size="0.045" rgba="0.1 0.1 0.1 1"/>
{chain}
    </body>
  </worldbody>
  <actuator>
{acts}
  </actuator>
  <sensor>
    <force name="ft_force" site="{FT_SITE}"/>
    <torque name="ft_torque" site="{FT_SITE}"/>
  </sensor>
</mujoco>
"""


def write_jaco2_mjcf(path: str | Path, params: Jaco2Params | None = None) -> Path:
    """Write :func:`jaco2_mjcf` to ``path`` (e.g. for a MuJoCo viewer); returns the path."""
    out = Path(path)
    out.write_text(jaco2_mjcf(params), encoding="utf-8")
    return out
