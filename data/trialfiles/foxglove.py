"""What a trial file (and the live Foxglove server) shows in Foxglove's 3D panel: the ``/tf``
tree of the arm and the ``/scene`` entities, as Foxglove's well-known JSON messages.

``/tf`` (``foxglove.FrameTransforms``, every frame): root (``world``, the robot base frame) →
each link of the robot geometry (data/wire/geometry.py) → ``ee`` (on the link it hangs on), and
root → ``reference`` and root → ``desired``. Each transform is the child's pose in its parent's
frame, from the link poses the frame carries (Pinocchio's FK of the tick's joints), so chaining
them from the root gives the links' poses back.

``/scene`` (``foxglove.SceneUpdate``): the arm's meshes, each locked to its link's frame, the
protocol's path as a line and the reference point (locked to ``reference``), sent with the first
frame and again every :data:`STATIC_PERIOD` seconds (so a player that seeks finds them); the
interaction force as an arrow at the end effector, green while assisting, red while resisting,
with every frame (deleted below :data:`FORCE_MIN`).

The JSON schemas are Foxglove's own (``foxglove_schemas/``, from npm ``@foxglove/schemas``).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np

from data.wire.frames import StateFrame
from data.wire.geometry import ROOT_FRAME, RobotGeometry

TOPIC_TF = "/tf"
TOPIC_SCENE = "/scene"
#: Name of the robot geometry attachment of a trial file.
GEOMETRY_ATTACHMENT = "robot/geometry.json"
STATIC_PERIOD = 1.0  # s between two copies of the arm, the path and the reference point
FORCE_SCALE = 0.02  # m of arrow per N
FORCE_MIN = 0.5  # N: smaller forces draw no arrow
ASSIST_RGBA = (0.18, 0.62, 0.27, 1.0)
RESIST_RGBA = (0.88, 0.19, 0.19, 1.0)
PATH_RGBA = (0.10, 0.44, 0.76, 1.0)
TF_FRAMES = {"base": ROOT_FRAME, "ee": "ee", "reference": "reference", "desired": "desired"}


@functools.cache
def foxglove_schema(name: str) -> dict[str, Any]:
    """Foxglove's JSON schema of ``foxglove.<name>`` (FrameTransforms, FrameTransform,
    SceneUpdate), as vendored in foxglove_schemas/."""
    text = resources.files("data.trialfiles").joinpath(f"foxglove_schemas/{name}.json")
    schema: dict[str, Any] = json.loads(text.read_text(encoding="utf-8"))
    return schema


def foxglove_schema_bytes(name: str) -> bytes:
    """The schema of :func:`foxglove_schema` as compact JSON bytes (an MCAP schema record)."""
    return json.dumps(foxglove_schema(name), separators=(",", ":")).encode()


# --------------------------------------------------------------------------------------------
# Quaternions (w, x, y, z) and poses (x, y, z, qw, qx, qy, qz)
# --------------------------------------------------------------------------------------------


# Plain floats: numpy's per-call overhead (np.cross) would cost ~0.2 ms a link at 100 Hz.


def _mul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    )


def _rotate(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 u x v; v + w t + u x t
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def quat_mul(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (w, x, y, z) quaternions."""
    return np.array(_mul([float(c) for c in a], [float(c) for c in b]))


def quat_rotate(q: Sequence[float] | np.ndarray, v: Sequence[float] | np.ndarray) -> np.ndarray:
    """v rotated by the unit quaternion q."""
    return np.array(_rotate([float(c) for c in q], [float(c) for c in v]))


def _relative(parent: Sequence[float], child: Sequence[float]) -> tuple[float, ...]:
    w, x, y, z = parent[3:7]
    conj = (w, -x, -y, -z)
    d = (child[0] - parent[0], child[1] - parent[1], child[2] - parent[2])
    return (*_rotate(conj, d), *_mul(conj, child[3:7]))


def relative_pose(
    parent: Sequence[float] | np.ndarray, child: Sequence[float] | np.ndarray
) -> np.ndarray:
    """The pose of `child` in the frame of `parent` (both 7-vectors (x, y, z, qw, qx, qy, qz)
    in a common frame)."""
    return np.array(_relative([float(c) for c in parent], [float(c) for c in child]))


