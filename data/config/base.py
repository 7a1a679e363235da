"""The base of every config record (frozen, strict, SI units), the number types they share,
and reading files into them with errors that name the file and the field."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Vec3 = tuple[Finite, Finite, Finite]


class ConfigError(ValueError):
    """A configuration file or payload that does not validate; the message names file and field."""


class Strict(BaseModel):
    """Base of every config record: immutable, no unknown fields, no NaN/inf."""

    model_config = ConfigDict(extra="forbid", frozen=True)


M = TypeVar("M", bound=BaseModel)


def shipped_files(directory: Path) -> dict[str, Path]:
    """The YAML files shipped in `directory`, by name (file stem), sorted."""
    return {p.stem: p for p in sorted(directory.glob("*.yaml"))}


def resolve_shipped(
    name_or_path: str | Path,
    directory: Path,
    what: str,
    error: type[ConfigError] = ConfigError,
) -> Path:
    """A file shipped in `directory` by name, or a path to a file; `error` names `what` was
    asked for and lists the shipped names when it is neither."""
    shipped = shipped_files(directory)
    if str(name_or_path) in shipped:
        return shipped[str(name_or_path)]
    path = Path(name_or_path)
    if not path.is_file():
        raise error(
            f"no {what} {str(name_or_path)!r}: not a file, nor a shipped {what} "
            f"({', '.join(shipped)})"
        )
    return path


def format_validation_error(exc: ValidationError, source: str) -> str:
    """One line per problem: `source: field 'a.b[2]': message`."""
    lines = []
    for err in exc.errors():
        loc = ""
        for part in err["loc"]:
            loc += f"[{part}]" if isinstance(part, int) else (f".{part}" if loc else str(part))
        if not loc.isprintable() or "'" in loc or "\\" in loc:
            # a key from the input: one line per problem, its quotes and backslashes escaped
            loc = loc.encode("unicode_escape").decode("ascii").replace("'", "\\'")
        msg = err["msg"]
        if err["type"] == "value_error":  # a validator's own message: drop pydantic's prefix
            msg = msg.removeprefix("Value error, ")
            if not loc:  # a rule on the whole record (e.g. two fields that must agree)
                lines.append(f"{source}: {msg}")
                continue
        field = f"field '{loc}'" if loc else "value"
        lines.append(f"{source}: {field}: {msg}")
    return "\n".join(lines)


def parse_text(text: str, source: str) -> object:
    """Parse YAML or JSON text; errors name the source."""
    kind = "JSON" if source.endswith(".json") else "YAML"
    try:
        return yaml.safe_load(text) if kind == "YAML" else json.loads(text)
    except (yaml.YAMLError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{source}: not valid {kind}: {exc}") from None
    except RecursionError:  # both parsers recurse per nesting level
        raise ConfigError(f"{source}: not valid {kind}: nested too deeply") from None


def load_model(model: type[M], path: str | Path) -> M:
    """Read a YAML/JSON file into `model`; every error names the file and the field."""
    path = Path(path)
    raw = parse_text(read_text_file(path), str(path))
    return validate_model(model, raw, str(path))


def read_text_file(path: Path) -> str:
    """A config file's UTF-8 text; an unreadable file raises a ConfigError naming it."""
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file") from None
    except ValueError as exc:  # e.g. a NUL character in the name
        raise ConfigError(f"{path!r}: cannot read: {exc}") from None


def validate_model(model: type[M], raw: object, source: str) -> M:
    """Validate an already parsed object; errors name the source and the field."""
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, source)) from None
