"""PNF wrist-CSV pipeline: parsing, transform, smoothing, resampling, validation, sample, CLI."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from data.config import PointsPath, ProtocolConfig, Workspace
from phri.commands import pnf as pnf_cmd
from protocols.pnf import sample_d2 as sample
from protocols.pnf.build import build_pnf_path, pnf_path_from_file, resample_closed
from protocols.pnf.path_file import load_path_file, save_path_file
from protocols.pnf.settings import CameraTransform, Placement, PnfError, SmoothingParams
from protocols.pnf.wrist_csv import load_wrist_csv, read_wrist_csv

TF = CameraTransform.parse(sample.SAMPLE_TRANSFORM)


def circle(n: int = 300, r: float = 0.15, centre=(0.5, 0.0, 0.35)) -> np.ndarray:
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.asarray(centre) + np.column_stack([0 * th, r * np.cos(th), r * np.sin(th)])


def csv_text(points: np.ndarray, header: str | None = "t,x,y,z", fmt: str = "{:.5f}") -> str:
    lines = [header] if header else []
    for k, p in enumerate(points):
        cells = [fmt.format(v) for v in p]
        if header is None or header.startswith("t,"):
            cells.insert(0, f"{k / 30:.4f}")
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


def camera_circle() -> np.ndarray:
    """A circle in the workspace, seen by the sample's camera."""
    return (circle() - TF.t) @ TF.R


# --------------------------------------------------------------------------------------------
# The sample
# --------------------------------------------------------------------------------------------


def test_sample_builds_into_a_valid_points_path():
    res = pnf_path_from_file(sample.SAMPLE_PATH, sample.SAMPLE_TRANSFORM)
    assert isinstance(res.path, PointsPath) and len(res.path.points) == 200
    ws = Workspace()
    assert all(ws.contains(p) for p in res.path.points)
    # usable in a protocol as-is
    proto = ProtocolConfig(name="pnf", path=res.path, period=20.0, cycles=["assist", "resist"])
    assert proto.path.kind == "points"
    r = res.report
    assert r.n_input == 300 and r.closing_gap < 0.005 and "wrap" in r.smoothing
    # the motion brief: centre 0.45-0.55 m in front, amplitude 0.15-0.2 m across and up/down
    assert 0.45 <= r.center[0] <= 0.55
    half = (np.asarray(r.bbox_max) - np.asarray(r.bbox_min)) / 2
    assert 0.15 <= half[1] <= 0.2 and 0.15 <= half[2] <= 0.2
    assert "pnf_d2_wrist.csv" in res.path.source and "sha256:" in res.path.source


def test_sample_path_follows_the_designed_motion():
    res = pnf_path_from_file(sample.SAMPLE_PATH, sample.SAMPLE_TRANSFORM)
    dense = sample.d2_wrist_base(np.linspace(0, sample.DURATION, 4001))
    dist = np.linalg.norm(res.resampled[:, None] - dense[None], axis=2)
    assert dist.min(axis=1).max() < 0.008  # measured 5.4 mm
    assert dist.min(axis=0).max() < 0.008
    truth = sample.d2_wrist_base(np.arange(300) / 30)
    raw_rms = np.sqrt(np.mean(np.sum((res.raw - truth) ** 2, axis=1)))
    smooth_rms = np.sqrt(np.mean(np.sum((res.smoothed - truth) ** 2, axis=1)))
    assert smooth_rms < 0.5 * raw_rms  # measured 3.2 mm vs 9.1 mm


def test_sample_file_is_what_the_generator_writes(tmp_path):
    out = sample.write_sample(tmp_path / "again.csv")
    assert out.read_text() == sample.SAMPLE_PATH.read_text()
    assert sample.main(["--out", str(tmp_path / "cli.csv")]) == 0


# --------------------------------------------------------------------------------------------
# CSV layouts
# --------------------------------------------------------------------------------------------


def test_layouts_agree():
    pts = camera_circle()
    a = load_wrist_csv(csv_text(pts))
    b = load_wrist_csv(csv_text(pts, header="x,y,z"))
    c = load_wrist_csv(csv_text(pts, header=None))  # no header, t,x,y,z
    d = load_wrist_csv(csv_text(pts, header=None).replace(",", "\t"))
    e = load_wrist_csv(csv_text(pts * 1000, header="t,wrist_x [mm],wrist_y [mm],wrist_z [mm]"),
                       units="mm")  # fmt: skip
    for other in (b, c, d, e):
        np.testing.assert_allclose(other, a, atol=1e-5)
    np.testing.assert_allclose(a, pts, atol=1e-5)


