"""`phri controller`: the headless 100 Hz controller process on Zenoh.

Runs the control loop against the in-process MuJoCo arm (default) or a remote driver
(`--plant zenoh`, the keys of controller/DRIVER.md), publishes state every tick and serves the
commands of data.wire.commands.COMMAND_REQUESTS until SIGINT/SIGTERM (or --duration).
"""

from __future__ import annotations

import argparse
import logging
import sys
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

from data.config import STRATEGY_NAMES, ConfigError, load_model, validate_model

if TYPE_CHECKING:
    from data.payload import PayloadFit

from .common import (
    add_process_options,
    add_trial_options,
    catch_stop_signals,
    fail,
    open_rig_session,
    place_and_check,
    protocol_from_args,
    robot_from_args,
    run_until_signal,
    setup_logging,
    strategy_from_args,
)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    p = subparsers.add_parser(
        "controller",
        help="run the headless 100 Hz controller on Zenoh",
        description="Run the control loop at 100 Hz against a plant and serve it over Zenoh: "
        "state on phri/@v1/<rig>/controller/state every tick, commands as queryables on "
        "controller/cmd/<name>, a liveliness token on controller/alive. Default network: peer "
        "on tcp/127.0.0.1:7447, multicast off.",
    )
    add_controller_arguments(p)


