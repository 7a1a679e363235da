"""Commands: the request record of each command served on controller/cmd/<name> and the reply."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from data.config import ProtocolConfig, SubjectParams

from .events import Status
from .records import MessageError, Record, Request, Vec3, decode

# --------------------------------------------------------------------------------------------
# Commands (queryables on controller/cmd/<name>)
# --------------------------------------------------------------------------------------------


class EmptyRequest(Request):
    """Commands without arguments (start, pause, resume, stop, tare, reset, release, status).

    The query payload may be empty or '{}'.
    """


class HoldRequest(Request):
    """Hold the arm now (a person pressed STOP), whether or not a trial runs.

    source: the page the STOP came from; clicked_ns: when it was pressed [Unix ns], as the
    console saw the click (the controller reports the delay to its own arrival time).
    Only the experimenter releases the hold (the release command).
    """

    source: Literal["dashboard", "subject"]
    clicked_ns: int | None = Field(None, ge=0, description="when STOP was pressed [Unix ns]")


class ConfigureRequest(Request):
    """Choose the strategy and its parameters (only when no trial is running).

    params are the fields of data.config.StrategyConfig besides name: e.g.
    {"fixed": {"stiffness": 40, "damping": 50}} or {"mpva": {"horizon": 20, "beta": 5}}.
    """

    strategy: str = Field(description="fla, fha, fva or mpva")
    params: dict[str, Any] = Field(default_factory=dict)


class LoadProtocolRequest(Request):
    """Load a protocol (path, period, cycles) given in full (only when no trial is running)."""

    protocol: ProtocolConfig


class ForceSourceRequest(Request):
    """Where the human's force comes from (only when no trial is running).

    kind 'subject': a virtual subject, by `subject` name (from the controller's subjects file)
    or given in full as `subject_params`. kind 'mouse': a virtual spring from the end effector
    to a target the console puts on controller/mouse. kind 'none': nobody (or a real hand on the
    real F/T sensor).
    """

    kind: Literal["subject", "mouse", "none"]
    subject: str | None = None
    subject_params: SubjectParams | None = None
    stiffness: Annotated[float, Field(gt=0, le=2000, allow_inf_nan=False)] = Field(
        150.0, description="mouse spring stiffness [N/m]"
    )
    damping: Annotated[float, Field(ge=0, le=200, allow_inf_nan=False)] = Field(
        10.0, description="mouse spring damping [N s/m]"
    )
    limit: Annotated[float, Field(gt=0, le=150, allow_inf_nan=False)] = Field(
        40.0, description="mouse spring force cap [N]"
    )

    @model_validator(mode="after")
    def _subject(self) -> ForceSourceRequest:
        if self.kind == "subject":
            if (self.subject is None) == (self.subject_params is None):
                raise ValueError("kind 'subject' needs one of 'subject' or 'subject_params'")
        elif self.subject is not None or self.subject_params is not None:
            raise ValueError(f"kind {self.kind!r} takes no subject")
        return self


class IdentifyPayloadRequest(Request):
    """Identify the handle's payload (controller/payload.py): without `confirm` the reply says
    what the arm will do; with it, the wrist moves through the poses (idle only, nobody
    touching the handle)."""

    confirm: bool = False


class DryRunRequest(Request):
    """Travel the loaded protocol's path slowly with nobody holding the handle
    (controller/dry_run.py): without `confirm` the reply says what the arm will do; with it,
    the arm moves (idle only)."""

    confirm: bool = False


class FtFilterRequest(Request):
    """Set the cut-off of the low-pass filter on the F/T wrench (controller/ft_filter.py);
    None turns it off. Not while a trial runs."""

    cutoff_hz: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = Field(
        description="cut-off [Hz], below half the loop rate; null: unfiltered"
    )


class MouseTarget(Record):
    """Where the mouse holds the spring's end [m, base frame]; None lets go (put on mouse)."""

    target: Vec3 | None


#: Every command by name -> its request record.
COMMAND_REQUESTS: dict[str, type[Request]] = {
    "configure": ConfigureRequest,
    "load_protocol": LoadProtocolRequest,
    "force_source": ForceSourceRequest,
    "start": EmptyRequest,
    "pause": EmptyRequest,
    "resume": EmptyRequest,
    "stop": EmptyRequest,
    "hold": HoldRequest,
    "tare": EmptyRequest,
    "reset": EmptyRequest,
    "release": EmptyRequest,
    "identify_payload": IdentifyPayloadRequest,
    "dry_run": DryRunRequest,
    "ft_filter": FtFilterRequest,
    "status": EmptyRequest,
    "robot_model": EmptyRequest,
    "robot_description": EmptyRequest,
    "robot_geometry": EmptyRequest,
}


class CommandReply(Record):
    """The reply to every command: ok with a message, or an error saying what is wrong.

    An error is sent with Zenoh's reply_err, a success with reply; both carry this record.
    """

    command: str
    ok: bool
    message: str = ""
    error: str = ""
    status: Status | None = None


def decode_request(command: str, payload: bytes | str | None) -> Request:
    """Validate a command's payload (empty means '{}'); MessageError names command and field."""
    if command not in COMMAND_REQUESTS:
        raise MessageError(
            f"unknown command {command!r}; commands: {', '.join(sorted(COMMAND_REQUESTS))}"
        )
    text = payload if payload else b"{}"
    return decode(COMMAND_REQUESTS[command], text, f"command {command}")
