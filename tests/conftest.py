"""Fixtures shared by the test modules.

``kin``: the project's Jaco-2 kinematics (built once per session). ``shipped_subjects``: the
virtual subjects file the project ships. ``ctx``: a headless-Chromium context for a module's
console ``stack`` (each browser module defines its own ``stack``: its console's options differ).
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from controller.kinematics import Kinematics
from controller.subject import load_subjects
from data.config import SubjectSet
from phri.commands.common import SUBJECTS_FILE
from tests.console_support import browser


@pytest.fixture(scope="session")
def kin() -> Kinematics:
    """The Jaco-2 model the controller uses."""
    return Kinematics.jaco2()


@pytest.fixture(scope="session")
def shipped_subjects() -> SubjectSet:
    """protocols/subjects/virtual_subjects.yaml."""
    return load_subjects(SUBJECTS_FILE)


@pytest.fixture(scope="module")
def ctx(stack: object) -> Iterator[object]:
    """A browser context for the module's console stack (opened after the stack is up)."""
    with browser() as c:
        yield c