def test_columns_extra_and_chosen():
    pts = camera_circle()
    lines = ["frame,vis,px,py,pz,t_ms"]
    lines += [f"{k},0.9,{p[0]},{p[1]},{p[2]},{k * 33.3}" for k, p in enumerate(pts)]
    text = "\n".join(lines)
    w = read_wrist_csv(text, columns=["t_ms", "px", "py", "pz"])
    np.testing.assert_allclose(w.points, pts)
    np.testing.assert_allclose(w.time[1], 0.0333)
    np.testing.assert_allclose(load_wrist_csv(text, columns=[2, 3, 4]), pts)


def test_comments_blank_lines_and_bytes():
    text = "# a comment\n\n" + csv_text(camera_circle()) + "\n# trailing\n"
    assert load_wrist_csv(text.encode()).shape == (300, 3)
    assert load_wrist_csv("\ufeff" + text).shape == (300, 3)


# --------------------------------------------------------------------------------------------
# CSV bad input: the message names the problem and where
# --------------------------------------------------------------------------------------------


def _bad(text: str, pattern: str, **kw) -> None:
    with pytest.raises(PnfError, match=pattern):
        load_wrist_csv(text, **kw)


def test_bad_text_in_a_number_cell():
    lines = csv_text(camera_circle()).splitlines()
    lines[8] = "0.2333,0.1,abc,1.9"
    _bad("\n".join(lines), r"line 9, column 'y': 'abc' is not a number")


def test_bad_nan_and_empty():
    lines = csv_text(camera_circle()).splitlines()
    lines[5] = "0.1333,nan,0.2,1.9"
    _bad("\n".join(lines), r"line 6, column 'x': value is NaN")
    lines[5] = "0.1333,0.1,,1.9"
    _bad("\n".join(lines), r"line 6, column 'y': empty value")
    lines[5] = "0.1333,0.1,0.2,inf"
    _bad("\n".join(lines), r"line 6, column 'z': value is infinite")


def test_bad_too_few_points():
    _bad(csv_text(camera_circle()[:12]), r"only 12 data row\(s\); at least 20 wrist positions")


def test_bad_wrong_column_count():
    _bad(
        csv_text(camera_circle(), header=None).replace("\n", ",1\n"), r"wrong column count.*5 value"
    )
    lines = csv_text(camera_circle()).splitlines()
    lines[30] = "1.0,0.1,0.2"
    _bad("\n".join(lines), r"wrong column count: line 31 has 3 value\(s\), the header has 4")
    _bad("a,b,c\n" + csv_text(camera_circle(), header=None), r"no x column in the header")


def test_bad_millimetres_declared_as_metres():
    text = csv_text(camera_circle() * 1000)
    _bad(text, r"implausible for wrist positions in metres; this looks like millimetres.*'mm'")
    assert load_wrist_csv(text, units="mm").shape == (300, 3)
    _bad(csv_text(camera_circle()), r"moves only .* mm; this looks like metres.*'m'", units="mm")


def test_bad_time_not_increasing():
    lines = csv_text(camera_circle()).splitlines()
    lines[11] = "0.4000" + lines[11][6:]
    lines[12] = "0.2000" + lines[12][6:]
    _bad("\n".join(lines), r"time does not increase: line 13 has t=0.2000 after 0.4000 on line 12")


def test_bad_points_outside_workspace():
    far = (circle(centre=(0.95, 0.0, 0.35)) - TF.t) @ TF.R
    with pytest.raises(PnfError, match=r"upload\.csv: the path leaves the robot workspace.*"
                       r"allowed 0\.25-0\.85 m"):  # fmt: skip
        pnf_path_from_file(csv_text(far).encode(), TF, name="upload.csv")
    low = (circle(centre=(0.5, 0.0, 0.1)) - TF.t) @ TF.R
    with pytest.raises(PnfError, match=r"below the floor 0\.05 m"):
        pnf_path_from_file(csv_text(low), TF)


def test_bad_files():
    with pytest.raises(PnfError, match="cannot read"):
        load_wrist_csv("no_such_file.csv")
    with pytest.raises(PnfError, match="not a UTF-8 text file"):
        load_wrist_csv(b"\xff\xfe\x00\x81" * 40)
    with pytest.raises(PnfError, match="empty"):
        load_wrist_csv(b"\n# nothing\n")


