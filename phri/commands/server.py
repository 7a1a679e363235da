"""`phri server`: the experiment console (dashboard and subject view) for a running controller.

Serves the experimenter dashboard (default http://127.0.0.1:8080) and the subject view
(http://127.0.0.1:8081), connects to the controller of `--rig` over Zenoh, records every trial
into `--data`, and runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from .common import add_virtual_subjects_option


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    p = subparsers.add_parser(
        "server",
        help="run the experiment console (dashboard and subject view)",
        description="Serve the experimenter dashboard and the subject view (viser) for a "
        "running `phri controller`, record every trial to MCAP and keep the study ledger.",
    )
    add_console_arguments(p)


def add_console_arguments(p: argparse.ArgumentParser, *, zenoh: bool = True) -> None:
    """The console's options (shared with `phri demo`)."""
    from data.study.ledger import default_data_dir

    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address both pages bind to (default 127.0.0.1: this machine only); any other "
        "address makes the dashboard ask for an access token",
    )
    p.add_argument(
        "--token",
        default=os.environ.get("PHRI_CONSOLE_TOKEN") or None,
        metavar="TOKEN",
        help="access token of the dashboard (12+ printable characters; default "
        "$PHRI_CONSOLE_TOKEN, which keeps it out of the process list). Given, it is asked "
        "whatever --host; not given and --host is not loopback, a random one is printed at "
        "start",
    )
    p.add_argument(
        "--tls-cert",
        metavar="FILE",
        help="PEM certificate (chain) for the address the browsers open: both pages are then "
        "served over HTTPS (with --tls-key; see docs/SECURITY.md)",
    )
    p.add_argument(
        "--tls-key", metavar="FILE", help="the certificate's unencrypted PEM private key"
    )
    p.add_argument("--port", type=int, default=8080, help="dashboard port (default 8080)")
    p.add_argument(
        "--subject-port", type=int, default=8081, help="subject view port (default 8081)"
    )
    p.add_argument(
        "--data",
        default=str(default_data_dir()),
        metavar="DIR",
        help="data folder: ledger, trial files, exports (default ./phri-data or $PHRI_DATA_DIR)",
    )
    add_virtual_subjects_option(p, None)
    p.add_argument(
        "--lsl-out",
        action="store_true",
        help="open Lab Streaming Layer outlets: the controller's state at 100 Hz and the "
        "trial markers (discovery on this machine only unless LSLAPICFG names a lab's "
        "lsl_api.cfg)",
    )
    p.add_argument(
        "--lsl-record",
        action="append",
        default=[],
        metavar="QUERY",
        help="record the LSL streams this predicate matches (e.g. \"type='EMG'\") with every "
        "trial, on /lsl/<stream name>; repeatable",
    )
    p.add_argument(
        "--lsl-max-rate",
        type=float,
        default=20_000.0,
        metavar="VALUES",
        help="bound on one recorded LSL stream [values/s = channels x Hz]; a faster stream is "
        "refused (default 20000)",
    )
    p.add_argument(
        "--foxglove",
        type=int,
        default=None,
        metavar="PORT",
        help="serve the live channels (arm, path, force, every frame part) to the Foxglove app "
        "over its WebSocket protocol on ws://127.0.0.1:PORT; loopback only (off by default)",
    )
    p.add_argument("--log-level", default="INFO", help="logging level (default INFO)")
    if zenoh:
        from data.wire.session import add_zenoh_arguments

        add_zenoh_arguments(p)


def console_options(args: argparse.Namespace, zenoh_settings: object = None) -> object:
    """ConsoleOptions from the parsed flags (ValueError with the flag's name when bad)."""
    from data.wire.session import settings_from_args
    from server.app import DEFAULT_SUBJECTS, ConsoleOptions

    for flag, port in (("--port", args.port), ("--subject-port", args.subject_port)):
        if not 1 <= port <= 65535:
            raise ValueError(f"{flag} {port} must be in 1..65535")
    if args.port == args.subject_port:
        raise ValueError(f"--port and --subject-port must differ (both {args.port})")
    foxglove = getattr(args, "foxglove", None)
    if foxglove is not None and not 1 <= foxglove <= 65535:
        raise ValueError(f"--foxglove {foxglove} must be in 1..65535")
    if foxglove in (args.port, args.subject_port):
        raise ValueError(f"--foxglove {foxglove} is taken by the dashboard or the subject page")
    token = getattr(args, "token", None)
    if token is not None:
        from server.access import check_token

        try:
            check_token(token)
        except ValueError as exc:
            raise ValueError(f"--token: {exc}") from None
    settings = zenoh_settings if zenoh_settings is not None else settings_from_args(args, "console")
    return ConsoleOptions(
        host=args.host,
        port=args.port,
        subject_port=args.subject_port,
        data_dir=Path(args.data),
        rig=args.rig,
        zenoh=settings,  # type: ignore[arg-type]
        subjects_file=Path(args.subjects) if args.subjects else DEFAULT_SUBJECTS,
        token=token,
        tls_cert=Path(args.tls_cert) if getattr(args, "tls_cert", None) else None,
        tls_key=Path(args.tls_key) if getattr(args, "tls_key", None) else None,
        lsl_out=bool(getattr(args, "lsl_out", False)),
        lsl_record=tuple(getattr(args, "lsl_record", ())),
        lsl_max_values=_positive(getattr(args, "lsl_max_rate", 20_000.0), "--lsl-max-rate"),
        foxglove_port=foxglove,
    )


def _positive(value: float, flag: str) -> float:
    if not value > 0:
        raise ValueError(f"{flag} must be > 0, got {value:g}")
    return value


def serve(options: object, stop: threading.Event) -> int:
    """Run the console until `stop` is set; exit code (2 when it cannot start)."""
    from server.app import ConsoleApp, ConsoleError

    try:
        app = ConsoleApp(options)  # type: ignore[arg-type]
        app.start()
    except ConsoleError as exc:
        print(f"phri: error: {exc}", file=sys.stderr)
        return 2
    from server.access import is_loopback

    dash, subj = app.urls
    host = getattr(options, "host", "127.0.0.1")
    if not is_loopback(host):
        transport = (
            "over HTTPS"
            if app.tls is not None
            else "plain HTTP: the access token crosses the network in clear (give --tls-cert "
            "and --tls-key)"
        )
        print(
            f"phri: warning: the pages are bound to {host}: anyone who can reach this address "
            "can open the subject view (prompts and questionnaires only) and, with the access "
            f"token, the experimenter dashboard; the pages are {transport}",
            file=sys.stderr,
            flush=True,
        )
    if app.token_generated:
        # The only place the token is ever written: this banner on stdout.
        print(f"phri console: dashboard access token {app.token}", flush=True)
    elif app.token is not None:
        print("phri console: dashboard access token as given (--token)", flush=True)
    print(f"phri console: dashboard {dash}  subject view {subj}", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        app.close()
        print("phri console: stopped", flush=True)
    return 0


def run(args: argparse.Namespace) -> int:
    """Run until SIGINT/SIGTERM; exit code 2 on bad input."""
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    try:
        options = console_options(args)
    except ValueError as exc:
        print(f"phri: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    return serve(options, stop)
