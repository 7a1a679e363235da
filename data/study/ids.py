"""Safe pseudonymous identifiers: subjects, sessions, runs, and the file names built from them.

Every file name the console writes is built here, from validated ids only, so that nothing a
user types can escape the data folder or carry a real identity into an archive.

The rules (BIDS-like, https://bids-specification.readthedocs.io "entities"):

- **Subject** ``sub-<label>``: the label is 1-12 ASCII letters or digits, contains at least one
  digit, has no run of more than 3 letters and no run of more than 5 digits. So ``sub-01``,
  ``sub-A7``, ``sub-P003``, ``sub-ctl12`` pass, while ``sub-john`` (a letters-only word),
  ``sub-anna1`` (a name with a number), ``sub-19850312`` / ``sub-120385`` (a date of birth or an
  ID number), ``sub-../x``, ``sub-a b`` and ``sub-x@y.org`` are refused. The prefix ``sub-`` is
  required and lower case.
- **Session** ``ses-<label>``: 1-16 ASCII letters or digits, no run of more than 5 digits (a date
  of birth or a calendar date). Sessions name time points (``ses-01``, ``ses-pre``,
  ``ses-baseline``), not people, so letter words are allowed.
- **Run**: an integer 1-999, written ``run-01`` (two digits at least).
- **Labels** of other entities (task = protocol, acq = strategy): the ASCII letters and digits of
  the name, other characters dropped (``line_y`` -> ``liney``), 1-32 characters.

The checks reject anything with a path separator, ``..``, whitespace, ``@``, non-ASCII
characters or a control character by construction (only ``[A-Za-z0-9]`` may follow the prefix).
"""

from __future__ import annotations

import re

_SUBJECT = re.compile(r"sub-([A-Za-z0-9]{1,12})", re.ASCII)
_SESSION = re.compile(r"ses-([A-Za-z0-9]{1,16})", re.ASCII)
_LETTER_RUN = re.compile(r"[A-Za-z]{4,}", re.ASCII)
_DIGIT_RUN = re.compile(r"[0-9]{6,}", re.ASCII)
_NOT_ALNUM = re.compile(r"[^A-Za-z0-9]", re.ASCII)

MAX_RUN = 999


class UnsafeIdError(ValueError):
    """An identifier that is not a safe pseudonym; the message says which rule it breaks."""


def _describe(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def validate_subject_id(subject_id: str) -> str:
    """Return `subject_id` if it is a safe subject pseudonym (``sub-01``), else raise
    :class:`UnsafeIdError` naming the broken rule (see the module docstring)."""
    if not isinstance(subject_id, str):
        raise UnsafeIdError(f"subject id must be a string, got {type(subject_id).__name__}")
    m = _SUBJECT.fullmatch(subject_id)
    if m is None:
        raise UnsafeIdError(
            f"subject id {_describe(subject_id)} is not of the form sub-<label> with a label of "
            "1-12 ASCII letters or digits: use a pseudonym such as sub-07 (or sub-A7); no "
            "spaces, path separators, '..' or other characters"
        )
    label = m.group(1)
    if not any(c.isdigit() for c in label):
        raise UnsafeIdError(
            f"subject id {_describe(subject_id)}: the label must contain a digit (e.g. sub-01); "
            "a letters-only label may be a name: use a pseudonym such as sub-07, never a real name"
        )
    if _LETTER_RUN.search(label):
        raise UnsafeIdError(
            f"subject id {_describe(subject_id)}: more than 3 letters in a row looks like a name; "
            "use a pseudonym such as sub-07 or sub-P03, never a real name"
        )
    if _DIGIT_RUN.search(label):
        raise UnsafeIdError(
            f"subject id {_describe(subject_id)}: more than 5 digits in a row may be a date of "
            "birth or an ID number; use a short code such as sub-01"
        )
    return subject_id


def validate_session_id(session_id: str) -> str:
    """Return `session_id` if it is a safe session id (``ses-01``, ``ses-pre``), else raise
    :class:`UnsafeIdError`."""
    if not isinstance(session_id, str):
        raise UnsafeIdError(f"session id must be a string, got {type(session_id).__name__}")
    m = _SESSION.fullmatch(session_id)
    if m is None:
        raise UnsafeIdError(
            f"session id {_describe(session_id)} is not of the form ses-<label> with a label of "
            "1-16 ASCII letters or digits (e.g. ses-01); no spaces, path separators, '..' or "
            "other characters"
        )
    if _DIGIT_RUN.search(m.group(1)):
        raise UnsafeIdError(
            f"session id {_describe(session_id)}: more than 5 digits in a row may be a date; "
            "use a short code such as ses-01"
        )
    return session_id


def validate_run(run: int) -> int:
    """Return `run` if it is an integer run number 1-999, else raise :class:`UnsafeIdError`."""
    if isinstance(run, bool) or not isinstance(run, int) or not 1 <= run <= MAX_RUN:
        raise UnsafeIdError(f"run must be an integer from 1 to {MAX_RUN}, got {_describe(run)}")
    return run


def entity_label(name: str, what: str = "label") -> str:
    """A BIDS entity label from a free name: its ASCII letters and digits (``line_y`` ->
    ``liney``); raises :class:`UnsafeIdError` if none are left or it exceeds 32 characters."""
    if not isinstance(name, str):
        raise UnsafeIdError(f"{what} must be a string, got {type(name).__name__}")
    label = _NOT_ALNUM.sub("", name)
    if not 1 <= len(label) <= 32:
        raise UnsafeIdError(
            f"{what} {_describe(name)} gives no usable label (1-32 ASCII letters or digits needed)"
        )
    return label


def run_entity(run: int) -> str:
    """``run-NN`` for a valid run number (two digits at least)."""
    return f"run-{validate_run(run):02d}"


def trial_stem(subject_id: str, session_id: str, protocol: str, strategy: str, run: int) -> str:
    """The BIDS-like stem of one trial's files:
    ``sub-01_ses-01_task-liney_acq-mpva_run-03`` (protocol = task, strategy = acq)."""
    return "_".join(
        (
            validate_subject_id(subject_id),
            validate_session_id(session_id),
            f"task-{entity_label(protocol, 'protocol')}",
            f"acq-{entity_label(strategy, 'strategy')}",
            run_entity(run),
        )
    )
