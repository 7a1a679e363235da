"""Options and helpers shared by the simulation and process commands."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from data.config import (
    ConfigError,
    ProtocolConfig,
    StrategyConfig,
    parse_text,
    strategy_with,
)

if TYPE_CHECKING:
    import zenoh

    from controller.arms import Arm
    from controller.runner import Engine
    from data.wire.keys import Keys

SUBJECTS_FILE = (
    Path(__file__).resolve().parents[2] / "protocols" / "subjects" / "virtual_subjects.yaml"
)


def add_engine_options(parser: argparse.ArgumentParser) -> None:
    """--workers, --scheduler, --scheduler-file, --retries: where simulated trials run."""
    parser.add_argument(
        "--workers", type=int, default=0, help="local worker processes (default: all cores)"
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the trials on a Dask cluster, e.g. tcp://lab-server:8786 (default: local pool)",
    )
    parser.add_argument(
        "--scheduler-file", metavar="FILE", help="a Dask scheduler file (instead of --scheduler)"
    )
    parser.add_argument(
        "--retries",
        type=int,
        default=2,
        help="times a trial is run again when its worker dies (default 2)",
    )


def engine_from_args(args: argparse.Namespace) -> Engine:
    """The trial engine the options name; ConfigError on a bad combination."""
    from controller.runner import Engine

    try:
        return Engine.from_options(args.workers, args.scheduler, args.scheduler_file, args.retries)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


class _DeprecatedSpelling(argparse.Action):
    """An option's old spelling: works as the new one for one release, with a warning."""

    def __init__(self, *args: Any, new: str, **kwargs: Any) -> None:
        self.new = new
        super().__init__(*args, **kwargs)

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        print(
            f"phri: warning: {option_string} is deprecated and will be removed in the next "
            f"release; use {self.new}",
            file=sys.stderr,
        )
        setattr(namespace, self.dest, values)


def add_virtual_subjects_option(parser: argparse.ArgumentParser, default: str | None) -> None:
    """--virtual-subjects FILE (the file of virtual subjects; old spelling --subjects)."""
    shown = "protocols/subjects/virtual_subjects.yaml"
    parser.add_argument(
        "--virtual-subjects",
        dest="subjects",
        default=default,
        metavar="FILE",
        help=f"virtual subjects file (default {shown})",
    )
    parser.add_argument(
        "--subjects",
        dest="subjects",
        action=_DeprecatedSpelling,
        new="--virtual-subjects",
        metavar="FILE",
        help="deprecated spelling of --virtual-subjects",
    )


def add_robot_option(parser: argparse.ArgumentParser) -> None:
    """--robot NAME|FILE: the arm (a shipped description, see `phri robots`, or a file)."""
    parser.add_argument(
        "--robot",
        default="jaco2",
        metavar="NAME|FILE",
        help="the arm: a shipped robot (jaco2, panda, gen3, iiwa, xarm7; `phri robots` lists "
        "them) or a robot description YAML file (default jaco2)",
    )


def robot_from_args(args: argparse.Namespace) -> Arm:
    """The arm of --robot; ConfigError (RobotError) says what is wrong."""
    from controller.arms import load_robot

    return load_robot(args.robot)


def place_and_check(protocol: ProtocolConfig, arm: Arm) -> ProtocolConfig:
    """The protocol placed on the arm and checked along its whole path (reach, workspace,
    joint margins); ConfigError naming the first bad point."""
    return arm.placement().place(protocol)


def add_trial_options(parser: argparse.ArgumentParser) -> None:
    """--robot, --protocol, --subjects, --cycles, --set, --ft-noise."""
    add_robot_option(parser)
    parser.add_argument(
        "--protocol",
        default="straight_line",
        help="shipped protocol name or protocol file (default: straight_line)",
    )
    add_virtual_subjects_option(parser, str(SUBJECTS_FILE))
    parser.add_argument(
        "--cycles",
        help="override the protocol's cycles, e.g. assist,assist,resist",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="strategy parameter, e.g. mpva.horizon=20, fuzzy.k_max=250, fixed.stiffness=100 "
        "(repeatable; values are YAML)",
    )
    parser.add_argument(
        "--ft-noise", type=float, default=0.0, help="F/T sensor noise std [N] (default 0)"
    )


