"""Forward kinematics and Jacobians of a fixed-base arm, through Pinocchio.

Any arm given as MJCF or URDF with a named end-effector frame (a body, site, link or joint
frame) loads; :meth:`Kinematics.jaco2` loads the project's Jaco-2 model from
:func:`controller.robot.jaco2_mjcf`, the same text MuJoCo simulates.
"""

from __future__ import annotations

import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from typing import TypedDict, Unpack

import numpy as np
import pinocchio as pin

from controller.robot import Jaco2Params, jaco2_mjcf
from controller.vectors import all_finite

CONTINUOUS_LIMIT = 6.28319  # limits given to continuous (unbounded) joints [rad], as Kinova's


class KinematicsError(ValueError):
    """A model that cannot be used (unknown frame, unsupported joints, bad file)."""


def _is_xml_text(path_or_xml: str) -> bool:
    return path_or_xml.lstrip().startswith("<")


def _build_from_mjcf(path_or_xml: str) -> pin.Model:
    # Pinocchio's MJCF parser reads files only: XML text goes through a temporary file.
    if not _is_xml_text(path_or_xml):
        path = Path(path_or_xml)
        if not path.is_file():
            raise KinematicsError(f"MJCF file not found: {path_or_xml}")
        try:
            return pin.buildModelFromMJCF(str(path))
        except Exception as exc:  # Pinocchio raises bare RuntimeError/ValueError
            raise KinematicsError(f"cannot parse MJCF {path_or_xml}: {exc}") from exc
    fd, tmp = tempfile.mkstemp(suffix=".xml", prefix="mjcf_")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(path_or_xml)
        try:
            return pin.buildModelFromMJCF(tmp)
        except Exception as exc:
            raise KinematicsError(f"cannot parse MJCF text: {str(exc)[:300]}") from exc
    finally:
        os.unlink(tmp)


