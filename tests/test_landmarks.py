"""MediaPipe landmark import: synthesized two-camera recordings of a known wrist motion."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from data.config import Workspace
from phri.commands import pnf as pnf_cmd
from protocols.pnf.calibration import StereoCalibration, load_calibration
from protocols.pnf.from_landmarks import (
    landmarks_from_video,
    pnf_path_from_landmarks,
    pnf_path_from_recordings,
)
from protocols.pnf.landmark_depth import load_depth_file
from protocols.pnf.landmark_files import load_landmarks
from protocols.pnf.landmark_recording import HIP, LANDMARK_NAMES, WRIST
from protocols.pnf.path_file import load_path_file
from protocols.pnf.settings import CameraTransform, Placement, PnfError
from protocols.pnf.wrist_3d import hip_relative_wrist

W, H = 1280, 720
FPS = 30.0
PERIOD = 10.0
K1 = np.array([[900.0, 0, 640], [0, 905.0, 362], [0, 0, 1]])
D1 = np.array([-0.12, 0.05, 0.001, -0.0005, 0.0])
K2 = np.array([[880.0, 0, 632], [0, 884.0, 355], [0, 0, 1]])
D2 = np.array([-0.10, 0.03, -0.0008, 0.0004, 0.0])
C2 = np.array([0.30, 0.0, 0.0])  # camera 2 centre in camera 1 [m]
R21 = cv2.Rodrigues(np.array([0.0, np.radians(-8.0), 0.0]))[0]  # camera 1 -> camera 2
T21 = -R21 @ C2
#: camera 1 -> base: camera 2.3 m in front of the base, level, looking back at it.
TRANSFORM = {"xyz": [2.3, -0.1, 0.6], "rpy_deg": [-90.0, 0.0, 90.0]}
HIP0 = np.array([0.25, 0.45, 1.85])  # right hip in camera 1 [m]
#: tolerances of the recovered path against the known one (base frame)
TOL_RAW_RMS = 0.025  # triangulated, hip-relative, before smoothing [m] (0.7 px noise)
TOL_EXACT = 0.0005  # the same without pixel noise [m]
TOL_SMOOTH_RMS = 0.008  # after Savitzky-Golay, window 31, order 3 [m] (measured 5.0-5.5 mm)
TOL_SMOOTH_MAX = 0.020  # (measured 10-16 mm)
TOL_PATH_MAX = 0.020  # resampled path to the true curve, both ways [m] (measured 11-14 mm)


def true_rel(t: np.ndarray) -> np.ndarray:
    """Known wrist - hip in camera 1 [m]: a D2-like diagonal loop, one lap per PERIOD."""
    th = 2 * np.pi * np.asarray(t) / PERIOD
    c = np.array([-0.15, -0.20, -0.05])
    return c + np.column_stack(
        [0.16 * np.cos(th), -0.17 * np.cos(th) + 0.03 * np.sin(th), 0.05 * np.sin(th)]
    )


def true_hip(t: np.ndarray) -> np.ndarray:
    """The hip sways by 2 cm: the hip-relative transform must remove it."""
    t = np.asarray(t)
    return HIP0 + np.column_stack([0.02 * np.sin(2 * np.pi * 0.3 * t), 0 * t, 0.01 * np.sin(t)])


def truth_base(t: np.ndarray) -> np.ndarray:
    """Expected base-frame path: mean hip held fixed plus the known relative motion."""
    tf = CameraTransform.parse(TRANSFORM)
    return tf.apply(HIP0 + true_rel(t))


def synth(seed: int = 1, noise_px: float = 0.7, n: int = 300, arm: str = "right") -> dict:
    """Two views of all 33 landmarks with noise, undetected frames and low-visibility frames."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    body = HIP0 + rng.normal(0, 0.15, (33, 3)) * [1, 2, 0.3] + [0, -0.4, 0]
    X = np.repeat(body[None], n, axis=0) + rng.normal(0, 0.002, (n, 33, 3))
    hip = true_hip(t)
    X[:, HIP[arm]] = hip
    X[:, WRIST[arm]] = hip + true_rel(t)
    views = []
    for K, D, R, T in ((K1, D1, np.eye(3), np.zeros(3)), (K2, D2, R21, T21)):
        uv, _ = cv2.projectPoints(X.reshape(-1, 3), cv2.Rodrigues(R)[0], T, K, D)
        uv = uv.reshape(n, 33, 2) + rng.normal(0, noise_px, (n, 33, 2))
        z = rng.normal(0, 0.1, (n, 33))
        vis = rng.uniform(0.85, 0.999, (n, 33))
        views.append({"uv": uv, "z": z, "vis": vis, "det": np.ones(n, bool)})
    # camera 2 loses the wrist for a while (low visibility); both views drop some frames
    views[1]["vis"][100:112, WRIST[arm]] = rng.uniform(0.05, 0.3, len(t[100:112]))
    views[0]["det"][[f for f in (40, 41, 42, 200) if f < n]] = False
    views[1]["det"][[f for f in (41, 250, 251) if f < n]] = False
    return {"t": t, "views": views, "X": X}