def add_controller_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `phri controller` (also used by other commands that embed it)."""
    from data.wire.session import add_zenoh_arguments

    p.add_argument(
        "--plant",
        choices=("mujoco", "zenoh"),
        default="mujoco",
        help="mujoco: simulate the arm in-process (default); zenoh: drive a remote driver",
    )
    p.add_argument(
        "--strategy", default="fla", help=f"initial strategy: {', '.join(STRATEGY_NAMES)}"
    )
    p.add_argument(
        "--subject",
        default=None,
        help="initial force source: this virtual subject (default: none; the console sets it)",
    )
    p.add_argument(
        "--no-console-watchdog",
        action="store_true",
        help="let trials run without the console's presence (scripted, headless use)",
    )
    p.add_argument("--safety", default=None, metavar="FILE", help="safety limits YAML/JSON file")
    p.add_argument(
        "--plant-wait",
        type=float,
        default=10.0,
        help="--plant zenoh: seconds to wait for the driver's first state (default 10)",
    )
    p.add_argument(
        "--payload",
        metavar="FILE",
        help="the handle's payload fit stored with the rig (JSON): loaded when it exists, "
        "written by the identify_payload command (docs/sensors.md)",
    )
    p.add_argument(
        "--ft-cutoff",
        type=float,
        default=None,
        metavar="HZ",
        help="low-pass the F/T wrench at this cut-off (2nd-order Butterworth; default: "
        "unfiltered); the dashboard's Rig check tab sets it too",
    )
    add_process_options(p, "loop thread")
    add_trial_options(p)
    add_zenoh_arguments(p)


def _store_payload(path: Path, fit: PayloadFit) -> None:
    """Write a new payload fit with the rig; a failure is logged (the fit stays in use)."""
    from data.payload import save_payload

    try:
        save_payload(fit, path)
    except OSError as exc:
        logging.getLogger("phri.controller").error("cannot store the payload in %s: %s", path, exc)


def run(args: argparse.Namespace) -> int:
    """Run until interrupted; exit code 2 on bad input, 1 when the plant cannot be reached."""
    setup_logging(args.log_level)
    from pydantic import ValidationError

    from controller.loop import ControlLoop
    from controller.node import ControllerNode
    from controller.periodic import REALTIME_PRIORITY
    from controller.safety import SafetyLimits, SafetyMonitor
    from controller.strategies import make_strategy
    from controller.subject import VirtualSubject, load_subjects
    from data.config import LoopConfig
    from data.payload import load_payload
    from data.wire.session import ZenohSessionError

    try:
        strategy_cfg = strategy_from_args(args.strategy, args.set)
        protocol = protocol_from_args(args)
        subjects = load_subjects(args.subjects)
        subject = subjects.get(args.subject) if args.subject else None
        arm = robot_from_args(args)
        protocol = place_and_check(protocol, arm)
        limits = (
            load_model(SafetyLimits, args.safety)
            if args.safety
            else SafetyLimits(
                max_force=arm.description.max_force, max_speed=arm.description.max_speed
            )
        )
        if args.no_console_watchdog:
            limits = limits.model_copy(update={"console_watchdog": False})
        payload = (
            load_payload(args.payload) if args.payload and Path(args.payload).exists() else None
        )
        config = validate_model(LoopConfig, {"ft_cutoff_hz": args.ft_cutoff}, "--ft-cutoff")
    except (ConfigError, ValueError, ValidationError) as exc:
        return fail(str(exc))

    stop = catch_stop_signals()
    try:
        session, keys = open_rig_session(args, "controller")
    except (ZenohSessionError, ValueError, ValidationError) as exc:
        return fail(str(exc))
    log = logging.getLogger("phri.controller")
    plant = None
    node = None
    try:
        kin = arm.kinematics()
        if args.plant == "zenoh":
            from controller.zenoh_plant import PlantError, ZenohPlant

            plant = ZenohPlant(session, keys, kin.nq, wait=args.plant_wait)
            try:
                info = plant.connect(args.plant_wait, arm.name)
            except PlantError as exc:
                print(f"phri: error: {exc} (is the driver of rig {keys.rig} up?)", file=sys.stderr)
                return 1
            if info is None:
                log.info("driver of rig %s: state arriving; it serves no driver/info", keys.rig)
            else:
                log.info(
                    "driver %r of rig %s: %s, %d joints at %g Hz, %s, %s F/T sensor",
                    info.name,
                    info.robot or "arm not named",
                    keys.rig,
                    info.dof,
                    info.rate_hz,
                    "simulated" if info.simulated else "real arm",
                    "with" if info.has_ft else "without",
                )
        else:
            plant = arm.plant(ft_noise_std=args.ft_noise)
        source = VirtualSubject(subject, protocol) if subject is not None else None
        geometry = arm.geometry(kin)
        loop = ControlLoop(
            plant,
            kin,
            make_strategy(strategy_cfg),
            protocol,
            config,
            force_source=source,
            link_frames=geometry.link_names,
        )
        if args.payload:
            loop.payload = payload
            loop.on_payload = partial(_store_payload, Path(args.payload))
            if payload is not None:
                log.info("payload from %s: %.3f kg", args.payload, payload.mass)
        loop.reset()
        safety = SafetyMonitor(limits, kin.q_lower, kin.q_upper, protocol.workspace, config.dt)
        node = ControllerNode(
            session,
            keys,
            loop,
            plant_kind=args.plant,
            safety=safety,
            subjects=subjects,
            subject_factory=VirtualSubject,
            strategy_name=strategy_cfg.name,
            force_source_name=f"subject:{subject.name}" if subject else "none",
            subject_params=subject,
            realtime_priority=0 if args.no_realtime else REALTIME_PRIORITY,
            robot_model=arm.mjcf,
            placement=arm.placement(),
            robot_description=arm.description.model_dump_json(),
            robot_geometry=geometry,
        )
        node.start()
        log.info(
            "controller up: %s, rig %s, plant %s, strategy %s, protocol %s; state on %s, "
            "commands on %s",
            arm.name,
            keys.rig,
            args.plant,
            strategy_cfg.name,
            protocol.name,
            keys.state,
            keys.cmd_wildcard,
        )
        if not run_until_signal(stop, args.duration, lambda: node.alive):
            log.error("loop thread ended: %s", node.error)
            return 1
        stats = node.ticker.stats()
        log.info(
            "controller down: %d ticks, %d overruns, %d missed, jitter p99 %.2f ms",
            stats.ticks,
            stats.overruns,
            stats.missed,
            stats.jitter_p99 * 1e3,
        )
        return 0
    finally:
        if node is not None:
            node.close()
        if plant is not None:
            try:
                plant.close()
            except Exception:
                pass
        session.close()
