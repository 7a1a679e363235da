"""The arm's visual geometry from its MuJoCo model, for the console and the trial files.

Generic over the model: every body but the world is a link (named as in the model, parent
before child); every visual geom of a body (box, sphere, ellipsoid, capsule, cylinder, mesh) is
turned into a triangle mesh in the body's frame, and the meshes of one body and one colour are
merged into one. Visual means: the geoms of ``group`` when it is given, else the geoms that
collide with nothing (``contype`` = ``conaffinity`` = 0: robosuite's visual geoms; the
project's Jaco-2 has only such geoms), on a body that has none of those all of its geoms.
Meshes bigger than ``max_faces`` are decimated (quadric decimation, trimesh with
fast-simplification).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import mujoco
import numpy as np

if TYPE_CHECKING:
    import trimesh

from data.wire.geometry import ROOT_FRAME, LinkGeometry, LinkMesh, RobotGeometry
from data.wire.records import now_ns

#: Faces a decimated mesh keeps at most (per link and colour).
MAX_FACES = 1500
#: Decimals kept of vertex coordinates [m] (0.1 mm): enough to draw, small on the wire.
DECIMALS = 4
_SECTIONS = 10  # around a cylinder or capsule (few triangles: software-rendered browsers)


class GeometryError(ValueError):
    """A model whose geometry cannot be extracted (no bodies, unknown end-effector frame)."""


def _name(model: mujoco.MjModel, kind: mujoco.mjtObj, i: int, fallback: str) -> str:
    name = mujoco.mj_id2name(model, kind, i)
    return name if name else fallback


def _model_name(model: mujoco.MjModel) -> str:
    # MuJoCo's names buffer starts with the model's own name.
    raw = bytes(model.names)
    return raw[: raw.find(b"\0")].decode(errors="replace") or "robot"


def _primitive(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """The geom as a mesh in its own frame (None for planes, height fields and unknown types)."""
    import trimesh  # here: a simulated trial never draws the arm

    kind = int(model.geom_type[g])
    size = np.asarray(model.geom_size[g], dtype=float)
    G = mujoco.mjtGeom
    mesh: Any
    if kind == G.mjGEOM_BOX:
        mesh = trimesh.creation.box(extents=2.0 * size)
    elif kind == G.mjGEOM_SPHERE:
        mesh = trimesh.creation.icosphere(subdivisions=1, radius=size[0])
    elif kind == G.mjGEOM_ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
        mesh.apply_scale(size)
    elif kind == G.mjGEOM_CAPSULE:
        mesh = trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=[_SECTIONS, 4])
    elif kind == G.mjGEOM_CYLINDER:
        mesh = trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1], sections=_SECTIONS)
    elif kind == G.mjGEOM_MESH:
        m = int(model.geom_dataid[g])
        v0, nv = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
        f0, nf = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
        vertices = np.array(model.mesh_vert[v0 : v0 + nv], dtype=float)
        faces = np.array(model.mesh_face[f0 : f0 + nf], dtype=np.int64)
        # Welded (process=True): MuJoCo keeps a vertex per face corner where normals differ,
        # and quadric decimation of an unwelded triangle soup leaves scattered triangles.
        mesh = trimesh.Trimesh(vertices, faces, process=True)
    else:
        return None
    return cast(trimesh.Trimesh, mesh)


def _rgba(model: mujoco.MjModel, g: int) -> tuple[float, float, float, float]:
    mat = int(model.geom_matid[g])
    rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g]
    return tuple(round(float(np.clip(c, 0.0, 1.0)), 3) for c in rgba)  # type: ignore[return-value]


def _visual_geoms(model: mujoco.MjModel, group: int | None) -> list[int]:
    on_links = [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) > 0]
    if group is not None:
        return [g for g in on_links if int(model.geom_group[g]) == group]
    # Per body: its geoms that collide with nothing if it has any, else all of its geoms (an
    # arm such as robosuite's xArm7 draws with colliding meshes; the project's sensor and handle
    # collide with nothing on every arm).
    visual = {g for g in on_links if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0}
    bodies_with_visual = {int(model.geom_bodyid[g]) for g in visual}
    return [
        g for g in on_links if g in visual or int(model.geom_bodyid[g]) not in bodies_with_visual
    ]


def _decimated(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    import trimesh  # here: a simulated trial never draws the arm

    if len(mesh.faces) <= max_faces:
        return mesh
    out = mesh.simplify_quadric_decimation(face_count=max_faces)
    if len(out.faces) <= 1.2 * max_faces:
        return out
    # Quadric decimation stalls on some CAD meshes (robosuite's iiwa: 26k faces stop at 11k).
    # Snapping the vertices to a grid of 1 % of the mesh's size first (vertex clustering, which
    # trimesh has no single call for) gives it a mesh it reduces to the target.
    cell = max(float(np.linalg.norm(np.ptp(mesh.vertices, axis=0))) / 100.0, 1e-6)
    snapped = trimesh.Trimesh(np.round(mesh.vertices / cell) * cell, mesh.faces, process=True)
    snapped.update_faces(snapped.nondegenerate_faces())
    snapped.update_faces(snapped.unique_faces())
    snapped.remove_unreferenced_vertices()
    if len(snapped.faces) <= max_faces:
        return snapped
    return snapped.simplify_quadric_decimation(face_count=max_faces)


def _link_mesh(
    part_meshes: list[trimesh.Trimesh], rgba: tuple[float, ...], max_faces: int
) -> LinkMesh:
    import trimesh  # here: a simulated trial never draws the arm

    mesh = _decimated(cast(trimesh.Trimesh, trimesh.util.concatenate(part_meshes)), max_faces)
    vertices = np.round(np.asarray(mesh.vertices, dtype=float), DECIMALS)
    return LinkMesh(
        rgba=rgba,
        vertices=vertices.ravel().tolist(),
        faces=np.asarray(mesh.faces, dtype=np.int64).ravel().tolist(),
    )


def robot_geometry(
    model: mujoco.MjModel,
    ee_frame: str,
    *,
    group: int | None = None,
    max_faces: int = MAX_FACES,
    name: str = "",
) -> RobotGeometry:
    """The geometry record of `model`: its bodies as links with their visual meshes, and the
    body `ee_frame` (a site or a body) hangs on. Raises GeometryError naming what is missing."""
    if model.nbody < 2:
        raise GeometryError("the model has no bodies besides the world")
    names = [ROOT_FRAME] + [
        _name(model, mujoco.mjtObj.mjOBJ_BODY, b, f"body_{b}") for b in range(1, model.nbody)
    ]
    parts: dict[tuple[int, tuple[float, ...]], list[trimesh.Trimesh]] = {}
    for g in _visual_geoms(model, group):
        mesh = _primitive(model, g)
        if mesh is None:
            continue
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.geom_quat[g])
        pose = np.eye(4)
        pose[:3, :3] = rot.reshape(3, 3)
        pose[:3, 3] = model.geom_pos[g]
        mesh = mesh.copy()
        mesh.apply_transform(pose)
        parts.setdefault((int(model.geom_bodyid[g]), _rgba(model, g)), []).append(mesh)
    links = []
    for b in range(1, model.nbody):
        meshes = [
            _link_mesh(ms, rgba, max_faces) for (body, rgba), ms in parts.items() if body == b
        ]
        parent = int(model.body_parentid[b])
        links.append(LinkGeometry(name=names[b], parent=names[parent], meshes=meshes))
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, ee_frame)
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, ee_frame)
    if site >= 0:
        ee_parent = names[int(model.site_bodyid[site])]
    elif body > 0:
        ee_parent = names[body]
    else:
        raise GeometryError(f"end-effector frame {ee_frame!r} is neither a site nor a body")
    return RobotGeometry(
        t_ns=now_ns(),
        model=name or _model_name(model),
        links=links,
        ee_frame=ee_frame,
        ee_parent=ee_parent,
    )


def geometry_from_mjcf(text: str, ee_frame: str, **kwargs: object) -> RobotGeometry:
    """:func:`robot_geometry` of MJCF text (GeometryError when MuJoCo cannot load it)."""
    try:
        model = mujoco.MjModel.from_xml_string(text)
    except ValueError as exc:
        raise GeometryError(f"cannot load the MJCF: {exc}") from exc
    return robot_geometry(model, ee_frame, **kwargs)  # type: ignore[arg-type]