# --------------------------------------------------------------------------------------------
# Other separators and decimal marks (spreadsheet exports), and malformed files on disk
# --------------------------------------------------------------------------------------------


def spreadsheet_text(points: np.ndarray, sep: str, decimal: str, header: bool = True) -> str:
    """t,x,y,z rows as a spreadsheet in another locale writes them, e.g. '0,0333;0,1725;...'."""
    lines = [sep.join("txyz")] if header else []
    for k, p in enumerate(points):
        lines.append(sep.join(f"{v:.5f}".replace(".", decimal) for v in (k / 30, *p)))
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    "sep, decimal, header",
    [(";", ",", True), (";", ",", False), (";", ".", True), ("\t", ",", True),
     ("\t", ",", False), (" ", ",", False), (" ", ",", True)],
)  # fmt: skip
def test_other_separators_and_decimal_commas_are_read(tmp_path, sep, decimal, header):
    pts = camera_circle()
    f = tmp_path / "export.csv"
    f.write_text(spreadsheet_text(pts, sep, decimal, header))
    w = read_wrist_csv(f)
    np.testing.assert_allclose(w.points, pts, atol=1e-5)
    np.testing.assert_allclose(w.time[:3], [0.0, 1 / 30, 2 / 30], atol=1e-5)
    assert w.columns == ("t", "x", "y", "z") if header else w.columns[0] == "t"


def test_stray_white_space_does_not_change_the_separator(tmp_path):
    pts = camera_circle()
    f = tmp_path / "padded.csv"
    f.write_text("\n".join("\t" + ln + " \t" for ln in csv_text(pts).splitlines()) + "\n")
    np.testing.assert_allclose(load_wrist_csv(f), pts, atol=1e-5)


def test_quoted_decimal_commas_in_a_comma_file(tmp_path):
    pts = camera_circle()
    lines = ["t,x,y,z"] + [
        ",".join(f'"{v:.5f}"'.replace(".", ",") for v in (k / 30, *p)) for k, p in enumerate(pts)
    ]
    f = tmp_path / "quoted.csv"
    f.write_text("\n".join(lines) + "\n")
    np.testing.assert_allclose(load_wrist_csv(f), pts, atol=1e-5)


def _bad_file(tmp_path, text: str, pattern: str, name: str = "wrist.csv", **kw) -> str:
    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(PnfError, match=pattern) as info:
        load_wrist_csv(f, **kw)
    assert str(info.value).startswith(str(f)), str(info.value)
    return str(info.value)


def test_bad_decimal_commas_in_a_comma_separated_file(tmp_path):
    text = spreadsheet_text(camera_circle(), ",", ",")
    _bad_file(
        tmp_path, text,
        r"wrong column count: line 2 has \d+ value\(s\), the header has 4; line 1 separates its "
        r"columns with ',': if the numbers use ',' as their decimal mark, separate the columns "
        r"with ';' or tabs",
    )  # fmt: skip
    _bad_file(
        tmp_path, spreadsheet_text(camera_circle(), ",", ",", header=False),
        r"line 1 has \d+ value\(s\); a wrist CSV without a header has 3 columns .*decimal mark",
    )  # fmt: skip


def test_bad_mixed_decimal_marks(tmp_path):
    lines = spreadsheet_text(camera_circle(), ";", ",").splitlines()
    lines[7] = lines[7].replace(",", ".")
    _bad_file(
        tmp_path,
        "\n".join(lines),
        r"mixed decimal marks: line 2 has '0,00000', line 8 has '0\.20000'; write every number "
        r"with the same decimal mark",
    )


def test_bad_one_line_with_another_separator(tmp_path):
    lines = csv_text(camera_circle()).splitlines()
    lines[9] = lines[9].replace(",", ";")
    _bad_file(
        tmp_path,
        "\n".join(lines),
        r"wrong column count: line 10 has 1 value\(s\), the header has 4; line 1 separates its "
        r"columns with ',', but this line holds ';': separate every line alike",
    )


def test_bad_unknown_separator(tmp_path):
    text = csv_text(camera_circle()).replace(",", "|")
    _bad_file(
        tmp_path, text,
        r"no x column in the header \(line 1: t\|x\|y\|z; line 1 is one column: no separator",
    )  # fmt: skip
    _bad_file(
        tmp_path, csv_text(camera_circle(), header=None).replace(",", "|"),
        r"line 1 holds numbers but not in columns this reader can split .*'0\.0000\|",
    )  # fmt: skip


