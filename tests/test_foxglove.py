"""Trial files that show the trial in Foxglove: a recorded trial of the real loop (MuJoCo arm,
virtual subject, FLA) whose /tf chains back to Pinocchio's forward kinematics, whose /scene draws
the arm, the path and the force, with every message valid against Foxglove's own schemas."""

from __future__ import annotations

import json

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from controller.robot import jaco2_mjcf
from controller.robot_geometry import geometry_from_mjcf
from controller.subject import VirtualSubject
from data.config import ProtocolConfig
from data.trialfiles.foxglove import (
    GEOMETRY_ATTACHMENT,
    TOPIC_SCENE,
    TOPIC_TF,
    arrow_orientation,
    compose_pose,
    foxglove_schema,
    quat_rotate,
)
from data.trialfiles.layout import trial_metadata
from data.trialfiles.reader import read_trial
from data.trialfiles.writer import TrialRecorder
from tests.protocol_support import fla_frames, jaco2_protocol

TICKS = 250


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, kin, shipped_subjects):
    """A 2.5 s trial of the loop recorded with the robot geometry attached: (path, frames,
    geometry)."""
    data = jaco2_protocol("straight_line").model_dump()
    data.update(cycles=["assist"], period=4.0, settle=0.5)
    protocol = ProtocolConfig.model_validate(data)
    geometry = geometry_from_mjcf(jaco2_mjcf(), kin.ee_frame)
    subject = VirtualSubject(shipped_subjects.get("V01"), protocol)
    frames = fla_frames(kin, protocol, geometry.link_names, TICKS, seed=2, force_source=subject)
    path = tmp_path_factory.mktemp("fox") / "trial.mcap"
    attachments = [(GEOMETRY_ATTACHMENT, "application/json", geometry.model_dump_json().encode())]
    md = trial_metadata("sub-01", "ses-01", 1, "fla", protocol)
    with TrialRecorder(path, md, attachments) as rec:
        for frame in frames:
            rec.write_frame(frame)
    return path, frames, geometry


def _messages(path, topic):
    with open(path, "rb") as fh:
        return [
            (msg, json.loads(msg.data))
            for _, ch, msg in make_reader(fh).iter_messages(topics=[topic])
            if ch.topic == topic
        ]


def _pose(tf: dict) -> np.ndarray:
    t, r = tf["translation"], tf["rotation"]
    return np.array([t["x"], t["y"], t["z"], r["w"], r["x"], r["y"], r["z"]])


def _chain(transforms: list[dict]) -> dict[str, np.ndarray]:
    """Every frame's pose in the root, by chaining the parent -> child transforms."""
    world = {"world": np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])}
    for tf in transforms:
        world[tf["child_frame_id"]] = compose_pose(world[tf["parent_frame_id"]], _pose(tf))
    return world


def test_tf_chains_to_pinocchio_fk_of_the_recorded_joints(recorded, kin):
    path, frames, geometry = recorded
    tfs = _messages(path, TOPIC_TF)
    assert len(tfs) == TICKS  # the whole tree with every frame (100 Hz)
    robot = {m.sequence: d for m, d in _messages(path, "/robot/state")}
    for msg, data in tfs[::25]:
        transforms = data["transforms"]
        pairs = [(t["parent_frame_id"], t["child_frame_id"]) for t in transforms]
        assert pairs[: len(geometry.links)] == [(lk.parent, lk.name) for lk in geometry.links]
        assert pairs[len(geometry.links) :] == [
            ("handle", "ee"),
            ("world", "reference"),
            ("world", "desired"),
        ]
        world = _chain(transforms)
        q = np.array(robot[msg.sequence]["q"])  # the recorded joints, read back
        for name in [*geometry.link_names, "ee"]:
            p, R = kin.frame_pose(q, name)
            assert np.abs(world[name][:3] - p).max() < 1e-9, name
            # The chained orientation turns the axes as FK's rotation does.
            for axis in np.eye(3):
                assert np.abs(quat_rotate(world[name][3:], axis) - R @ axis).max() < 1e-9


def test_recorded_orientations_are_unit_quaternions_of_the_fk(recorded, kin):
    path, frames, _ = recorded
    td = read_trial(path, validate=True)  # every JSON message validates against its schema
    ee = {m.sequence: m.data for m in td.channels["/robot/ee"].messages}
    ref = {m.sequence: m.data for m in td.channels["/reference"].messages}
    robot = {m.sequence: m.data for m in td.channels["/robot/state"].messages}
    assert len(ee) == TICKS
    for seq in range(0, TICKS, 20):
        q = np.array(robot[seq]["q"])
        p, R = kin.fk(q)
        quat = np.array(ee[seq]["quat"])
        assert abs(np.linalg.norm(quat) - 1.0) < 1e-12
        assert np.abs(np.array(ee[seq]["p"]) - p).max() < 1e-12
        for axis in np.eye(3):
            assert np.abs(quat_rotate(quat, axis) - R @ axis).max() < 1e-9
        for key in ("quat_r", "quat_d"):
            assert ref[seq][key] is not None
            assert abs(np.linalg.norm(ref[seq][key]) - 1.0) < 1e-12
        # The reference orientation is the pose held at the start: FK at the reset pose.
        _, R0 = kin.fk(kin.q_home)
        for axis in np.eye(3):
            assert np.abs(quat_rotate(np.array(ref[seq]["quat_r"]), axis) - R0 @ axis).max() < 1e-6


