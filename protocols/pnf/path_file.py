"""PNF path files (YAML): write a built path with its provenance, read one back validated."""

from __future__ import annotations

from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import yaml
from pydantic import ValidationError

from data.config import PointsPath, Workspace, format_validation_error

from .settings import PnfError

if TYPE_CHECKING:
    from .build import PnfResult

# Path files
# --------------------------------------------------------------------------------------------


def path_file_text(result: PnfResult, *, tool: str = "protocols.pnf") -> str:
    """A protocol path file: ``path`` (a PointsPath: kind, source, points) and ``provenance``
    (tool, time, inputs with sha256, parameters, counts, warnings)."""
    provenance = {
        "tool": tool,
        "created": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "parameters": {k: v for k, v in result.params.items() if k != "inputs"},
        "inputs": result.params.get("inputs", []),
        "report": result.report.as_dict(),
    }
    lines = [
        "# PNF reference path (closed, one lap per cycle), robot base frame, metres.",
        "# Written by the PNF pipeline; 'path' validates as data.config.PointsPath.",
        "path:",
        "  kind: points",
        f"  source: {_yaml_scalar(result.path.source)}",
        "  points:",
    ]
    lines += [f"    - [{p[0]:.5f}, {p[1]:.5f}, {p[2]:.5f}]" for p in result.resampled]
    prov = yaml.safe_dump({"provenance": _plain(provenance)}, sort_keys=False, width=100)
    return "\n".join(lines) + "\n" + prov


def save_path_file(result: PnfResult, out: str | Path, *, tool: str = "protocols.pnf") -> Path:
    """Write :func:`path_file_text` to ``out`` (parent folders made); returns the path."""
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(path_file_text(result, tool=tool), encoding="utf-8")
    except OSError as exc:
        raise PnfError(f"{out}: cannot write: {exc.strerror or exc}") from None
    return out


def load_path_file(path: str | Path, workspace: Workspace | None = None) -> PointsPath:
    """Read a path file written by :func:`save_path_file` (or a bare PointsPath mapping) and
    check every point against ``workspace``."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:  # ValueError: undecodable, or a NUL in the name
        raise PnfError(f"{path}: cannot read: {exc}") from None
    except yaml.YAMLError as exc:
        raise PnfError(f"{path}: not valid YAML: {exc}") from None
    except RecursionError:
        raise PnfError(f"{path}: not valid YAML: nested too deeply") from None
    if isinstance(raw, Mapping) and "path" in raw:
        raw = raw["path"]
    try:
        pp = PointsPath.model_validate(raw)
    except ValidationError as exc:
        raise PnfError(format_validation_error(exc, str(path))) from None
    ws = workspace or Workspace()
    for i, p in enumerate(pp.points):
        if not ws.contains(p):
            raise PnfError(f"{path}: point {i} {p} lies outside the workspace")
    return pp


def _yaml_scalar(s: str) -> str:
    return yaml.safe_dump(s, default_style='"', width=10_000).strip().removesuffix("...").strip()


def _plain(obj: object) -> object:
    """numpy scalars/arrays and tuples -> plain Python for yaml.safe_dump."""
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