def protocol_from_args(args: argparse.Namespace) -> ProtocolConfig:
    """The protocol of --protocol with --cycles applied."""
    from protocols.loader import load_protocol

    protocol = load_protocol(args.protocol)
    if args.cycles:
        cycles = [c.strip() for c in args.cycles.split(",") if c.strip()]
        data = protocol.model_dump(exclude_unset=True)  # a default workspace stays a default
        data["cycles"] = cycles
        try:
            protocol = ProtocolConfig.model_validate(data)
        except ValueError as exc:
            raise ConfigError(f"--cycles {args.cycles!r}: {exc}") from None
    return protocol


def strategy_from_args(name: str, overrides: list[str]) -> StrategyConfig:
    """A strategy config with --set overrides (`group.field=value`)."""
    values: dict[str, object] = {}
    for item in overrides:
        key, sep, value = item.partition("=")
        group, dot, field = key.strip().partition(".")
        if not sep or not dot or group not in ("fixed", "fuzzy", "mpva") or not field:
            raise ConfigError(
                f"--set {item!r}: expected GROUP.FIELD=VALUE with GROUP one of fixed, fuzzy, mpva"
            )
        values[key.strip()] = parse_text(value, "--set")
    return strategy_with(name, values)


def setup_logging(level: str) -> None:
    """Log lines with time, logger and level to stderr at `level` (INFO if unknown)."""
    import logging

    logging.basicConfig(
        level=getattr(logging, str(level).upper(), logging.INFO),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )


def fail(message: str) -> int:
    """Print an error for the user and return exit code 2."""
    print(f"phri: error: {message}", file=sys.stderr)
    return 2


def add_process_options(parser: argparse.ArgumentParser, thread: str) -> None:
    """--duration, --no-realtime and --log-level of a long-running process whose periodic
    thread is `thread` (e.g. 'loop thread'), as `phri controller` and `phri sim-robot` take."""
    parser.add_argument(
        "--duration", type=float, default=0.0, help="exit after this many seconds (0: run on)"
    )
    parser.add_argument(
        "--no-realtime",
        action="store_true",
        help=f"run the {thread} at normal priority (default: SCHED_FIFO where permitted)",
    )
    parser.add_argument("--log-level", default="INFO", help="logging level (default INFO)")


def open_rig_session(args: argparse.Namespace, role: str) -> tuple[zenoh.Session, Keys]:
    """The Zenoh session of the --zenoh-* options for `role` ('controller', 'driver', ...) and
    the keys of --rig. Raises ZenohSessionError, ValueError or ValidationError on bad input."""
    from data.wire.keys import Keys
    from data.wire.session import open_session, settings_from_args

    settings = settings_from_args(args, role)
    keys = Keys(args.rig)
    return open_session(settings), keys


def catch_stop_signals() -> threading.Event:
    """From now on SIGINT and SIGTERM set the returned event instead of killing the process, so
    a stop that comes while the process is still starting up ends it cleanly too."""
    stop = threading.Event()

    def _on_signal(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    return stop


def run_until_signal(
    stop: threading.Event, duration: float, alive: Callable[[], bool] | None = None
) -> bool:
    """Block until `stop` (see catch_stop_signals) is set, until `duration` [s] has passed
    (0: no limit) or until `alive()` (asked at least once a second) turns false. False only in
    the last case."""
    t_end = time.monotonic() + duration if duration > 0 else None
    while not stop.is_set():
        stop.wait(1.0 if t_end is None else max(0.0, min(1.0, t_end - time.monotonic())))
        if t_end is not None and time.monotonic() >= t_end:
            break
        if alive is not None and not alive():
            return False
    return True