def test_bad_header_missing_a_column(tmp_path):
    text = csv_text(camera_circle()).replace("t,x,y,z", "t,x,y", 1)
    _bad_file(
        tmp_path, text,
        r"no z column in the header \(line 1: t, x, y; line 1 separates its columns with ','\); "
        r"name the file.s columns t,x,y,z or x,y,z",
    )  # fmt: skip


def test_bad_text_cell_on_disk(tmp_path):
    lines = csv_text(camera_circle()).splitlines()
    lines[4] = lines[4].rsplit(",", 1)[0] + ",far"
    _bad_file(
        tmp_path,
        "\n".join(lines),
        r"line 5, column 'z': 'far' is not a number; expected a position in millimetres",
        units="mm",
    )
    lines = csv_text(camera_circle()).splitlines()
    lines[4] = "soon" + lines[4][6:]
    _bad_file(tmp_path, "\n".join(lines), r"line 5, column 't': 'soon' .*a time in seconds")
    lines = spreadsheet_text(camera_circle(), ";", ",").splitlines()
    lines[4] = lines[4].rsplit(";", 1)[0] + ";1.900,5"
    _bad_file(tmp_path, "\n".join(lines), r"'1\.900,5' is not a number \(write numbers without "
              r"thousands separators")  # fmt: skip


def test_bad_empty_and_header_only_files(tmp_path):
    _bad_file(tmp_path, "", r"no data \(the file is empty or holds only comments\)")
    _bad_file(tmp_path, "# exported 2024-05-01\n\n", r"no data")
    _bad_file(
        tmp_path,
        "# right wrist\nt;x;y;z\n",
        r"only a header \(line 2\), no data rows; at least 20 wrist positions are needed",
    )


def test_cli_csv_reads_a_spreadsheet_export(tmp_path, capsys):
    f = tmp_path / "export.csv"
    f.write_text(spreadsheet_text(camera_circle(), ";", ","))
    out = tmp_path / "eu.yaml"
    assert _cli("csv", str(f), "--transform", "2.3,0,0.64,-100,0,90", "--out", str(out)) == 0
    np.testing.assert_allclose(load_path_file(out).points[0], circle()[0], atol=0.01)
    capsys.readouterr()
    f.write_text(spreadsheet_text(camera_circle(), ",", ","))
    assert _cli("csv", str(f), "--transform", "2.3,0,0.64,-100,0,90") == 2
    err = capsys.readouterr().err
    assert str(f) in err and "decimal mark" in err and "Traceback" not in err


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=400))
def test_parser_never_crashes_on_text(text):
    """Whatever the bytes, the parser returns finite (n, 3) metres or raises PnfError."""
    for src in (text.encode("utf-8"), text + "\n"):
        try:
            pts = load_wrist_csv(src, min_points=1)
        except PnfError:
            continue
        assert pts.ndim == 2 and pts.shape[1] == 3 and np.all(np.isfinite(pts))


numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6),
    st.sampled_from(["", "x", "1e400", "-0", "nan", " 1.5 ", "1,5"]),
)  # fmt: skip


@settings(max_examples=200, deadline=None)
@given(st.lists(st.lists(numbers, min_size=1, max_size=5), min_size=0, max_size=40),
       st.sampled_from(["m", "cm", "mm"]), st.booleans())  # fmt: skip
def test_parser_never_crashes_on_tables(rows, units, header):
    lines = ["t,x,y,z"] if header else []
    lines += [",".join(str(c) for c in r) for r in rows]
    try:
        pts = load_wrist_csv(("\n".join(lines) + "\n").encode(), units=units, min_points=1)
    except PnfError:
        return
    assert np.all(np.isfinite(pts)) and np.max(np.abs(pts)) <= 5.0


# --------------------------------------------------------------------------------------------
# Transform, smoothing, resampling, validation
# --------------------------------------------------------------------------------------------


