"""Checks on a trial file before it is opened: finished, unfinished (a crash), empty, not MCAP,
or still being written by another process (an advisory lock)."""

from __future__ import annotations

import io
import struct
from pathlib import Path
from typing import Literal

from .layout import FOOTER_TAIL, MCAP_MAGIC

try:  # POSIX advisory lock: recovery must not touch a file that is still being written
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]  # None stands in for the POSIX-only module


# File checks
# --------------------------------------------------------------------------------------------

FileState = Literal["finished", "unfinished", "empty", "not_mcap", "missing"]


def check_file(path: str | Path) -> FileState:
    """What a file is, from its first and last bytes only: ``finished`` (MCAP with a footer),
    ``unfinished`` (MCAP magic but no footer: the writer died), ``empty``, ``not_mcap`` or
    ``missing``."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size == 0:
            return "empty"
        with p.open("rb") as f:
            head = f.read(len(MCAP_MAGIC))
            if head != MCAP_MAGIC:
                return "not_mcap"
            if size < len(MCAP_MAGIC) + FOOTER_TAIL:
                return "unfinished"
            f.seek(-FOOTER_TAIL, io.SEEK_END)
            tail = f.read(FOOTER_TAIL)
    except FileNotFoundError:
        return "missing"
    opcode, length = struct.unpack_from("<BQ", tail)
    if opcode == 0x02 and length == 20 and tail[-len(MCAP_MAGIC) :] == MCAP_MAGIC:
        return "finished"
    return "unfinished"


def file_in_use(path: str | Path) -> bool:
    """Whether a recorder (in any process) holds `path` open for writing."""
    if fcntl is None:
        return False
    try:
        with open(path, "rb") as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    except OSError:
        return False
    return False


def describe_state(path: str | Path, state: FileState) -> str:
    """A one-line explanation of a file state that is not ``finished``."""
    return {
        "finished": f"{path}: a finished MCAP file",
        "unfinished": f"{path}: MCAP file was never finished (no footer: the recording was "
        "interrupted); recover it with data.trialfiles.recovery.recover_file (the console does so "
        "on start)",
        "empty": f"{path}: file is empty (zero bytes), not a trial recording",
        "not_mcap": f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)",
        "missing": f"{path}: no such file",
    }[state]


# --------------------------------------------------------------------------------------------
