"""`phri sim-robot`: a simulated arm (--robot, default the Jaco-2) served over the Zenoh driver
keys (controller/DRIVER.md).

Publishes joint state and the raw wrench at 100 Hz, takes joint velocity commands, and lets
`phri controller --plant zenoh` drive it exactly as it would drive a real arm's driver.
"""

from __future__ import annotations

import argparse
import logging

from data.config import ConfigError

from .common import (
    add_process_options,
    add_robot_option,
    catch_stop_signals,
    fail,
    open_rig_session,
    robot_from_args,
    run_until_signal,
    setup_logging,
)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    from data.wire.session import add_zenoh_arguments

    p = subparsers.add_parser(
        "sim-robot",
        help="serve the simulated arm over Zenoh as a robot driver would",
        description="Simulate an arm (--robot, default the Jaco-2) in MuJoCo on its own 100 Hz "
        "clock and serve it on the "
        "driver keys phri/@v1/<rig>/driver/{joint_state,wrench,cmd,...} (see controller/"
        "DRIVER.md). By default it connects to the controller at tcp/127.0.0.1:7447.",
    )
    p.add_argument("--rate", type=float, default=100.0, help="publish/step rate [Hz] (default 100)")
    p.add_argument(
        "--cmd-timeout",
        type=float,
        default=0.1,
        help="a command older than this [s] becomes a stand-still (default 0.1)",
    )
    p.add_argument("--ft-noise", type=float, default=0.0, help="F/T noise std [N] (default 0)")
    p.add_argument("--seed", type=int, default=0, help="F/T noise seed")
    add_robot_option(p)
    add_process_options(p, "simulation thread")
    add_zenoh_arguments(p)


def run(args: argparse.Namespace) -> int:
    """Serve until interrupted; exit code 2 on bad input."""
    setup_logging(args.log_level)
    from pydantic import ValidationError

    from controller.periodic import REALTIME_PRIORITY
    from controller.sim_robot import SimRobotServer
    from data.wire.session import ZenohSessionError

    if not 1.0 <= args.rate <= 1000.0:
        return fail(f"--rate {args.rate} must be within 1-1000 Hz")
    if abs(round(1000.0 / args.rate) - 1000.0 / args.rate) > 1e-6:
        return fail(f"--rate {args.rate}: the period must be a whole number of 1 ms physics steps")
    if args.cmd_timeout <= 0:
        return fail("--cmd-timeout must be > 0 s")
    try:
        arm = robot_from_args(args)
        plant = arm.plant(ft_noise_std=args.ft_noise, seed=args.seed)
        plant.reset(arm.kinematics().q_home)
    except ConfigError as exc:
        return fail(str(exc))
    stop = catch_stop_signals()
    try:
        session, keys = open_rig_session(args, "driver")
    except (ZenohSessionError, ValueError, ValidationError) as exc:
        return fail(str(exc))
    log = logging.getLogger("phri.sim_robot")
    server = None
    try:
        server = SimRobotServer(
            session,
            keys,
            plant,
            rate_hz=args.rate,
            cmd_timeout=args.cmd_timeout,
            realtime_priority=0 if args.no_realtime else REALTIME_PRIORITY,
            robot=arm.name,
        )
        server.start()
        log.info("sim-robot up: %s, rig %s, driver keys under %s", arm.name, keys.rig, keys.driver)
        run_until_signal(stop, args.duration)
        return 0
    finally:
        if server is not None:
            server.close()
        session.close()