def _urdf_with_bounded_continuous(text: str, source: str) -> str:
    """URDF text with every continuous joint made revolute with ±2π limits.

    Pinocchio models a continuous joint with (cos, sin) coordinates (nq = 2 per joint); the
    controller wants one angle per joint, so such joints get Kinova's ±2π range instead.
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise KinematicsError(f"cannot parse URDF {source}: {exc}") from exc
    for joint in root.iter("joint"):
        if joint.get("type") != "continuous":
            continue
        joint.set("type", "revolute")
        limit = joint.find("limit")
        if limit is None:
            limit = ET.SubElement(joint, "limit")
            limit.set("effort", "0")
            limit.set("velocity", "0")
        limit.set("lower", repr(-CONTINUOUS_LIMIT))
        limit.set("upper", repr(CONTINUOUS_LIMIT))
    return ET.tostring(root, encoding="unicode")


class KinematicsOptions(TypedDict, total=False):
    """Keyword options of :class:`Kinematics` that its constructors pass through."""

    v_max: np.ndarray | None
    q_home: np.ndarray | None


class Kinematics:
    """Kinematics of a fixed-base arm with 1-DoF joints and a named end-effector frame.

    Attributes: ``nq`` (number of joints), ``q_lower``/``q_upper`` (joint limits [rad], (nq,)),
    ``v_max`` (joint speed limits [rad/s], (nq,)), ``q_home`` (home pose [rad], (nq,)),
    ``joint_names``, ``ee_frame`` and the Pinocchio ``model``.

    Data is cached: :meth:`fk` and :meth:`jacobian` at the same ``q`` cost one kinematics pass.
    """

    def __init__(
        self,
        model: pin.Model,
        ee_frame: str,
        *,
        v_max: np.ndarray | None = None,
        q_home: np.ndarray | None = None,
        source: str = "model",
    ) -> None:
        if model.nq != model.nv:
            raise KinematicsError(
                f"{source}: only fixed-base arms with 1-DoF joints are supported "
                f"(nq={model.nq}, nv={model.nv})"
            )
        if model.nq == 0:
            raise KinematicsError(f"{source}: the model has no joints")
        self.model = model
        self.data = model.createData()
        self.nq: int = int(model.nq)
        self.joint_names: list[str] = list(model.names)[1:]
        self.source = source
        self.ee_frame = ee_frame
        self._ee_id = self._frame_id(ee_frame)

        lower = np.array(model.lowerPositionLimit, dtype=float)
        upper = np.array(model.upperPositionLimit, dtype=float)
        # Unlimited joints (infinite or empty range) get Kinova's continuous-joint range.
        unbounded = ~np.isfinite(lower) | ~np.isfinite(upper) | (upper <= lower)
        lower[unbounded] = -CONTINUOUS_LIMIT
        upper[unbounded] = CONTINUOUS_LIMIT
        self.q_lower: np.ndarray = lower
        self.q_upper: np.ndarray = upper

        if v_max is None:
            vel = np.array(model.velocityLimit, dtype=float)
            v_max = np.where(np.isfinite(vel) & (vel > 0), vel, math.radians(36.0))
        self.v_max: np.ndarray = np.asarray(v_max, dtype=float).reshape(self.nq).copy()

        if q_home is None:
            q_home = np.clip(np.zeros(self.nq), lower, upper)
            outside = (lower > 0) | (upper < 0)
            q_home[outside] = 0.5 * (lower[outside] + upper[outside])
        self.q_home: np.ndarray = self._check_q(q_home, "q_home").copy()

        self._q_cached: bytes | None = None  # q of the last kinematics pass, as raw bytes
        self._ids_cache: dict[tuple[str, ...], list[int]] = {}

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_mjcf(
        cls, path_or_xml: str, ee_frame: str, **kwargs: Unpack[KinematicsOptions]
    ) -> Kinematics:
        """Load an MJCF file path or MJCF text; ``ee_frame`` names a body, site or joint."""
        source = "MJCF text" if _is_xml_text(path_or_xml) else str(path_or_xml)
        return cls(_build_from_mjcf(path_or_xml), ee_frame, source=source, **kwargs)

    @classmethod
    def from_urdf(cls, path: str, ee_frame: str, **kwargs: Unpack[KinematicsOptions]) -> Kinematics:
        """Load a URDF file; continuous joints become revolute with ±2π limits."""
        p = Path(path)
        if not p.is_file():
            raise KinematicsError(f"URDF file not found: {path}")
        text = _urdf_with_bounded_continuous(p.read_text(encoding="utf-8"), str(path))
        try:
            model = pin.buildModelFromXML(text)
        except Exception as exc:
            raise KinematicsError(f"cannot parse URDF {path}: {exc}") from exc
        return cls(model, ee_frame, source=str(path), **kwargs)

    @classmethod
    def jaco2(cls, params: Jaco2Params | None = None) -> Kinematics:
        """The project's Jaco-2 j2s7s300 model, end effector at the handle's tool centre "ee"."""
        p = params or Jaco2Params()
        return cls(
            _build_from_mjcf(jaco2_mjcf(p)),
            "ee",
            v_max=np.array(p.v_max),
            q_home=p.q_home,
            source="Jaco-2 model (controller.robot.jaco2_mjcf)",
        )

    # ------------------------------------------------------------------ queries
    @property
    def frame_names(self) -> list[str]:
        """Names of all frames of the model."""
        return [f.name for f in self.model.frames]

    def _frame_id(self, name: str) -> int:
        if not self.model.existFrame(name):
            raise KinematicsError(
                f"{self.source}: unknown frame {name!r}; available frames: "
                + ", ".join(n for n in self.frame_names if n != "universe")
            )
        return int(self.model.getFrameId(name))

    def _check_q(self, q: np.ndarray, what: str = "q") -> np.ndarray:
        arr = np.asarray(q, dtype=float)
        if arr.shape != (self.nq,):
            raise ValueError(f"{what}: expected shape ({self.nq},), got {arr.shape}")
        if not all_finite(arr):
            raise ValueError(f"{what}: contains NaN or inf: {arr}")
        return arr

    def _update(self, q: np.ndarray) -> None:
        q = self._check_q(q)
        # The raw bytes are the cheapest exact comparison (a -0.0 for a 0.0 only costs a pass).
        key = q.tobytes()
        if key == self._q_cached:
            return
        # One pass: joint placements and all joint Jacobians, then the frame placements.
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        self._q_cached = key

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End-effector position p [m] (3,) and rotation R (3, 3) in the base frame."""
        return self.frame_pose(q, self.ee_frame)

    def frame_pose(self, q: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] (3,) and rotation (3, 3) of frame ``name`` in the base frame."""
        fid = self._ee_id if name == self.ee_frame else self._frame_id(name)
        self._update(q)
        oMf = self.data.oMf[fid]
        return oMf.translation.copy(), oMf.rotation.copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """End-effector Jacobian (6, nq), LOCAL_WORLD_ALIGNED: rows v [m/s] then ω [rad/s]."""
        self._update(q)
        # getFrameJacobian returns a new array: no copy needed.
        J: np.ndarray = pin.getFrameJacobian(
            self.model, self.data, self._ee_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        return J

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, R, J) of the end effector in one call; see :meth:`fk` and :meth:`jacobian`."""
        self._update(q)
        oMf = self.data.oMf[self._ee_id]
        J: np.ndarray = pin.getFrameJacobian(
            self.model, self.data, self._ee_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        return oMf.translation.copy(), oMf.rotation.copy(), J

    def chain_points(self, q: np.ndarray) -> np.ndarray:
        """Base origin, every joint origin and the end effector [m], shape (nq + 2, 3): the arm
        as a polyline, for drawing it where no kinematics library is at hand."""
        self._update(q)
        pts = [np.zeros(3)] + [self.data.oMi[i].translation for i in range(1, self.model.njoints)]
        pts.append(self.data.oMf[self._ee_id].translation)
        return np.array(pts)

    def frame_poses(self, q: np.ndarray, names: Sequence[str]) -> np.ndarray:
        """Poses of the frames ``names`` in the base frame, shape (len(names), 7): position [m]
        then the unit quaternion (w, x, y, z), w ≥ 0. KinematicsError for an unknown name."""
        ids = self._frame_ids(tuple(names))
        self._update(q)
        oMf = self.data.oMf
        # Pinocchio's own conversion per frame, (x, y, z, qx, qy, qz, qw); the reordering and the
        # sign are done on the whole table (a quaternion per frame in Python cost 6 µs a frame,
        # on the controller's 100 Hz path).
        xyzquat = np.array([pin.SE3ToXYZQUAT(oMf[fid]) for fid in ids]).reshape(len(ids), 7)
        out = np.empty((len(ids), 7))
        out[:, :3] = xyzquat[:, :3]
        out[:, 3] = xyzquat[:, 6]
        out[:, 4:] = xyzquat[:, 3:6]
        out[out[:, 3] < 0, 3:] *= -1.0
        return out

    def _frame_ids(self, names: tuple[str, ...]) -> list[int]:
        cached = self._ids_cache.get(names)
        if cached is None:
            cached = self._ids_cache[names] = [self._frame_id(n) for n in names]
        return cached

    def within_limits(self, q: np.ndarray, tol: float = 0.0) -> bool:
        """True if every joint of q [rad] lies within its limits (widened by tol [rad])."""
        q = self._check_q(q)
        return bool(np.all(q >= self.q_lower - tol) and np.all(q <= self.q_upper + tol))