def test_tf_and_scene_validate_against_foxglove_schemas(recorded):
    path, _, _ = recorded
    tf_schema, scene_schema = foxglove_schema("FrameTransforms"), foxglove_schema("SceneUpdate")
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert names[TOPIC_TF] == "foxglove.FrameTransforms"
    assert names[TOPIC_SCENE] == "foxglove.SceneUpdate"
    for _, data in _messages(path, TOPIC_TF)[::10]:
        jsonschema.validate(data, tf_schema)
    scenes = _messages(path, TOPIC_SCENE)
    assert len(scenes) == TICKS
    for _, data in scenes:
        jsonschema.validate(data, scene_schema)
    bad = json.loads(json.dumps(scenes[0][1]))
    del bad["entities"][0]["frame_locked"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, scene_schema)  # the schema is strict enough to catch a gap


def test_scene_draws_the_arm_on_its_links_the_path_and_a_coloured_force(recorded):
    path, frames, geometry = recorded
    scenes = [d for _, d in _messages(path, TOPIC_SCENE)]
    first = {e["id"]: e for e in scenes[0]["entities"]}
    arm = [e for i, e in first.items() if i.startswith("arm/")]
    assert {e["frame_id"] for e in arm} == {lk.name for lk in geometry.links if lk.meshes}
    assert all(e["frame_locked"] for e in arm)
    triangles = sum(len(t["indices"]) // 3 for e in arm for t in e["triangles"])
    assert triangles == geometry.triangles
    line = first["path"]["lines"][0]
    path_cfg = jaco2_protocol("straight_line").path
    ends = [[p[k] for k in "xyz"] for p in line["points"]]
    assert line["type"] == 0 and np.allclose(ends, [path_cfg.start, path_cfg.end])
    assert first["reference"]["frame_id"] == "reference"
    # The arm, path and reference come again every second (a player that seeks finds them).
    again = [i for i, s in enumerate(scenes) if any(e["id"] == "path" for e in s["entities"])]
    assert again[:3] == [0, 100, 200]
    # The force arrow: from the end effector, along the force, green while assisting.
    with_force = [
        (f, s) for f, s in zip(frames, scenes, strict=True) if np.linalg.norm(f.wrench.f) > 1.0
    ]
    assert with_force, "the virtual subject pushed"
    frame, scene = with_force[-1]
    arrow = next(e for e in scene["entities"] if e["id"] == "force")["arrows"][0]
    pos = arrow["pose"]["position"]
    assert np.allclose([pos["x"], pos["y"], pos["z"]], frame.ee.p)
    o = arrow["pose"]["orientation"]
    direction = quat_rotate(np.array([o["w"], o["x"], o["y"], o["z"]]), np.array([1.0, 0, 0]))
    f = np.asarray(frame.wrench.f)
    assert np.allclose(direction, f / np.linalg.norm(f), atol=1e-9)
    colour = arrow["color"]
    assist = frame.interpretation.mode == "assist"
    assert (colour["g"] > colour["r"]) == assist


def test_arrow_orientation_points_x_along_any_direction():
    rng = np.random.default_rng(0)
    for d in [*rng.normal(size=(20, 3)), np.array([-1.0, 0, 0]), np.array([1.0, 0, 0])]:
        q = np.array(arrow_orientation(d))
        assert abs(np.linalg.norm(q) - 1) < 1e-12
        assert np.allclose(quat_rotate(q, np.array([1.0, 0, 0])), d / np.linalg.norm(d))


def test_review_replays_the_arm_at_the_scrubbed_time(recorded):
    """The review's scene pose at a slider time carries that frame's link poses (the arm is
    drawn as it was then, not in its live pose)."""
    from server.review import TrialReview

    path, frames, geometry = recorded
    review = TrialReview.open(path)
    for t in (0.3, 1.7):
        i = review.index(t)
        pose = review.pose(t)
        assert pose.link_poses is not None and len(pose.link_poses) == len(geometry.links)
        assert np.allclose(pose.link_poses, frames[i].robot.link_poses)
    assert not np.allclose(review.pose(0.3).link_poses, review.pose(1.7).link_poses)
