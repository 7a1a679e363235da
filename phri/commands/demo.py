"""`phri demo`: the controller with the simulated arm and the console, together.

Starts `phri controller` (MuJoCo arm, 100 Hz) as a child process on a loopback Zenoh port,
waits until it listens, then serves the console (dashboard and subject view) connected to it.
Ctrl-C or SIGTERM stops the console first (a running trial is stopped and its file finished),
then the controller. The child is also told to exit if this process dies (Linux).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time

from .common import add_robot_option
from .server import add_console_arguments, console_options, serve


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    p = subparsers.add_parser(
        "demo",
        help="run the controller with the simulated arm and the console together",
        description="Start `phri controller` with a simulated arm (--robot, default the Jaco-2) "
        "as a child process and "
        "serve the console for it: open the dashboard URL it prints.",
    )
    add_console_arguments(p, zenoh=False)
    p.add_argument("--rig", default="sim", help="rig name in the Zenoh keys (default: sim)")
    add_robot_option(p)
    p.add_argument(
        "--zenoh-port",
        type=int,
        default=7447,
        help="loopback port the controller listens on (default 7447)",
    )
    p.add_argument(
        "--controller-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="extra argument for `phri controller` (repeatable), "
        "e.g. --controller-arg=--ft-noise=0.3",
    )
    p.add_argument(
        "--no-realtime",
        action="store_true",
        help="run the controller at ordinary priority (default: real-time round-robin when "
        "permitted, e.g. as root or with CAP_SYS_NICE)",
    )
    p.add_argument(
        "--startup-timeout",
        type=float,
        default=90.0,
        help="seconds to wait for the controller to listen (default 90)",
    )


#: Round-robin real-time priority of the controller child (1-99; low, above every normal task).
RT_PRIORITY = 10


def _child_setup(realtime: bool) -> None:  # pragma: no cover - runs in the child before exec
    """Die with the parent (Linux), and run at real-time priority when permitted: on a shared
    machine (the console, browsers, a simulation on two cores) an ordinary-priority loop is
    preempted past its 10 ms deadlines; real-time round-robin keeps it on time, and the
    kernel's RT throttling still leaves 5 % of each core to everything else."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if realtime:
        try:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(RT_PRIORITY))
        except (OSError, AttributeError):
            pass  # not permitted: ordinary priority


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.3)
        return s.connect_ex(("127.0.0.1", port)) == 0


def start_controller(args: argparse.Namespace) -> subprocess.Popen:
    """Start the controller child and wait until its Zenoh port accepts connections."""
    cmd = [
        sys.executable,
        "-m",
        "phri.cli",
        "controller",
        "--rig",
        args.rig,
        "--zenoh-port",
        str(args.zenoh_port),
        "--log-level",
        args.log_level,
        "--robot",
        args.robot,
        *args.controller_arg,
    ]
    if _listening(args.zenoh_port):
        raise RuntimeError(
            f"port {args.zenoh_port} is already in use (another controller?); "
            "choose another with --zenoh-port"
        )
    # Its own session: a terminal's Ctrl-C reaches only this process, which then stops the
    # controller once (a second signal during its shutdown would kill it uncleanly).
    realtime = not args.no_realtime
    proc = subprocess.Popen(
        cmd,
        start_new_session=True,
        preexec_fn=(lambda: _child_setup(realtime)) if sys.platform.startswith("linux") else None,
    )
    end = time.monotonic() + args.startup_timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"the controller exited with code {proc.returncode} while starting")
        if _listening(args.zenoh_port):
            return proc
        time.sleep(0.2)
    stop_controller(proc)
    raise RuntimeError(f"the controller did not listen on port {args.zenoh_port} in time")


def _priority(pid: int) -> str:
    try:
        return "real-time" if os.sched_getscheduler(pid) == os.SCHED_RR else "ordinary"
    except (OSError, AttributeError):
        return "unknown"


def stop_controller(proc: subprocess.Popen, timeout: float = 15.0) -> int:
    """SIGTERM the controller, SIGKILL it if it does not exit in time; its exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return int(proc.returncode or 0)


def run(args: argparse.Namespace) -> int:
    """Run both until SIGINT/SIGTERM; exit code 2 on bad input, 1 if the controller fails."""
    from data.wire.keys import ZenohSettings

    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    try:
        if not 1 <= args.zenoh_port <= 65535:
            raise ValueError(f"--zenoh-port {args.zenoh_port} must be in 1..65535")
        options = console_options(args, ZenohSettings.for_role("console", args.zenoh_port))
    except ValueError as exc:
        print(f"phri: error: {exc}", file=sys.stderr)
        return 2
    from server.app import ConsoleError, check_port

    try:  # before the controller starts: a busy port fails at once, with nothing to stop
        check_port(options.host, options.port, "dashboard")
        check_port(options.host, options.subject_port, "subject view")
    except ConsoleError as exc:
        print(f"phri: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        controller = start_controller(args)
    except RuntimeError as exc:
        print(f"phri: error: {exc}", file=sys.stderr)
        return 1
    print(
        f"phri demo: controller pid {controller.pid} on tcp/127.0.0.1:{args.zenoh_port}, "
        f"{_priority(controller.pid)} priority",
        flush=True,
    )

    died = threading.Event()

    def watch() -> None:  # the console goes down with the controller
        controller.wait()
        if not stop.is_set():
            print("phri demo: the controller exited; stopping", file=sys.stderr, flush=True)
            died.set()
            stop.set()

    threading.Thread(target=watch, name="phri-demo-watch", daemon=True).start()
    try:
        code = serve(options, stop)
    finally:
        rc = stop_controller(controller)
        print(f"phri demo: controller exited ({rc})", flush=True)
    return 1 if died.is_set() and code == 0 else code
