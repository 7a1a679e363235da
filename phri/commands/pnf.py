"""`phri pnf`: build a PNF reference path file from a wrist CSV, landmark files or videos.

    phri pnf csv WRIST.csv --transform SPEC --units m --window 31 --points 200 --out P.yaml
    phri pnf import CAM1.csv [CAM2.json] --calib stereo.yaml --arm right --out P.yaml
    phri pnf video --model pose.task CAM1.mp4 [CAM2.mp4] --calib stereo.yaml --out P.yaml

Each prints its steps and a summary; bad input prints one clear error and exits with code 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from data.config import ConfigError
from protocols.pnf.build import PnfResult, pnf_path_from_file
from protocols.pnf.path_file import save_path_file
from protocols.pnf.settings import (
    DEFAULT_MAX_JUMP,
    DEFAULT_ORDER,
    DEFAULT_POINTS,
    DEFAULT_WINDOW,
    CameraTransform,
    Placement,
    PnfError,
    SmoothingParams,
)

TRANSFORM_HELP = (
    "camera -> robot base transform: a YAML/JSON file (matrix: 4x4 | xyz + rpy_deg | xyz + "
    "quat), or 'x,y,z,roll,pitch,yaw' (m, degrees), 'x,y,z,qx,qy,qz,qw', or 16 numbers (4x4 "
    "row-major); default: identity (points already in the base frame)"
)


def _vec3(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in text.replace(";", ",").split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected x,y,z in metres") from None
    if len(vals) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: expected 3 numbers x,y,z")
    return vals  # type: ignore[return-value]


def size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().replace(",", "x").split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected WIDTHxHEIGHT, e.g. 1280x720"
        ) from None
    return w, h


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--transform", default=None, help=TRANSFORM_HELP)
    p.add_argument(
        "--window", type=int, default=DEFAULT_WINDOW, help="Savitzky-Golay window [samples, odd]"
    )
    p.add_argument(
        "--order", type=int, default=DEFAULT_ORDER, help="Savitzky-Golay polynomial order"
    )
    p.add_argument(
        "--points", type=int, default=DEFAULT_POINTS, help="points of the resampled path"
    )
    p.add_argument("--scale", type=float, default=1.0, help="scale the motion about its centre")
    p.add_argument(
        "--fit", type=float, default=None, metavar="M", help="scale to this largest extent [m]"
    )
    p.add_argument(
        "--center",
        type=_vec3,
        default=None,
        metavar="X,Y,Z",
        help="move the path centre here [m, base frame]",
    )
    p.add_argument(
        "--max-jump",
        type=float,
        default=DEFAULT_MAX_JUMP,
        help="largest step between raw samples [m]",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="path file to write (YAML); none: check only"
    )


def _landmark_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--calib",
        default=None,
        help="stereo calibration (K1 D1 K2 D2 R T image_size) or one camera's (K D image_size), "
        "OpenCV YAML/JSON",
    )
    p.add_argument("--arm", choices=("left", "right"), default="right", help="which arm's wrist")
    p.add_argument(
        "--visibility",
        type=float,
        default=0.5,
        help="drop frames whose wrist or hip visibility is below this",
    )
    p.add_argument(
        "--max-reprojection",
        type=float,
        default=10.0,
        help="drop triangulated frames whose reprojection error exceeds this [px]",
    )


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register `phri pnf` and its subcommands csv, import, video."""
    p = subparsers.add_parser(
        "pnf",
        help="build a PNF reference path from recorded wrist positions or pose landmarks",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="pnf_command", required=True, metavar="{csv,import,video}")

    c = sub.add_parser("csv", help="wrist positions CSV (camera frame) -> path file")
    c.add_argument(
        "wrist_csv", type=Path, help="CSV with t,x,y,z or x,y,z (see protocols/paths/README.md)"
    )
    c.add_argument("--units", choices=("m", "cm", "mm"), default="m", help="units of x, y, z")
    c.add_argument(
        "--columns",
        default=None,
        help="columns to use, e.g. 't,x,y,z' or 'wrist_x,wrist_y,wrist_z'",
    )
    _common(c)

    i = sub.add_parser("import", help="MediaPipe Pose landmark file(s) -> path file")
    i.add_argument(
        "landmarks",
        nargs="+",
        type=Path,
        help="one file (world coords, or with depth) or two (stereo, camera 1 first)",
    )
    i.add_argument(
        "--depth",
        type=Path,
        default=None,
        help="depth CSV (frame|timestamp_ms, landmark, depth [m])",
    )
    i.add_argument(
        "--coords",
        choices=("image", "pixel", "world"),
        default=None,
        help="what x, y, z are (default: the file's, else image)",
    )
    i.add_argument(
        "--fps", type=float, default=None, help="frame rate when the files only number frames"
    )
    i.add_argument(
        "--image-size",
        type=size,
        default=None,
        metavar="WxH",
        help="size of the recorded images, checked against the calibration",
    )
    _landmark_options(i)
    _common(i)

    v = sub.add_parser(
        "video",
        help="run MediaPipe's pose landmarker on video(s) -> path file (needs mediapipe; untested)",
    )
    v.add_argument(
        "--model", type=Path, required=True, help="MediaPipe pose landmarker .task model file"
    )
    v.add_argument(
        "videos",
        nargs="+",
        type=Path,
        help="one video (world coords) or two (stereo, camera 1 first)",
    )
    _landmark_options(v)
    _common(v)