def test_transform_forms_agree():
    a = CameraTransform.from_xyz_rpy([2.3, 0.0, 0.64], [-100, 0, 90], degrees=True)
    b = CameraTransform.parse("2.3,0,0.64,-100,0,90")
    c = CameraTransform.from_matrix(a.matrix())
    q = __import__("scipy.spatial.transform", fromlist=["Rotation"]).Rotation.from_matrix(a.R)
    d = CameraTransform.parse({"xyz": [2.3, 0, 0.64], "quat": q.as_quat().tolist()})
    e = CameraTransform.parse(",".join(str(v) for v in a.matrix().ravel()))
    for other in (b, c, d, e):
        np.testing.assert_allclose(other.matrix(), a.matrix(), atol=1e-9)
    # the sample camera looks along -x (back at the robot), tilted 10 degrees down
    np.testing.assert_allclose(a.R[:, 2], [-np.cos(np.radians(10)), 0, -np.sin(np.radians(10))],
                               atol=1e-12)  # fmt: skip
    p = np.array([[0.1, -0.2, 1.9]])
    np.testing.assert_allclose(a.apply(p), p @ a.R.T + a.t)


def test_transform_file(tmp_path):
    f = tmp_path / "cam.yaml"
    f.write_text("transform:\n  xyz: [2.3, 0.0, 0.64]\n  rpy_deg: [-100, 0, 90]\n")
    np.testing.assert_allclose(CameraTransform.parse(str(f)).matrix(), TF.matrix())