def write_long_csv(path: Path, t, view, depth: np.ndarray | None = None) -> Path:
    head = "frame,timestamp_ms,landmark,x,y,z,visibility" + (",depth" if depth is not None else "")
    lines = [head]
    for f in range(len(t)):
        if not view["det"][f]:
            continue
        for i in range(33):
            u, v = view["uv"][f, i] / [W, H]
            row = f"{f},{t[f] * 1000:.3f},{i},{u:.6f},{v:.6f},{view['z'][f, i]:.4f},"
            row += f"{view['vis'][f, i]:.4f}"
            if depth is not None:
                row += f",{depth[f, i]:.5f}"
            lines.append(row)
    path.write_text("\n".join(lines) + "\n")
    return path


def write_json(path: Path, t, view, *, coords: str = "image", image_size=(W, H)) -> Path:
    frames = []
    for f in range(len(t)):
        if not view["det"][f]:
            frames.append({"timestamp_ms": t[f] * 1000, "landmarks": []})
            continue
        pts = view["uv"][f] / [W, H]
        frames.append(
            {
                "timestamp_ms": round(t[f] * 1000, 3),
                "landmarks": [
                    {"x": float(p[0]), "y": float(p[1]), "z": float(z), "visibility": float(v)}
                    for p, z, v in zip(pts, view["z"][f], view["vis"][f], strict=True)
                ],
            }
        )
    doc = {"coordinates": coords, "frames": frames}
    if image_size is not None:
        doc["image_size"] = list(image_size)
    path.write_text(json.dumps(doc))
    return path