# Each subcommand turns its inputs into a builder (a function returning a PnfResult) and the
# keyword arguments naming those inputs; _make_path adds the options all three share.
Builder = Callable[..., PnfResult]


def _shared_options(args: argparse.Namespace) -> dict[str, object]:
    """The transform, placement, smoothing, resampling and validation options, checked before
    any input is read (running the pose landmarker on a video takes minutes)."""
    SmoothingParams.make(args.window, args.order)
    return {
        "transform": CameraTransform.parse(args.transform),
        "placement": Placement.make(
            scale=args.scale, fit_extent=args.fit, target_center=args.center
        ),
        "window": args.window,
        "order": args.order,
        "points": args.points,
        "max_jump": args.max_jump,
    }


def _make_path(
    args: argparse.Namespace, build: Builder, inputs: dict[str, object], options: dict[str, object]
) -> int:
    """Build the path, print the summary and write ``--out`` with provenance."""
    result = build(**inputs, **options)
    print(result.report.summary())
    if args.out is None:
        print("path is valid; nothing written (give --out to write the path file)")
        return 0
    out = save_path_file(result, args.out, tool=f"phri pnf {args.pnf_command}")
    print(f"wrote {out} ({len(result.path.points)} points)")
    return 0


def _landmark_inputs(args: argparse.Namespace) -> dict[str, object]:
    return {
        "arm": args.arm,
        "visibility": args.visibility,
        "max_reprojection": args.max_reprojection,
        "tool": args.pnf_command,
    }


def _csv_inputs(args: argparse.Namespace) -> tuple[Builder, dict[str, object]]:
    print(f"reading {args.wrist_csv} ({args.units})")
    columns = None
    if args.columns:
        columns = [int(c) if c.strip().isdigit() else c.strip() for c in args.columns.split(",")]
    return pnf_path_from_file, {"csv_file": args.wrist_csv, "units": args.units, "columns": columns}


def _import_inputs(args: argparse.Namespace) -> tuple[Builder, dict[str, object]]:
    from protocols.pnf.from_landmarks import pnf_path_from_landmarks

    print(f"reading {', '.join(map(str, args.landmarks))}")
    return pnf_path_from_landmarks, {
        "landmark_files": args.landmarks,
        "calibration": args.calib,
        "depth_file": args.depth,
        "coords": args.coords,
        "fps": args.fps,
        "image_size": args.image_size,
        **_landmark_inputs(args),
    }


def _video_inputs(args: argparse.Namespace) -> tuple[Builder, dict[str, object]]:
    from protocols.pnf.calibration import load_calibration
    from protocols.pnf.from_landmarks import landmarks_from_video, pnf_path_from_recordings

    if len(args.videos) > 2:
        raise PnfError(f"give one or two videos, not {len(args.videos)}")
    coords = "image" if len(args.videos) == 2 else "world"
    calib = load_calibration(args.calib) if args.calib else None
    recs = []
    for video in args.videos:
        print(f"running the pose landmarker on {video}")

        def progress(k: int, total: int) -> None:
            if k % 30 == 0 or k == total:
                print(f"\r  frame {k}/{total or '?'}", end="", flush=True)

        recs.append(landmarks_from_video(video, args.model, coords=coords, progress=progress))
        print()
    return pnf_path_from_recordings, {
        "recordings": recs,
        "calibration": calib,
        **_landmark_inputs(args),
    }


def run(args: argparse.Namespace) -> int:
    """Run `phri pnf <csv|import|video>`; 0 on success, 2 on bad input (message on stderr)."""
    inputs = {"csv": _csv_inputs, "import": _import_inputs, "video": _video_inputs}
    try:
        options = _shared_options(args)
        build, source = inputs[args.pnf_command](args)
        return _make_path(args, build, source, options)
    except (PnfError, ConfigError) as exc:
        print(f"\nerror: {exc}", file=sys.stderr)
        return 2
