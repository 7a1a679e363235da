"""The arm's geometry from its MuJoCo model: links and meshes for the console and the trial
files, generic over the model (visual geoms only, meshes kept and decimated), and link poses
from Pinocchio that put the meshes where MuJoCo has them."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import trimesh

from controller.robot import jaco2_mjcf
from controller.robot_geometry import GeometryError, geometry_from_mjcf, robot_geometry
from data.wire.geometry import RobotGeometry

# A robosuite-like arm: each body has a visual geom (group 1, colliding with nothing) and a
# collision geom (group 0); the second link is a mesh.
TWO_LINKS = """
<mujoco model="two_links">
  <asset>
    <mesh name="blob" vertex="{vertices}" face="{faces}"/>
  </asset>
  <worldbody>
    <body name="base">
      <geom type="cylinder" size="0.05 0.05" group="1" contype="0" conaffinity="0"
            rgba="0.2 0.2 0.2 1"/>
      <geom type="box" size="0.3 0.3 0.3" group="0"/>
      <body name="arm" pos="0 0 0.1">
        <joint name="j1" axis="0 0 1"/>
        <geom type="mesh" mesh="blob" group="1" contype="0" conaffinity="0" rgba="1 0 0 1"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.04" group="0"/>
        <site name="tip" pos="0 0 0.3"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def _two_links() -> str:
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)  # 5120 faces
    vertices = " ".join(f"{v:.6f}" for v in sphere.vertices.ravel())
    faces = " ".join(str(i) for i in sphere.faces.ravel())
    return TWO_LINKS.format(vertices=vertices, faces=faces)


def test_the_jaco_geometry_has_every_body_with_its_meshes():
    g = geometry_from_mjcf(jaco2_mjcf(), "ee")
    assert g.link_names == ["base", *(f"link_{i}" for i in range(1, 8)), "handle"]
    assert [lk.parent for lk in g.links] == ["world", "base", *(f"link_{i}" for i in range(1, 8))]
    assert g.ee_parent == "handle" and g.root == "world"
    assert all(lk.meshes for lk in g.links)
    handle = g.links[-1]
    # The handle carries the F/T sensor (orange), the stem (grey) and the grip (light grey).
    assert sorted(m.rgba for m in handle.meshes) == [
        (0.6, 0.6, 0.6, 1.0),
        (0.8, 0.5, 0.1, 1.0),
        (0.9, 0.9, 0.9, 1.0),
    ]
    assert 500 < g.triangles < 5000  # small enough for a software-rendered browser
    assert RobotGeometry.model_validate_json(g.model_dump_json()) == g


def test_meshes_sit_where_mujoco_draws_the_geoms_at_the_pinocchio_link_poses(kin):
    """A geom's centre, placed with the link pose Pinocchio computes, is where MuJoCo puts it."""
    from data.trialfiles.foxglove import compose_pose

    model = mujoco.MjModel.from_xml_string(jaco2_mjcf())
    data = mujoco.MjData(model)
    g = robot_geometry(model, "ee")
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = kin.q_home + rng.uniform(-0.5, 0.5, kin.nq)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        poses = kin.frame_poses(q, g.link_names)
        for b in range(1, model.nbody):
            for geom in np.flatnonzero(model.geom_bodyid == b):
                local = np.concatenate([model.geom_pos[geom], [1.0, 0.0, 0.0, 0.0]])
                at = compose_pose(poses[b - 1], local)[:3]
                assert np.abs(at - data.geom_xpos[geom]).max() < 1e-9


def test_only_visual_geoms_are_drawn_and_big_meshes_are_decimated():
    g = geometry_from_mjcf(_two_links(), "tip", max_faces=800)
    assert g.link_names == ["base", "arm"] and g.ee_parent == "arm"
    base, arm = g.links
    # No 0.6 m collision box, no collision capsule: only the visual cylinder and mesh.
    assert (
        len(base.meshes) == 1 and np.abs(np.reshape(base.meshes[0].vertices, (-1, 3))).max() < 0.06
    )
    assert len(arm.meshes) == 1 and arm.meshes[0].rgba == (1.0, 0.0, 0.0, 1.0)
    assert 300 < len(arm.meshes[0].faces) // 3 <= 800  # decimated from 5120 faces
    # Group 0 asked for: the collision geoms instead.
    collision = geometry_from_mjcf(_two_links(), "tip", group=0)
    assert np.abs(np.reshape(collision.links[0].meshes[0].vertices, (-1, 3))).max() > 0.29


def test_bad_models_are_refused_with_what_is_wrong():
    with pytest.raises(GeometryError, match="neither a site nor a body"):
        geometry_from_mjcf(jaco2_mjcf(), "no_such_frame")
    with pytest.raises(GeometryError, match="cannot load the MJCF"):
        geometry_from_mjcf("<mujoco><worldbody><body></mujoco>", "ee")
    with pytest.raises(GeometryError, match="no bodies"):
        geometry_from_mjcf("<mujoco><worldbody/></mujoco>", "ee")


def test_the_geometry_record_checks_its_tree():
    g = geometry_from_mjcf(jaco2_mjcf(), "ee")
    raw = g.model_dump()
    raw["links"][2]["parent"] = "link_5"  # a parent that comes later
    with pytest.raises(ValueError, match="not an earlier link"):
        RobotGeometry.model_validate(raw)
    raw = g.model_dump()
    raw["links"][1]["meshes"][0]["faces"][0] = 10**6
    with pytest.raises(ValueError, match="refers to vertex"):
        RobotGeometry.model_validate(raw)
    raw = g.model_dump()
    raw["links"][0]["name"] = "ee"
    with pytest.raises(ValueError, match="reserved"):
        RobotGeometry.model_validate(raw)


def test_decimated_vendor_meshes_keep_their_surface():
    """robosuite's Panda: its visual meshes (a vertex per face corner in MuJoCo) decimated to
    at most MAX_FACES per link keep ≥ 90 % of each link's surface (an unwelded decimation left
    scattered triangles, a few % of it), and the handle hangs on a stem at the flange."""
    from controller.arms import RobotError, load_robot
    from controller.robot_geometry import MAX_FACES, _primitive, _visual_geoms

    try:
        arm = load_robot("panda")
    except RobotError as exc:
        pytest.skip(f"robosuite's Panda is not available: {exc}")
    model = arm.model
    assert model is not None
    geometry = arm.geometry(arm.kinematics())
    visual = _visual_geoms(model, None)
    for link in geometry.links:
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, link.name)
        parts = [_primitive(model, g) for g in visual if model.geom_bodyid[g] == body]
        original = sum(p.area for p in parts if p is not None)
        if original == 0:
            continue
        drawn = 0.0
        for mesh in link.meshes:
            assert len(mesh.faces) // 3 <= MAX_FACES
            tri = trimesh.Trimesh(
                np.reshape(mesh.vertices, (-1, 3)), np.reshape(mesh.faces, (-1, 3)), process=False
            )
            drawn += tri.area
        assert drawn / original >= 0.9, (link.name, drawn / original)
    # The stem starts at the handle's frame, where the sensor's measuring face is.
    handle = next(lk for lk in geometry.links if lk.name == "handle")
    points = np.concatenate([np.reshape(m.vertices, (-1, 3)) for m in handle.meshes])
    assert np.linalg.norm(points, axis=1).min() < 0.01
