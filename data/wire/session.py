"""Zenoh session setup shared by the controller, the robot driver and the console: settings ->
zenoh.Config, the session, and the command-line flags every `phri` process takes.

The settings record and its per-role defaults live in :mod:`data.wire.keys` (zenoh-free); this
module adds what needs the zenoh package: building the ``zenoh.Config`` (optionally from a JSON5
Zenoh config file), opening the session and the flags.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import zenoh

from data.wire.keys import DEFAULT_PORT, DEFAULT_RIG, Role, ZenohSettings, check_rig


class ZenohSessionError(ValueError):
    """A Zenoh config file or flag that cannot be used; the message names it."""


def make_config(settings: ZenohSettings) -> zenoh.Config:
    """The zenoh.Config of `settings`.

    With a config_file, the file is read first and only the settings given explicitly
    (flags) override it; without one, every setting is applied.
    """
    if settings.config_file:
        path = Path(settings.config_file)
        if not path.is_file():
            raise ZenohSessionError(f"{path}: Zenoh config file not found")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises ZError with the parser's message
            raise ZenohSessionError(f"{path}: not a valid Zenoh config: {exc}") from None
        explicit = settings.model_fields_set - {"config_file"}
        field_keys = {
            "mode": "mode",
            "listen": "listen/endpoints",
            "connect": "connect/endpoints",
            "multicast": "scouting/multicast/enabled",
            "lease_ms": "transport/link/tx/lease",
        }
        wanted = {field_keys[f] for f in explicit}
        items = [(k, v) for k, v in settings.items() if k in wanted]
    else:
        config = zenoh.Config()
        items = settings.items()
    for key, value in items:
        try:
            config.insert_json5(key, value)
        except Exception as exc:
            raise ZenohSessionError(f"Zenoh setting {key}={value}: {exc}") from None
    return config


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a Zenoh session with `settings`; a failure names the endpoints."""
    config = make_config(settings)
    try:
        return zenoh.open(config)
    except Exception as exc:
        raise ZenohSessionError(
            f"cannot open a Zenoh session (mode {settings.mode}, listen {settings.listen}, "
            f"connect {settings.connect}): {exc}"
        ) from None


def add_zenoh_arguments(parser: argparse.ArgumentParser, *, rig: bool = True) -> None:
    """--rig (unless rig=False), --zenoh-port, --zenoh-mode, --listen, --connect, --multicast,
    --lease-ms, --zenoh-config."""
    g = parser.add_argument_group("zenoh")
    if rig:
        g.add_argument("--rig", default=DEFAULT_RIG, help="rig name in the keys (default: sim)")
    g.add_argument(
        "--zenoh-port",
        type=int,
        default=DEFAULT_PORT,
        help=f"loopback port of the controller (default {DEFAULT_PORT})",
    )
    g.add_argument("--zenoh-mode", choices=("peer", "client", "router"), default=None)
    g.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/192.168.1.10:7447 (repeatable); replaces the default",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/192.168.1.2:7447 (repeatable); replaces the default",
    )
    g.add_argument(
        "--multicast", action="store_true", default=None, help="enable multicast scouting"
    )
    g.add_argument("--lease-ms", type=int, default=None, help="link lease [ms] (default 2000)")
    g.add_argument("--zenoh-config", default=None, metavar="FILE", help="Zenoh JSON5 config file")


def settings_from_args(args: argparse.Namespace, role: Role) -> ZenohSettings:
    """ZenohSettings from the flags of :func:`add_zenoh_arguments` and the role's defaults."""
    check_rig(args.rig)
    if not 1 <= args.zenoh_port <= 65535:
        raise ZenohSessionError(f"--zenoh-port {args.zenoh_port} must be in 1..65535")
    given: dict[str, object] = {}
    if args.zenoh_mode is not None:
        given["mode"] = args.zenoh_mode
    if args.listen is not None:
        given["listen"] = args.listen
    if args.connect is not None:
        given["connect"] = args.connect
    if args.multicast:
        given["multicast"] = True
    if args.lease_ms is not None:
        given["lease_ms"] = args.lease_ms
    try:
        if args.zenoh_config:
            return ZenohSettings(config_file=args.zenoh_config, **given)
        defaults = ZenohSettings.for_role(role, args.zenoh_port)
        base: dict[str, object] = {"listen": defaults.listen, "connect": defaults.connect}
        if "listen" in given or "connect" in given:
            # Explicit endpoints replace both defaults (a lab layout is given in full).
            base = {"listen": [], "connect": []}
        return ZenohSettings(**{**base, **given})
    except ValueError as exc:
        raise ZenohSessionError(f"Zenoh flags: {exc}") from None
