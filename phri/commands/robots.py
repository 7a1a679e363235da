"""`phri robots`: the arms `--robot` can name, and where each model comes from."""

from __future__ import annotations

import argparse

from data.config import ConfigError

from .common import fail


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    p = subparsers.add_parser(
        "robots",
        help="list the arms --robot can name and where their models come from",
        description="List the shipped robot descriptions (controller/robots/*.yaml): name, "
        "joints, model source. With --check, also build each model (MuJoCo and Pinocchio) and "
        "report its home point, or why it cannot be loaded.",
    )
    p.add_argument("--check", action="store_true", help="build every model and show its home point")
    p.add_argument("robot", nargs="?", help="show one robot (a name or a description file)")


def run(args: argparse.Namespace) -> int:
    """Print the table; exit code 2 when a named robot cannot be loaded."""
    from controller.arms import load_description, load_robot, model_origin, robot_table

    if args.robot:
        try:
            desc, path = load_description(args.robot)
            arm = load_robot(args.robot)
            kin = arm.kinematics()
        except ConfigError as exc:
            return fail(str(exc))
        print(f"{desc.name}: {desc.description}")
        print(f"  file: {path}")
        print(f"  model: {model_origin(desc, path)}")
        print(f"  joints: {kin.nq} ({', '.join(kin.joint_names)})")
        print(
            f"  home: {list(desc.home)}; home point {tuple(round(c, 3) for c in arm.home_point())}"
        )
        print(f"  safety: |f| < {desc.max_force:g} N, speed < {desc.max_speed:g} m/s")
        return 0
    rows = robot_table()
    width = max(len(r["name"]) for r in rows)
    for row in rows:
        line = f"{row['name']:<{width}}  {row['joints']} joints  {row['model']}"
        if args.check:
            try:
                home = load_robot(row["name"]).home_point()
                line += f"  home point {tuple(round(c, 3) for c in home)}"
            except ConfigError as exc:
                line += f"  cannot load: {exc}"
        print(line)
        print(f"{'':<{width}}  {row['description']}")
    print("\nA lab's own arm: write a description file (README.md, 'Any arm') and pass its path.")
    return 0
