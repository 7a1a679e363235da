"""Options and helpers shared by the simulation commands."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from data.config import ConfigError, ProtocolConfig, StrategyConfig, parse_text, strategy_config

SUBJECTS_FILE = (
    Path(__file__).resolve().parents[2] / "protocols" / "subjects" / "virtual_subjects.yaml"
)


def add_trial_options(parser: argparse.ArgumentParser) -> None:
    """--protocol, --subjects, --cycles, --set, --ft-noise."""
    parser.add_argument(
        "--protocol",
        default="straight_line",
        help="shipped protocol name or protocol file (default: straight_line)",
    )
    parser.add_argument(
        "--subjects",
        default=str(SUBJECTS_FILE),
        help="virtual subjects file (default: protocols/subjects/virtual_subjects.yaml)",
    )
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
        data = protocol.model_dump()
        data["cycles"] = cycles
        try:
            protocol = ProtocolConfig.model_validate(data)
        except ValueError as exc:
            raise ConfigError(f"--cycles {args.cycles!r}: {exc}") from None
    return protocol


def strategy_from_args(name: str, overrides: list[str]) -> StrategyConfig:
    """A strategy config with --set overrides (`group.field=value`)."""
    groups: dict[str, dict[str, object]] = {}
    for item in overrides:
        key, sep, value = item.partition("=")
        group, dot, field = key.strip().partition(".")
        if not sep or not dot or group not in ("fixed", "fuzzy", "mpva") or not field:
            raise ConfigError(
                f"--set {item!r}: expected GROUP.FIELD=VALUE with GROUP one of fixed, fuzzy, mpva"
            )
        groups.setdefault(group, {})[field] = parse_text(value, "--set")
    params: dict[str, object] = {}
    base = strategy_config(name)
    for group, fields in groups.items():
        current = getattr(base, "fixed_gains" if group == "fixed" else group).model_dump()
        params[group] = {**current, **fields}
    return strategy_config(name, **params)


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