def test_transform_bad():
    with pytest.raises(PnfError, match="not orthonormal"):
        CameraTransform.from_matrix([[1, 0, 0, 0], [0, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    with pytest.raises(PnfError, match="reflection"):
        CameraTransform.from_matrix(np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(PnfError, match="last row"):
        CameraTransform.from_matrix(np.ones((4, 4)))
    with pytest.raises(PnfError, match="not a unit quaternion"):
        CameraTransform.from_xyz_quat([0, 0, 0], [0, 0, 0, 2])
    with pytest.raises(PnfError, match="5 numbers"):
        CameraTransform.parse("1,2,3,4,5")
    with pytest.raises(PnfError, match="unknown keys"):
        CameraTransform.parse({"position": [1, 2, 3]})
    with pytest.raises(PnfError, match="cannot read"):
        CameraTransform.parse("missing_transform.yaml")


def test_smoothing_params_validated():
    with pytest.raises(PnfError, match="must be odd"):
        SmoothingParams.make(30, 3)
    with pytest.raises(PnfError, match="must be below the window"):
        SmoothingParams.make(5, 5)
    with pytest.raises(PnfError, match="window"):
        SmoothingParams.make(1, 0)
    with pytest.raises(PnfError, match=r"longer than the recording \(25 samples\).*at most 25"):
        build_pnf_path(circle(25), smoothing=SmoothingParams.make(31, 3))


def test_smoothing_reduces_noise_and_keeps_shape():
    rng = np.random.default_rng(0)
    clean = circle()
    res = build_pnf_path(clean + rng.normal(0, 0.004, clean.shape))
    r = np.linalg.norm(res.resampled - [0.5, 0.0, 0.35], axis=1)
    assert abs(r.mean() - 0.15) < 0.002 and r.std() < 0.0015
    assert res.report.residual_rms == pytest.approx(0.004 * np.sqrt(3), rel=0.25)


def test_resampling_is_equally_spaced_and_closed():
    th = np.linspace(0, 2 * np.pi, 97, endpoint=False) ** 1.3 / (2 * np.pi) ** 0.3  # uneven
    pts = np.column_stack([0.5 + 0 * th, 0.1 * np.cos(th), 0.3 + 0.1 * np.sin(th)])
    out = resample_closed(pts, 64)
    ring = np.vstack([out, out[:1]])
    steps = np.linalg.norm(np.diff(ring, axis=0), axis=1)
    assert steps.max() / steps.min() < 1.01  # closing step like the others
    assert steps.sum() == pytest.approx(2 * np.pi * 0.1, rel=1e-3)
    np.testing.assert_allclose(out[0], pts[0])


def test_open_recording_is_closed_with_a_warning():
    th = np.linspace(0, 1.6 * np.pi, 200)  # stops 0.8 pi short of a full circle
    pts = np.column_stack([0.5 + 0 * th, 0.15 * np.cos(th), 0.35 + 0.15 * np.sin(th)])
    res = build_pnf_path(pts)
    assert res.report.closing_gap > 0.1 and "interp" in res.report.smoothing
    assert any("bent toward the start" in w for w in res.report.warnings)
    ring = np.vstack([res.resampled, res.resampled[:1]])
    steps = np.linalg.norm(np.diff(ring, axis=0), axis=1)
    assert steps.max() / steps.min() < 1.05
    # the turn at the joint is gentle: no direction change sharper than 25 degrees per step
    d = np.diff(ring, axis=0)
    cosang = np.sum(d[1:] * d[:-1], axis=1) / np.prod(np.linalg.norm([d[1:], d[:-1]], axis=2), 0)
    assert np.degrees(np.arccos(np.clip(cosang, -1, 1))).max() < 25


def test_validation_jumps_spacing_and_length():
    pts = circle()
    pts[100] += [0.0, 0.3, 0.0]
    with pytest.raises(
        PnfError, match=r"jumps 0\.3\d\d m from sample (99|100) to sample (100|101)"
    ):
        build_pnf_path(pts)
    with pytest.raises(PnfError, match=r"use at least \d+ points"):
        build_pnf_path(circle(), resample_n=20)
    with pytest.raises(PnfError, match="only .* mm long"):
        build_pnf_path(circle(r=0.005))
    bad = circle()
    bad[3, 1] = np.nan
    with pytest.raises(PnfError, match="sample 3 is not finite"):
        build_pnf_path(bad)
    with pytest.raises(PnfError, match=r"expected an \(n, 3\) array"):
        build_pnf_path(np.zeros((50, 2)))


def test_placement_scales_and_moves():
    place = Placement.make(scale=0.5, target_center=(0.5, 0.1, 0.4))
    res = build_pnf_path(circle(centre=(0.0, 0.0, 0.0), r=0.3), placement=place)
    np.testing.assert_allclose(res.report.center, (0.5, 0.1, 0.4), atol=1e-3)
    assert res.report.bbox_max[1] - res.report.bbox_min[1] == pytest.approx(0.3, abs=2e-3)
    res = build_pnf_path(circle(r=0.1), placement=Placement.make(fit_extent=0.3))
    assert res.report.scale == pytest.approx(1.5, rel=1e-2)
    with pytest.raises(PnfError, match="either scale or fit_extent"):
        Placement.make(scale=2.0, fit_extent=0.3)


def test_path_file_round_trip(tmp_path):
    res = pnf_path_from_file(sample.SAMPLE_PATH, sample.SAMPLE_TRANSFORM)
    out = save_path_file(res, tmp_path / "sub" / "pnf.yaml")
    pp = load_path_file(out)
    np.testing.assert_allclose(pp.points, res.resampled, atol=1e-5)
    assert pp.source == res.path.source
    doc = yaml.safe_load(out.read_text())
    assert doc["provenance"]["inputs"][0]["file"] == "pnf_d2_wrist.csv"
    assert doc["provenance"]["parameters"]["transform"]["rpy_deg"] == [-100.0, 0.0, 90.0]
    assert doc["provenance"]["report"]["n_points"] == 200
    with pytest.raises(PnfError, match="outside the workspace"):
        load_path_file(out, Workspace(max_radius=0.52))


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def _cli(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="phri")
    sub = parser.add_subparsers(dest="command", required=True)
    pnf_cmd.add_parser(sub)
    return pnf_cmd.run(parser.parse_args(["pnf", *argv]))


def test_cli_csv_writes_path(tmp_path, capsys):
    out = tmp_path / "pnf_d2.yaml"
    code = _cli("csv", str(sample.SAMPLE_PATH), "--transform", "2.3,0,0.64,-100,0,90",
                "--window", "41", "--points", "150", "--out", str(out))  # fmt: skip
    printed = capsys.readouterr().out
    assert code == 0
    assert "savgol window 41 order 3" in printed and "150 points" in printed
    assert len(load_path_file(out).points) == 150
    assert yaml.safe_load(out.read_text())["provenance"]["tool"] == "phri pnf csv"


def test_cli_csv_bad_input_exit_2(tmp_path, capsys):
    f = tmp_path / "mm.csv"
    f.write_text(csv_text(camera_circle() * 1000))
    out = tmp_path / "never.yaml"
    assert _cli("csv", str(f), "--out", str(out)) == 2
    err = capsys.readouterr().err
    assert "looks like millimetres" in err and "mm.csv" in err and "Traceback" not in err
    assert not out.exists()
    assert _cli("csv", str(f), "--units", "mm", "--window", "8") == 2
    assert "must be odd" in capsys.readouterr().err