def compose_pose(
    parent: Sequence[float] | np.ndarray, local: Sequence[float] | np.ndarray
) -> np.ndarray:
    """The pose of a frame given in `parent` (`local`) in `parent`'s own frame: the inverse of
    :func:`relative_pose`."""
    p = [float(c) for c in parent]
    lo = [float(c) for c in local]
    t = _rotate(p[3:7], lo[:3])
    return np.array([p[0] + t[0], p[1] + t[1], p[2] + t[2], *_mul(p[3:7], lo[3:7])])


def _q(w: float, x: float, y: float, z: float) -> dict[str, float]:
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


def _v(p: Sequence[float] | np.ndarray) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _color(rgba: Sequence[float]) -> dict[str, float]:
    return {"r": float(rgba[0]), "g": float(rgba[1]), "b": float(rgba[2]), "a": float(rgba[3])}


def _pose(
    p: Sequence[float] = (0.0, 0.0, 0.0), q: Sequence[float] = (1, 0, 0, 0)
) -> dict[str, Any]:
    return {"position": _v(p), "orientation": _q(*q)}


# --------------------------------------------------------------------------------------------
# /tf
# --------------------------------------------------------------------------------------------


def _transform(
    t_ns: int, parent: str, child: str, pose: Sequence[float] | np.ndarray
) -> dict[str, Any]:
    return {
        "timestamp": _stamp(t_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": _v(pose[:3]),
        "rotation": _q(*pose[3:7]),
    }


def _ee_pose(frame: StateFrame) -> tuple[float, ...]:
    quat = frame.ee.quat if frame.ee.quat is not None else (1.0, 0.0, 0.0, 0.0)
    return (*frame.ee.p, *quat)


def tf_message(frame: StateFrame, geometry: RobotGeometry | None) -> dict[str, Any]:
    """The ``foxglove.FrameTransforms`` of one frame: the arm's tree when `geometry` is given
    and the frame carries its link poses, then ``ee``, ``reference`` and ``desired``."""
    t = frame.t_ns
    root = ROOT_FRAME if geometry is None else geometry.root
    out = []
    ee_parent: str = root
    ee_parent_pose: Sequence[float] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    poses = frame.robot.link_poses
    if geometry is not None and len(poses) == len(geometry.links):
        world: dict[str, Sequence[float]] = {root: ee_parent_pose}
        for link, pose in zip(geometry.links, poses, strict=True):
            world[link.name] = pose
            out.append(_transform(t, link.parent, link.name, _relative(world[link.parent], pose)))
        ee_parent, ee_parent_pose = geometry.ee_parent, world[geometry.ee_parent]
    ee = _relative(ee_parent_pose, _ee_pose(frame))
    out.append(_transform(t, ee_parent, TF_FRAMES["ee"], ee))
    for name, p, quat in (
        ("reference", frame.poses.p_r, frame.poses.quat_r),
        ("desired", frame.poses.p_d, frame.poses.quat_d),
    ):
        out.append(_transform(t, root, TF_FRAMES[name], [*p, *(quat or (1.0, 0.0, 0.0, 0.0))]))
    return {"transforms": out}


# --------------------------------------------------------------------------------------------
# /scene
# --------------------------------------------------------------------------------------------


def _entity(t_ns: int, frame_id: str, entity_id: str, **primitives: list[Any]) -> dict[str, Any]:
    ent: dict[str, Any] = {
        "timestamp": _stamp(t_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True,
        "metadata": [],
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts"):
        ent[kind] = primitives.get(kind, [])
    ent["models"] = []
    return ent


def arm_entities(geometry: RobotGeometry, t_ns: int) -> list[dict[str, Any]]:
    """One entity per link with meshes: its triangles, locked to the link's frame."""
    out = []
    for link in geometry.links:
        if not link.meshes:
            continue
        triangles = []
        for mesh in link.meshes:
            v = np.asarray(mesh.vertices, dtype=float).reshape(-1, 3)
            triangles.append(
                {
                    "pose": _pose(),
                    "points": [{"x": x, "y": y, "z": z} for x, y, z in v.tolist()],
                    "color": _color(mesh.rgba),
                    "colors": [],
                    "indices": list(mesh.faces),
                }
            )
        out.append(_entity(t_ns, link.name, f"arm/{link.name}", triangles=triangles))
    return out


def path_entity(
    points: np.ndarray, closed: bool, t_ns: int, root: str = ROOT_FRAME
) -> dict[str, Any]:
    """The protocol's path as a line in the root frame (a loop when `closed`)."""
    line = {
        "type": 1 if closed else 0,
        "pose": _pose(),
        "thickness": 0.006,
        "scale_invariant": False,
        "points": [_v(p) for p in np.asarray(points, dtype=float).tolist()],
        "color": _color(PATH_RGBA),
        "colors": [],
        "indices": [],
    }
    return _entity(t_ns, root, "path", lines=[line])


def reference_entity(t_ns: int) -> dict[str, Any]:
    """The reference point: a sphere locked to the ``reference`` frame."""
    sphere = {"pose": _pose(), "size": _v((0.044, 0.044, 0.044)), "color": _color(PATH_RGBA)}
    return _entity(t_ns, TF_FRAMES["reference"], "reference", spheres=[sphere])


def arrow_orientation(direction: Sequence[float] | np.ndarray) -> tuple[float, float, float, float]:
    """(w, x, y, z) turning +x (a Foxglove arrow's direction) onto `direction`."""
    u = np.asarray(direction, dtype=float)
    u = u / np.linalg.norm(u)
    if u[0] < -1.0 + 1e-12:
        return (0.0, 0.0, 0.0, 1.0)
    q = np.array([1.0 + u[0], 0.0, -u[2], u[1]])
    q /= np.linalg.norm(q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def force_entity(frame: StateFrame, root: str = ROOT_FRAME) -> dict[str, Any] | None:
    """The force on the handle as an arrow from the end effector (None below FORCE_MIN)."""
    f = np.asarray(frame.wrench.f, dtype=float)
    norm = float(np.linalg.norm(f))
    if norm < FORCE_MIN:
        return None
    length = FORCE_SCALE * norm
    head = min(0.04, 0.5 * length)
    arrow = {
        "pose": _pose(frame.ee.p, arrow_orientation(f)),
        "shaft_length": length - head,
        "shaft_diameter": 0.016,
        "head_length": head,
        "head_diameter": 0.04,
        "color": _color(ASSIST_RGBA if frame.interpretation.mode == "assist" else RESIST_RGBA),
    }
    ent = _entity(frame.t_ns, root, "force", arrows=[arrow])
    ent["frame_locked"] = False
    return ent


@dataclass
class FoxgloveScene:
    """The Foxglove messages of a trial, frame by frame: `geometry` (None: no arm) and the
    protocol's `path` (None: no line, `closed` for a loop). Keeps when it last sent the static
    entities; one instance per file or live server, called from one thread."""

    geometry: RobotGeometry | None = None
    path: np.ndarray | None = None
    closed: bool = False
    _static_at: int | None = field(default=None, init=False, repr=False)
    _arm: list[dict[str, Any]] | None = field(default=None, init=False, repr=False)

    @property
    def root(self) -> str:
        """The root frame of the tree."""
        return ROOT_FRAME if self.geometry is None else self.geometry.root

    def tf(self, frame: StateFrame) -> dict[str, Any]:
        """The ``/tf`` message of `frame`."""
        return tf_message(frame, self.geometry)

    def scene(self, frame: StateFrame) -> dict[str, Any]:
        """The ``/scene`` message of `frame`: the force arrow (or its deletion), and the arm, the
        path and the reference point when they are due."""
        t = frame.t_ns
        entities: list[dict[str, Any]] = []
        if self._static_at is None or t - self._static_at >= STATIC_PERIOD * 1e9:
            self._static_at = t
            if self.geometry is not None:
                if self._arm is None:  # built once; the copies differ in their time stamp
                    self._arm = arm_entities(self.geometry, t)
                entities += [{**e, "timestamp": _stamp(t)} for e in self._arm]
            if self.path is not None and len(self.path) >= 2:
                entities.append(path_entity(self.path, self.closed, t, self.root))
            entities.append(reference_entity(t))
        force = force_entity(frame, self.root)
        deletions = []
        if force is None:
            deletions.append({"timestamp": _stamp(t), "type": 0, "id": "force"})
        else:
            entities.append(force)
        return {"deletions": deletions, "entities": entities}

    @classmethod
    def from_recording(
        cls, metadata: Mapping[str, Any], attachments: Sequence[tuple[str, str, bytes]]
    ) -> FoxgloveScene:
        """The scene of a trial from what its recorder is given: the geometry attachment
        (:data:`GEOMETRY_ATTACHMENT`) and the path of ``protocol_config`` in the metadata
        (a pydantic config or its JSON dump). Raises ValueError for a bad geometry."""
        geometry = None
        for name, _media, data in attachments:
            if name == GEOMETRY_ATTACHMENT:
                geometry = RobotGeometry.model_validate_json(data)
        path, closed = protocol_path(metadata.get("protocol_config"))
        return cls(geometry, path, closed)


def protocol_path(protocol: Any) -> tuple[np.ndarray | None, bool]:
    """The path points of a protocol config (pydantic or dict) and whether it is a loop."""
    if protocol is None:
        return None, False
    cfg = protocol.model_dump(mode="json") if hasattr(protocol, "model_dump") else protocol
    pth = cfg.get("path") if isinstance(cfg, dict) else None
    if not isinstance(pth, dict):
        return None, False
    if pth.get("kind") == "line":
        return np.array([pth["start"], pth["end"]], dtype=float), False
    if pth.get("kind") == "points":
        return np.asarray(pth["points"], dtype=float), True
    return None, False


# --------------------------------------------------------------------------------------------
# The Foxglove layout of a trial
# --------------------------------------------------------------------------------------------

#: Plots of the layout: panel id -> (title, message paths). Paths use Foxglove's message-path
#: syntax on the trial file's channels (data/trialfiles/layout.py).
LAYOUT_PLOTS: dict[str, tuple[str, tuple[str, ...]]] = {
    "Plot!error": ("Tracking error |p_r - p| [m]", ("/robot/ee.error",)),
    "Plot!force": (
        "Human force [N]",
        ("/robot/wrench.f[0]", "/robot/wrench.f[1]", "/robot/wrench.f[2]"),
    ),
    "Plot!stiffness": ("Stiffness K [N/m]", ("/gains.K[0]", "/gains.K[1]", "/gains.K[2]")),
    "Plot!damping": ("Damping D [N s/m]", ("/gains.D[0]", "/gains.D[1]", "/gains.D[2]")),
    "Plot!power": ("Power [W]: input, output", ("/power.p_in", "/power.p_out")),
}
LAYOUT_3D = "3D!arm"


def foxglove_layout() -> dict[str, Any]:
    """A Foxglove layout (import it in the app: Layouts > Import from file) for a trial file or
    the live server: the 3D panel (the arm, path, reference point, desired pose, force arrow,
    seen from the root frame) beside plots of the error, the force, K, D and the power."""
    config: dict[str, Any] = {
        LAYOUT_3D: {
            "followTf": ROOT_FRAME,
            "followMode": "follow-none",
            "cameraState": {
                "distance": 2.0,
                "perspective": True,
                "phi": 60.0,
                "thetaOffset": 40.0,
                "target": [0.3, 0.0, 0.3],
                "targetOffset": [0.0, 0.0, 0.0],
                "targetOrientation": [0.0, 0.0, 0.0, 1.0],
                "fovy": 45.0,
                "near": 0.01,
                "far": 100.0,
            },
            "scene": {"transforms": {"showLabel": False, "axisScale": 0.5}},
            "transforms": {},
            "topics": {TOPIC_SCENE: {"visible": True}},
            "layers": {
                "grid": {
                    "layerId": "foxglove.Grid",
                    "visible": True,
                    "frameId": ROOT_FRAME,
                    "size": 2,
                    "divisions": 20,
                    "position": [0.0, 0.0, 0.0],
                    "rotation": [0.0, 0.0, 0.0],
                }
            },
            "foxglovePanelTitle": "Arm, path and force",
        }
    }
    for panel, (title, paths) in LAYOUT_PLOTS.items():
        config[panel] = {
            "paths": [
                {"value": p, "enabled": True, "timestampMethod": "receiveTime"} for p in paths
            ],
            "showXAxisLabels": True,
            "showYAxisLabels": True,
            "showLegend": True,
            "legendDisplay": "floating",
            "isSynced": True,
            "xAxisVal": "timestamp",
            "foxglovePanelTitle": title,
        }
    plots: Any = None
    for panel in reversed(LAYOUT_PLOTS):
        plots = panel if plots is None else {"first": panel, "second": plots, "direction": "column"}
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {"first": LAYOUT_3D, "second": plots, "direction": "row", "splitPercentage": 55},
    }
