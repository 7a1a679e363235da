"""Load and validate protocol files (YAML or JSON) into data.config.ProtocolConfig.

A protocol names its path inline (`path: {kind: line, start, end}` or `{kind: points, points}`)
or by file (`path: {kind: file, file: paths/x.yaml}`, resolved next to the protocol file), and
lists the cycles asked of the subject (`assist`/`resist`). Every error names the file and field.
"""

from __future__ import annotations

from pathlib import Path

from data.config import (
    ConfigError,
    ProtocolConfig,
    parse_text,
    read_text_file,
    resolve_shipped,
    shipped_files,
    validate_model,
)

from .pnf.path_file import load_path_file
from .pnf.settings import PnfError

PROTOCOL_DIR = Path(__file__).resolve().parent


def shipped_protocols() -> dict[str, Path]:
    """The protocols that ship with the console, by name (file stem)."""
    return shipped_files(PROTOCOL_DIR)


def resolve_protocol(name_or_path: str | Path) -> Path:
    """A shipped protocol by name, or a path to a protocol file."""
    return resolve_shipped(name_or_path, PROTOCOL_DIR, "protocol")


def load_protocol(path: str | Path) -> ProtocolConfig:
    """Read a protocol file (a shipped name or a path); errors name the file and the field."""
    path = resolve_protocol(path)
    return protocol_from_text(read_text_file(path), path)


def protocol_from_text(text: str, path: Path) -> ProtocolConfig:
    """The protocol in `text`, read from the file `path` (which names it in errors and places
    a `path: {kind: file}` reference next to it)."""
    raw = parse_text(text, str(path))
    if (
        isinstance(raw, dict)
        and isinstance(raw.get("path"), dict)
        and raw["path"].get("kind") == "file"
    ):
        ref = raw["path"].get("file")
        if not isinstance(ref, str) or not ref:
            raise ConfigError(f"{path}: field 'path.file': a path file name is required")
        try:
            points = load_path_file(path.parent / ref)
        except PnfError as exc:
            raise ConfigError(f"{path}: field 'path.file': {exc}") from None
        raw = {**raw, "path": points.model_dump()}
    return validate_model(ProtocolConfig, raw, str(path))