def write_calib(path: Path, size=(W, H), K1_=K1, T=T21) -> Path:
    """OpenCV FileStorage YAML, as cv2.stereoCalibrate users save it."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for name, m in (("K1", K1_), ("D1", D1), ("K2", K2), ("D2", D2), ("R", R21), ("T", T)):
        fs.write(name, np.asarray(m, dtype=float))
    fs.write("image_size", np.array(size, dtype=float))
    fs.release()
    return path


@pytest.fixture(scope="module")
def stereo(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("stereo")
    s = synth()
    return {
        "synth": s,
        "cam1": write_long_csv(d / "cam1.csv", s["t"], s["views"][0]),
        "cam2": write_json(d / "cam2.json", s["t"], s["views"][1]),
        "calib": write_calib(d / "stereo.yaml"),
        "dir": d,
    }


# --------------------------------------------------------------------------------------------
# Recovery of the known motion
# --------------------------------------------------------------------------------------------


def test_stereo_recovers_known_wrist_path(stereo):
    calib = load_calibration(stereo["calib"])
    assert isinstance(calib, StereoCalibration)
    assert calib.baseline == pytest.approx(0.30, abs=1e-9)
    recs = [load_landmarks(stereo["cam1"]), load_landmarks(stereo["cam2"])]
    assert recs[0].layout == "csv-long" and recs[1].layout == "json"
    assert recs[0].n_frames == 296 and recs[1].n_frames == 300

    hw = hip_relative_wrist(recs, calib, arm="right")
    c = hw.counts
    # 300 frames; view 1 has no rows for its 4 undetected frames, so 296 pair up; view 2 lost
    # 2 more of those (250, 251); 12 frames with a barely visible wrist in view 2.
    assert c["frames_paired"] == 296
    assert c["frames_detected"] == 294
    assert c["frames_visible"] == 282
    assert c["frames_kept"] == 282
    assert c["frames_rejected_triangulation"] == 0
    assert c["reprojection_px_median"] < 2.0
    np.testing.assert_allclose(hw.hip, HIP0, atol=0.01)
    # uniform clock over the full span, gaps filled
    assert len(hw.t) == 300 and c["frames_interpolated"] == 18

    tf = CameraTransform.parse(TRANSFORM)
    raw_err = np.linalg.norm(tf.apply(hw.points) - truth_base(hw.t), axis=1)
    assert np.sqrt(np.mean(raw_err**2)) < TOL_RAW_RMS

    res = pnf_path_from_recordings(recs, calib, arm="right", transform=TRANSFORM)
    err = np.linalg.norm(res.smoothed - truth_base(hw.t), axis=1)
    assert np.sqrt(np.mean(err**2)) < TOL_SMOOTH_RMS
    assert err.max() < TOL_SMOOTH_MAX
    assert np.sqrt(np.mean(err**2)) < 0.6 * np.sqrt(np.mean(raw_err**2))  # smoothing helps
    dense = truth_base(np.linspace(0, PERIOD, 4001))
    dist = np.linalg.norm(res.resampled[:, None] - dense[None], axis=2)
    assert dist.min(axis=1).max() < TOL_PATH_MAX  # every path point near the true curve
    assert dist.min(axis=0).max() < TOL_PATH_MAX  # and the whole curve is covered
    assert len(res.path.points) == 200
    assert "282/296 frames kept" in res.path.source and "right arm" in res.path.source


def test_wrong_arm_or_swapped_views_are_not_silently_accepted(stereo):
    calib = load_calibration(stereo["calib"])
    recs = [load_landmarks(stereo["cam2"]), load_landmarks(stereo["cam1"])]
    with pytest.raises(PnfError, match="triangulation failed|camera 1"):
        hip_relative_wrist(recs, calib, arm="right", max_reprojection=5.0)


def _noise_free(tmp_path: Path, arm: str = "right") -> tuple[list, object, object]:
    s = synth(seed=2, noise_px=0.0, arm=arm)
    c1 = write_long_csv(tmp_path / "c1.csv", s["t"], s["views"][0])
    c2 = write_json(tmp_path / "c2.json", s["t"], s["views"][1])
    calib = load_calibration(write_calib(tmp_path / "c.yaml"))
    return [load_landmarks(c1), load_landmarks(c2)], calib, s


def test_triangulation_is_exact_without_noise(tmp_path):
    recs, calib, s = _noise_free(tmp_path)
    hw = hip_relative_wrist(recs, calib, arm="right")
    assert hw.counts["reprojection_px_median"] < 0.01
    kept = np.isin(np.round(hw.t * FPS), np.round(recs[0].t * FPS))
    err = np.linalg.norm(hw.points - (HIP0 + true_rel(hw.t)), axis=1)
    # hip held at its mean: the mean of the sway over the kept frames is the only offset
    assert np.max(err[kept]) < TOL_EXACT + 0.002
    np.testing.assert_allclose(hw.hip, true_hip(hw.t[kept]).mean(axis=0), atol=TOL_EXACT)


def test_left_arm_uses_left_landmarks(tmp_path):
    recs, calib, _ = _noise_free(tmp_path, arm="left")
    hw = hip_relative_wrist(recs, calib, arm="left")
    err = np.linalg.norm(hw.points - (HIP0 + true_rel(hw.t)), axis=1)
    assert np.median(err) < 0.002
    hw_right = hip_relative_wrist(recs, calib, arm="right")  # random body points there
    assert np.median(np.linalg.norm(hw_right.points - (HIP0 + true_rel(hw.t)), axis=1)) > 0.05


def test_hip_sway_is_removed(tmp_path):
    """The hip moves by 2 cm; the wrist relative to it must not."""
    recs, calib, _ = _noise_free(tmp_path)
    hw = hip_relative_wrist(recs, calib, arm="right")
    with_sway = HIP0 + true_rel(hw.t) + (true_hip(hw.t) - HIP0)
    err_rel = np.linalg.norm(hw.points - (HIP0 + true_rel(hw.t)), axis=1)
    err_sway = np.linalg.norm(hw.points - with_sway, axis=1)
    assert np.median(err_rel) < 0.2 * np.median(err_sway)


def test_path_file_with_provenance_and_cli_import(stereo, capsys):
    out = stereo["dir"] / "pnf_from_stereo.yaml"
    code = _cli(
        "import", str(stereo["cam1"]), str(stereo["cam2"]), "--calib", str(stereo["calib"]),
        "--arm", "right", "--transform", "2.3,-0.1,0.6,-90,0,90", "--out", str(out),
    )  # fmt: skip
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert "frames_kept: 282" in printed.out and "wrote" in printed.out
    pp = load_path_file(out)
    assert len(pp.points) == 200
    import yaml

    doc = yaml.safe_load(out.read_text())
    prov = doc["provenance"]
    assert prov["tool"] == "phri pnf import"
    assert [i["file"] for i in prov["inputs"]] == ["cam1.csv", "cam2.json", "stereo.yaml"]
    assert len(prov["inputs"][0]["sha256"]) == 64
    assert prov["parameters"]["arm"] == "right"
    assert prov["parameters"]["smoothing"] == {"window": 31, "order": 3}
    assert prov["report"]["frames_kept"] == 282


def test_placement_scales_reach_into_workspace(stereo):
    target = (0.45, 0.05, 0.40)
    res = pnf_path_from_landmarks(
        [stereo["cam1"], stereo["cam2"]],
        calibration=stereo["calib"],
        transform=TRANSFORM,
        placement=Placement.make(scale=0.6, target_center=target),
    )
    np.testing.assert_allclose(res.report.center, target, atol=0.01)
    ref = truth_base(np.linspace(0, PERIOD, 400))
    extent_ref = ref.max(axis=0) - ref.min(axis=0)
    extent = np.asarray(res.report.bbox_max) - np.asarray(res.report.bbox_min)
    np.testing.assert_allclose(extent, 0.6 * extent_ref, atol=0.01)


def test_world_coordinates_single_camera(tmp_path):
    s = synth(seed=3)
    n = len(s["t"])
    X = s["X"] - HIP0  # MediaPipe world landmarks: metres about the hips
    view = {
        "uv": X[:, :, :2] * [W, H],
        "z": X[:, :, 2],
        "vis": s["views"][0]["vis"],
        "det": np.ones(n, bool),
    }
    # write world coordinates: x, y in metres (the helper divides by the image size)
    p = write_json(tmp_path / "world.json", s["t"], view, coords="world", image_size=None)
    # world landmarks are hip-centred: the path is placed with a target centre
    target = (0.5, 0.0, 0.35)
    res = pnf_path_from_landmarks(
        p, transform=TRANSFORM, placement=Placement.make(target_center=target)
    )
    np.testing.assert_allclose(res.report.center, target, atol=0.005)
    assert res.report.extra["mode"] == "world"
    rel_true = truth_base(s["t"]) - CameraTransform.parse(TRANSFORM).apply(HIP0)
    # world mode keeps the hip-centred origin: compare shapes after removing the mean
    got = res.raw - res.raw.mean(axis=0)
    want = rel_true - rel_true.mean(axis=0)
    assert np.sqrt(np.mean(np.sum((got - want) ** 2, axis=1))) < 0.005


def test_single_camera_with_depth(tmp_path):
    s = synth(seed=4, noise_px=0.5)
    depth = s["X"][:, :, 2] + np.random.default_rng(0).normal(0, 0.004, s["X"].shape[:2])
    p = write_long_csv(tmp_path / "rgbd.csv", s["t"], s["views"][0], depth=depth)
    calib = tmp_path / "mono.json"
    calib.write_text(json.dumps({"K": K1.tolist(), "D": D1.tolist(), "image_size": [W, H]}))
    res = pnf_path_from_landmarks(p, calibration=calib, transform=TRANSFORM)
    assert res.report.extra["mode"] == "depth"
    assert res.report.extra["frames_kept"] == 296
    dense = truth_base(np.linspace(0, PERIOD, 4001))
    dist = np.linalg.norm(res.resampled[:, None] - dense[None], axis=2).min(axis=1)
    assert dist.max() < TOL_PATH_MAX


def test_depth_file_instead_of_column(tmp_path):
    s = synth(seed=5)
    p = write_long_csv(tmp_path / "rgb.csv", s["t"], s["views"][0])
    rows = ["timestamp_ms,landmark,depth"]
    for f, tt in enumerate(s["t"]):
        for i in (WRIST["right"], HIP["right"]):
            rows.append(f"{tt * 1000:.3f},{i},{s['X'][f, i, 2]:.5f}")
    dfile = tmp_path / "depth.csv"
    dfile.write_text("\n".join(rows) + "\n")
    calib = tmp_path / "mono.yaml"
    calib.write_text(f"K: {K1.tolist()}\nD: {D1.tolist()}\nimage_size: [{W}, {H}]\n")
    res = pnf_path_from_landmarks(p, calibration=calib, depth_file=dfile, transform=TRANSFORM)
    assert res.report.extra["frames_kept"] == 296


def test_wide_csv_layout(tmp_path):
    s = synth(seed=6, n=60)
    v = s["views"][0]
    cols = ["timestamp_ms"] + [
        f"{name}_{f}" for name in LANDMARK_NAMES for f in ("x", "y", "z", "visibility")
    ]
    lines = [",".join(cols)]
    for f, tt in enumerate(s["t"]):
        if not v["det"][f]:
            lines.append(f"{tt * 1000:.3f}" + "," * (len(cols) - 1))
            continue
        cells = [f"{tt * 1000:.3f}"]
        for i in range(33):
            u, w = v["uv"][f, i] / [W, H]
            cells += [f"{u:.6f}", f"{w:.6f}", f"{v['z'][f, i]:.4f}", f"{v['vis'][f, i]:.4f}"]
        lines.append(",".join(cells))
    p = tmp_path / "wide.csv"
    p.write_text("\n".join(lines) + "\n")
    rec = load_landmarks(p)
    assert rec.layout == "csv-wide" and rec.n_frames == 60
    assert rec.detected.sum() == 60 - 3  # frames 40, 41, 42 carry no pose
    np.testing.assert_allclose(rec.xyz[0, 16, :2], v["uv"][0, 16] / [W, H], atol=1e-6)


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------


def _frames_json(n=40, count=33, **over) -> dict:
    rng = np.random.default_rng(0)
    frames = []
    for f in range(n):
        frames.append(
            {
                "timestamp_ms": f * 33.3,
                "landmarks": [
                    {"x": float(a), "y": float(b), "z": 0.0, "visibility": 0.9}
                    for a, b in rng.uniform(0.2, 0.8, (count, 2))
                ],
            }
        )
    doc = {"coordinates": "image", "image_size": [W, H], "frames": frames}
    doc.update(over)
    return doc


def test_bad_wrong_landmark_count():
    with pytest.raises(PnfError, match=r"wrong landmark count: frame 0 has 17 landmarks.*33"):
        load_landmarks(json.dumps(_frames_json(count=17)).encode())


def test_bad_wrong_landmark_count_long_csv(tmp_path):
    lines = ["frame,timestamp_ms,landmark,x,y,z,visibility"]
    for f in range(30):
        lines += [f"{f},{f * 33},{i},0.5,0.5,0,0.9" for i in range(21)]
    with pytest.raises(PnfError, match="wrong landmark count: every frame has 21 landmarks"):
        load_landmarks(("\n".join(lines) + "\n").encode(), name="hands.csv")


def test_bad_missing_landmarks(stereo):
    text = stereo["cam1"].read_text().splitlines()
    # drop the right wrist row of frame 5
    text = [r for r in text if not r.startswith("5,") or r.split(",")[2] != "16"]
    with pytest.raises(
        PnfError, match=r"cam1\.csv: missing landmarks: frame 5 .*right_wrist \(16\)"
    ):
        load_landmarks(("\n".join(text) + "\n").encode(), name="cam1.csv")
    doc = _frames_json()
    del doc["frames"][3]["landmarks"][15]["visibility"]
    with pytest.raises(PnfError, match=r"missing landmarks: frame 3, landmark left_wrist"):
        load_landmarks(json.dumps(doc).encode())


def test_bad_non_monotonic_timestamps():
    doc = _frames_json()
    doc["frames"][7]["timestamp_ms"] = doc["frames"][5]["timestamp_ms"]
    with pytest.raises(PnfError, match=r"timestamps do not increase: frame 7 at 166.5 ms"):
        load_landmarks(json.dumps(doc).encode(), name="cam.json")


def test_bad_visibility_too_low_throughout(stereo):
    doc = json.loads(stereo["cam2"].read_text())
    for fr in doc["frames"]:
        for item in fr["landmarks"]:
            item["visibility"] = 0.2
    rec2 = load_landmarks(json.dumps(doc).encode(), name="dark.json")
    rec1 = load_landmarks(stereo["cam1"])
    calib = load_calibration(stereo["calib"])
    with pytest.raises(PnfError, match=r"visibility too low throughout.*right wrist.*0\.5"):
        hip_relative_wrist([rec1, rec2], calib)


def test_bad_calibration_image_size(stereo, tmp_path):
    rec1 = load_landmarks(stereo["cam1"], image_size=(640, 480))
    rec2 = load_landmarks(stereo["cam2"])
    calib = load_calibration(stereo["calib"])
    with pytest.raises(
        PnfError, match=r"calibration does not match the image size.*640x480.*1280x720"
    ):
        hip_relative_wrist([rec1, rec2], calib)
    # a calibration made for 1920x1080 whose principal point lies outside its stated 640x480
    bad = write_calib(tmp_path / "small.yaml", size=(640, 480))
    with pytest.raises(PnfError, match=r"does not match its image size.*\(640, 362\).*640x480"):
        load_calibration(bad)


def test_bad_calibration_contents(tmp_path):
    with pytest.raises(PnfError, match="looks like millimetres"):
        load_calibration(write_calib(tmp_path / "mm.yaml", T=T21 * 1000))
    p = tmp_path / "norot.json"
    p.write_text(json.dumps({"K1": K1.tolist(), "K2": K2.tolist(), "R": [[1, 0, 0], [0, 2, 0],
                 [0, 0, 1]], "T": [0.3, 0, 0], "image_size": [W, H]}))  # fmt: skip
    with pytest.raises(PnfError, match="R is not a rotation"):
        load_calibration(p)
    p.write_text(json.dumps({"K1": K1.tolist(), "R": np.eye(3).tolist(), "T": [0.3, 0, 0],
                             "image_size": [W, H]}))  # fmt: skip
    with pytest.raises(PnfError, match="lacks K2"):
        load_calibration(p)
    p.write_text(json.dumps({"K": K1.tolist()}))
    with pytest.raises(PnfError, match="no image_size"):
        load_calibration(p)


def test_bad_pixel_coordinates_declared_normalized():
    doc = _frames_json()
    for fr in doc["frames"]:
        for item in fr["landmarks"]:
            item["x"] *= W
            item["y"] *= H
    with pytest.raises(PnfError, match="look like pixel coordinates"):
        load_landmarks(json.dumps(doc).encode())


def test_bad_path_outside_workspace(stereo):
    with pytest.raises(PnfError, match="leaves the robot workspace"):
        pnf_path_from_landmarks(
            [stereo["cam1"], stereo["cam2"]],
            calibration=stereo["calib"],
            transform={"xyz": [3.5, -0.1, 0.6], "rpy_deg": [-90, 0, 90]},  # 1.2 m too far
        )


def test_bad_inputs_for_the_mode(stereo):
    rec1 = load_landmarks(stereo["cam1"])
    with pytest.raises(PnfError, match="need the camera's intrinsics"):
        hip_relative_wrist([rec1], None)
    with pytest.raises(PnfError, match="need a stereo calibration"):
        hip_relative_wrist([rec1, rec1], None)
    with pytest.raises(PnfError, match="arm 'up'"):
        hip_relative_wrist([rec1], None, arm="up")


def test_nothing_written_on_error(stereo, tmp_path, capsys):
    out = tmp_path / "never.yaml"
    code = _cli(
        "import", str(stereo["cam1"]), str(stereo["cam2"]), "--calib", str(stereo["calib"]),
        "--transform", "3.5,-0.1,0.6,-90,0,90", "--out", str(out),
    )  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    assert "leaves the robot workspace" in err and "Traceback" not in err
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# Other separators and decimal marks, and malformed CSVs on disk
# --------------------------------------------------------------------------------------------


def as_spreadsheet(text: str, sep: str) -> str:
    """A comma CSV of plain numbers as another locale's spreadsheet writes it: sep between the
    columns, ',' as the decimal mark."""
    return "\n".join(
        sep.join(c.replace(".", ",") for c in ln.split(",")) for ln in text.split("\n")
    )


@pytest.mark.parametrize("sep", [";", "\t"])
def test_landmark_and_depth_csvs_with_decimal_commas(tmp_path, sep):
    s = synth(seed=5, n=60)
    ref = write_long_csv(tmp_path / "ref.csv", s["t"], s["views"][0])
    eu = tmp_path / "eu.csv"
    eu.write_text(as_spreadsheet(ref.read_text(), sep))
    a, b = load_landmarks(ref), load_landmarks(eu)
    assert b.layout == "csv-long" and b.n_frames == a.n_frames == 57
    np.testing.assert_array_equal(b.xyz, a.xyz)
    np.testing.assert_array_equal(b.visibility, a.visibility)
    np.testing.assert_array_equal(b.t, a.t)
    rows = ["timestamp_ms,landmark,depth"]
    rows += [f"{tt * 1000:.3f},16,{1.8 + 0.001 * f:.4f}" for f, tt in enumerate(s["t"])]
    dfile = tmp_path / "depth.csv"
    dfile.write_text(as_spreadsheet("\n".join(rows) + "\n", sep))
    d = load_depth_file(dfile, b).depth
    assert d[0, 16] == pytest.approx(1.8) and d[10, 16] == pytest.approx(1.81)


def _long_rows(n_frames: int = 25) -> list[str]:
    rows = ["frame,timestamp_ms,landmark,x,y,z,visibility"]
    for f in range(n_frames):
        rows += [f"{f},{f * 33.3:.1f},{i},0.{40 + i},0.{30 + i},0.01,0.9" for i in range(33)]
    return rows


def _bad_csv(tmp_path, rows: list[str], pattern: str, name: str = "cam.csv") -> str:
    f = tmp_path / name
    f.write_text("\n".join(rows) + ("\n" if rows else ""))
    with pytest.raises(PnfError, match=pattern) as info:
        load_landmarks(f)
    assert str(info.value).startswith(f"{f}: "), str(info.value)
    return str(info.value)


def test_bad_landmark_csv_decimal_commas_with_comma_separator(tmp_path):
    rows = [as_spreadsheet(r, ",") for r in _long_rows()]
    _bad_csv(
        tmp_path, rows,
        r"wrong column count: line 2 has 12 values, the header has 7; line 1 separates its "
        r"columns with ',': if the numbers use ',' as their decimal mark, separate the columns "
        r"with ';' or tabs",
    )  # fmt: skip


def test_bad_landmark_csv_mixed_separators_and_marks(tmp_path):
    rows = [as_spreadsheet(r, ";") for r in _long_rows()]
    rows[40] = rows[40].replace(",", ".")
    _bad_csv(tmp_path, rows, r"mixed decimal marks: line 2 has '0,0', line 41 has '33\.3'")
    rows = _long_rows()
    rows[40] = rows[40].replace(",", ";")
    _bad_csv(tmp_path, rows, r"line 41 has 1 values, the header has 7; .*this line holds ';'")


def test_bad_landmark_csv_header_missing_a_column(tmp_path):
    rows = [r.rsplit(",", 1)[0] for r in _long_rows()]
    _bad_csv(
        tmp_path, rows,
        r"missing column\(s\) visibility: a long landmark CSV has .*; the header \(line 1\) "
        r"has frame, timestamp_ms, landmark, x, y, z; line 1 separates its columns with ','",
    )  # fmt: skip
    rows = [r.split(",", 2)[2] for r in _long_rows()]
    _bad_csv(tmp_path, rows, r"no frame or timestamp column .*the header \(line 1\) has landmark")
    cols = [f"{n}_{f}" for n in LANDMARK_NAMES for f in ("x", "y", "z", "visibility")]
    cols.remove("right_wrist_visibility")
    wide = ["timestamp_ms," + ",".join(cols)] + [
        f"{k * 33.3}," + ",".join(["0.5"] * len(cols)) for k in range(25)
    ]
    _bad_csv(
        tmp_path, wide,
        r"missing landmarks: no visibility column for right_wrist \(16\) \(expected a column "
        r"named right_wrist_visibility\)",
    )  # fmt: skip


def test_bad_landmark_csv_text_in_a_number_column(tmp_path):
    rows = _long_rows()
    rows[5] = rows[5].replace(",0.01,", ",deep,")
    _bad_csv(
        tmp_path, rows,
        r"line 6, column 'z': 'deep' is not a number; expected the landmark's z coordinate",
    )  # fmt: skip
    rows = _long_rows()
    rows[7] = rows[7].replace(",0.9", ",high")
    _bad_csv(tmp_path, rows, r"line 8, column 'visibility': 'high' .*visibility from 0 to 1")
    rows = _long_rows()
    rows[9] = "0,soon," + rows[9].split(",", 2)[2]
    _bad_csv(tmp_path, rows, r"line 10, column 'timestamp_ms': 'soon' .*time in milliseconds")


def test_bad_landmark_csv_empty_header_only_or_no_header(tmp_path):
    _bad_csv(tmp_path, [], r"the file is empty")
    _bad_csv(tmp_path, ["# pose export", ""], r"no data: the file holds only comments or blank")
    _bad_csv(
        tmp_path, _long_rows()[:1],
        r"only a header \(line 1\), no data rows; a landmark CSV has a header line and one row",
    )  # fmt: skip
    _bad_csv(tmp_path, _long_rows()[1:], r"line 1 holds numbers, not column names")


def test_bad_depth_file_names_the_depth_file(tmp_path, stereo):
    rec = load_landmarks(stereo["cam1"])
    for text, pattern in (
        ("", r"the file is empty; a depth file has the columns frame or timestamp_ms"),
        ("timestamp_ms;landmark;depth\n", r"only a header \(line 1\)"),
        ("timestamp_ms,lm,depth\n0,1,2\n", r"the header \(line 1\) has timestamp_ms, lm, depth"),
        ("frame;landmark;depth\n0;16;1,8\n1;16;far\n", r"line 3, column 'depth': 'far' .*metres"),
    ):  # fmt: skip
        f = tmp_path / "depth.csv"
        f.write_text(text)
        with pytest.raises(PnfError, match=f"^{re.escape(str(f))}: .*{pattern}"):
            load_depth_file(f, rec)


def test_cli_checks_the_shared_options_before_reading_inputs(tmp_path, capsys):
    video = tmp_path / "v.mp4"
    video.write_bytes(b"\0")
    code = _cli("video", "--model", str(tmp_path / "missing.task"), str(video), "--window", "8")
    printed = capsys.readouterr()
    assert code == 2 and "window (8) must be odd" in printed.err
    assert "pose landmarker" not in printed.out + printed.err  # the video was never opened
    code = _cli("import", str(tmp_path / "none.csv"), "--transform", "1,2")
    assert code == 2 and "transform '1,2': 2 numbers" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# Video (mediapipe is not installed here: the guards are what can be tested)
# --------------------------------------------------------------------------------------------


def test_video_missing_model_file(tmp_path, capsys):
    video = tmp_path / "v.mp4"
    video.write_bytes(b"\0")
    with pytest.raises(PnfError, match=r"model file .*missing\.task not found"):
        landmarks_from_video(video, tmp_path / "missing.task")
    code = _cli("video", "--model", str(tmp_path / "missing.task"), str(video), "--out", "x.yaml")
    assert code == 2 and "not found" in capsys.readouterr().err


def test_video_missing_mediapipe_package(tmp_path):
    pytest.importorskip("numpy")
    try:
        import mediapipe  # noqa: F401

        pytest.skip("mediapipe is installed")
    except ImportError:
        pass
    model = tmp_path / "pose_landmarker.task"
    model.write_bytes(b"not a model")
    video = tmp_path / "v.mp4"
    video.write_bytes(b"\0")
    with pytest.raises(PnfError, match="'mediapipe' package, which is not installed"):
        landmarks_from_video(video, model)


def _cli(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="phri")
    sub = parser.add_subparsers(dest="command", required=True)
    pnf_cmd.add_parser(sub)
    args = parser.parse_args(["pnf", *argv])
    return pnf_cmd.run(args)


def test_workspace_argument_is_used(stereo):
    small = Workspace(max_radius=0.5)
    with pytest.raises(PnfError, match=r"allowed 0\.25-0\.5 m"):
        pnf_path_from_landmarks(
            [stereo["cam1"], stereo["cam2"]],
            calibration=stereo["calib"],
            transform=TRANSFORM,
            workspace=small,
        )


# --------------------------------------------------------------------------------------------
# Robustness: anything malformed is a PnfError, never another exception
# --------------------------------------------------------------------------------------------

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-5, 40) | st.floats() | st.text(max_size=5),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(
        st.sampled_from(["x", "y", "z", "visibility", "timestamp_ms", "t", "frame", "landmarks",
                         "frames", "fps", "image_size", "coordinates", "depth"]), kids, max_size=5),
    max_leaves=30,
)  # fmt: skip


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(json_values)
def test_landmark_json_never_crashes(doc):
    try:
        text = json.dumps(doc)
    except ValueError:
        return
    try:
        rec = load_landmarks(text.encode(), fps=30.0)
    except PnfError:
        return
    assert rec.xyz.shape == (rec.n_frames, 33, 3)


CELLS = ["0", "1", "16", "24", "0.5", "", "x", "nan", "-1", "33", "1e9"]
HEADERS = [
    "frame,timestamp_ms,landmark,x,y,z,visibility",
    "timestamp_ms,landmark,x,y,z,visibility,depth",
    "t,nose_x,nose_y",
]


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.lists(st.sampled_from(CELLS), min_size=1, max_size=8), max_size=40),
    st.sampled_from(HEADERS),
)
def test_landmark_csv_never_crashes(rows, header):
    text = "\n".join([header] + [",".join(r) for r in rows]) + "\n"
    try:
        load_landmarks(text.encode())
    except PnfError:
        pass


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(json_values)
def test_calibration_never_crashes(doc):
    try:
        text = json.dumps(doc)
    except ValueError:
        return
    try:
        load_calibration(text.encode())
    except PnfError:
        pass
