"""The protocols the console can run: the shipped ones and those of the data folder.

Shipped protocols come from ``protocols/*.yaml`` (:func:`protocols.loader.shipped_protocols`).
The data folder's ``protocols/`` holds the lab's own protocol files and the PNF protocols the
dashboard makes from an uploaded wrist recording (the protocol file plus its path file with
provenance), so a session planned on them can be resumed after a restart. A file that does
not validate is not offered: its error, naming the file and the field, goes to the console's
log as a warning (once per file and error) and stays in ``ProtocolLibrary.errors``.
"""

from __future__ import annotations

import logging
import re
import threading
from dataclasses import dataclass
from pathlib import Path

import yaml

from data.config import ConfigError, PointsPath, ProtocolConfig, read_text_file
from protocols.loader import protocol_from_text, shipped_protocols

log = logging.getLogger("phri.console.protocols")

PROTOCOL_SUBDIR = "protocols"
_NAME_OK = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


@dataclass(frozen=True)
class ProtocolEntry:
    """A loaded protocol, the text of its file and, for points paths, the path file's text."""

    config: ProtocolConfig
    file: Path | None
    text: str
    path_text: str | None = None
    origin: str = "shipped"  #: shipped, data or pnf


def protocol_yaml(config: ProtocolConfig) -> str:
    """The protocol as a YAML file's text (inline path)."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False, width=100)


class ProtocolLibrary:
    """Protocols by name; thread-safe."""

    def __init__(self, data_dir: str | Path, *, include_shipped: bool = True) -> None:
        self.dir = Path(data_dir) / PROTOCOL_SUBDIR
        self._lock = threading.Lock()
        self._entries: dict[str, ProtocolEntry] = {}
        self.errors: dict[str, str] = {}
        self._include_shipped = include_shipped
        self.reload()

    def reload(self) -> None:
        """(Re)read the shipped protocols and the data folder's."""
        entries: dict[str, ProtocolEntry] = {}
        errors: dict[str, str] = {}
        files: list[tuple[Path, str]] = []
        if self._include_shipped:
            files += [(p, "shipped") for p in shipped_protocols().values()]
        if self.dir.is_dir():
            files += [(p, "data") for p in sorted(self.dir.glob("*.yaml"))]
        for path, origin in files:
            try:  # read once: the text offered is the text validated
                text = read_text_file(path)
                cfg = protocol_from_text(text, path)
            except ConfigError as exc:
                errors[str(path)] = str(exc)
                continue
            path_text = None
            if isinstance(cfg.path, PointsPath):
                side = path.parent / "paths" / path.name
                path_text = side.read_text(encoding="utf-8") if side.is_file() else None
                if origin == "data" and cfg.path.source.startswith("pnf"):
                    origin = "pnf"
            entries[cfg.name] = ProtocolEntry(cfg, path, text, path_text, origin)
        with self._lock:
            new = [e for p, e in errors.items() if self.errors.get(p) != e]
            self._entries = entries
            self.errors = errors
        for error in new:
            log.warning("protocol file not offered: %s", error)

    def names(self) -> list[str]:
        """Protocol names, sorted."""
        with self._lock:
            return sorted(self._entries)

    def get(self, name: str) -> ProtocolEntry:
        """The protocol called `name`; ConfigError listing the known ones."""
        with self._lock:
            entry = self._entries.get(name)
            known = ", ".join(sorted(self._entries))
        if entry is None:
            raise ConfigError(f"unknown protocol {name!r}; known: {known}")
        return entry

    def add_points_protocol(
        self, name: str, base: ProtocolConfig, path: PointsPath, path_text: str, description: str
    ) -> ProtocolEntry:
        """Save a protocol with the timing (period, cycles, settle) of `base` and `path` into the
        data folder, with the path file in ``paths/``; replaces a PNF protocol of the same name."""
        if not _NAME_OK.match(name):
            raise ConfigError(f"protocol name {name!r}: use 1-64 of A-Z a-z 0-9 _ . -")
        with self._lock:
            old = self._entries.get(name)
        if old is not None and old.origin != "pnf":
            raise ConfigError(f"protocol {name!r} exists already ({old.origin}); pick another name")
        data = base.model_dump(mode="json")
        # The PNF path's points are in the robot base frame, whatever the base protocol's origin.
        data.update(
            name=name, description=description, path=path.model_dump(mode="json"), origin="base"
        )
        data["path"]["points"] = [list(p) for p in path.points]
        try:
            config = ProtocolConfig.model_validate(data)
        except ValueError as exc:
            raise ConfigError(f"protocol {name}: {exc}") from None
        self.dir.mkdir(parents=True, exist_ok=True)
        file = self.dir / f"{name}.yaml"
        text = protocol_yaml(config)
        file.write_text(text, encoding="utf-8")
        (self.dir / "paths").mkdir(exist_ok=True)
        (self.dir / "paths" / file.name).write_text(path_text, encoding="utf-8")
        entry = ProtocolEntry(config, file, text, path_text, "pnf")
        with self._lock:
            self._entries[name] = entry
        return entry
