"""Events (phase, trial state, safety) and the controller's status."""

from __future__ import annotations

import json
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from data.config import format_validation_error
from data.dry_run import DryRunResult
from data.payload import PayloadFit

from .driver import DriverStats
from .records import (
    MESSAGE_VERSION,
    Finite,
    MessageError,
    Mode,
    NonNegative,
    Record,
    TrialState,
    Vec3,
)

# --------------------------------------------------------------------------------------------
# Events and status
# --------------------------------------------------------------------------------------------


class PhaseEvent(Record):
    """The protocol phase asked of the subject changed (published on events/phase)."""

    type: Literal["phase"] = "phase"
    t: Finite = Field(description="trial time [s]")
    phase: str = Field(description="settle, assist, resist, hold, done, idle")
    cycle: int = Field(ge=-1, description="cycle index (-1 while settling)")
    mode: Mode | None = Field(None, description="mode asked of the subject in this cycle")
    time_left: NonNegative = Field(description="trial time left [s]")


class TrialEvent(Record):
    """The trial state changed (published on events/trial)."""

    type: Literal["trial"] = "trial"
    t: Finite = Field(description="trial time [s]")
    state: TrialState
    previous: TrialState
    reason: str = Field("", description="the command or safety event that caused it")
    strategy: str = ""
    protocol: str = ""


SafetyKind = Literal[
    "console_lost",
    "plant_lost",
    "force_limit",
    "speed_limit",
    "workspace",
    "joint_limit",
    "passivity",
    "invalid_state",
    "plant_error",
    "stop",
    "operator_stop",
    "released",
]


class SafetyEvent(Record):
    """A safety monitor or watchdog acted (published on events/safety).

    holding: whether the motion is (now) held; kind 'passivity' means the passive gains are
    forced (holding stays as it was); 'operator_stop' is a person's STOP (the hold command,
    from the dashboard or the subject screen); 'released' ends a hold.
    """

    type: Literal["safety"] = "safety"
    kind: SafetyKind
    reason: str = Field(description="human-readable cause")
    value: Finite | None = Field(None, description="the measured quantity (SI units)")
    limit: Finite | None = Field(None, description="the limit it crossed (SI units)")
    holding: bool
    passive: bool = Field(False, description="passive gains are forced")


Event = Annotated[PhaseEvent | TrialEvent | SafetyEvent, Field(discriminator="type")]


class EventEnvelope(BaseModel):
    """Any event, told apart by its 'type' field (for a subscriber on events/**)."""

    model_config = ConfigDict(extra="forbid")
    event: Event


def decode_event(payload: bytes | str, source: str = "") -> PhaseEvent | TrialEvent | SafetyEvent:
    """Parse any event payload by its 'type' field; MessageError when invalid."""
    try:
        raw = json.loads(payload)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MessageError(f"{source or 'event'}: payload is not valid JSON: {exc}") from None
    except RecursionError:
        raise MessageError(f"{source or 'event'}: payload is not valid JSON: too deep") from None
    try:
        return EventEnvelope.model_validate({"event": raw}).event
    except ValidationError as exc:
        raise MessageError(format_validation_error(exc, source or "event")) from None


class LoopStats(BaseModel):
    """Deadline accounting over the recent window of ticks [s]."""

    model_config = ConfigDict(extra="forbid")

    rate_hz: NonNegative = Field(description="measured tick rate over the last second [Hz]")
    ticks: int = Field(ge=0, description="ticks since the controller started")
    overruns: int = Field(ge=0, description="ticks whose work ended after their deadline")
    missed: int = Field(ge=0, description="scheduled ticks skipped to resynchronize")
    jitter_p50: Finite = Field(description="median start lateness [s]")
    jitter_p99: Finite = Field(description="99th percentile start lateness [s]")
    jitter_max: Finite = Field(description="largest start lateness [s]")
    duration_p50: NonNegative = Field(description="median tick work time [s]")
    duration_p99: NonNegative = Field(description="99th percentile tick work time [s]")
    window: int = Field(ge=0, description="ticks in the statistics window")


class Status(Record):
    """Controller status (published on status at 2 Hz and returned by the status command)."""

    rig: str
    version: int = MESSAGE_VERSION
    trial_state: TrialState
    t: Finite = Field(description="trial time [s]")
    holding: bool
    hold_reason: str = ""
    passive: bool = Field(False, description="passive gains are forced by the passivity monitor")
    strategy: str = Field(description="strategy name (fla, fha, fva, mpva)")
    protocol: str = Field("", description="protocol name, empty when none is loaded")
    force_source: str = Field(description="subject:<name>, mouse or none")
    plant: str = Field(description="mujoco or zenoh")
    plant_ok: bool = Field(True, description="the plant's state is arriving")
    console_present: bool
    console_watchdog: bool = Field(description="console presence is required during a trial")
    realtime: bool = Field(False, description="the loop thread runs with real-time priority")
    loop: LoopStats
    robot: str = Field("", description="the arm the controller drives, as `--robot` names it")
    home_point: Vec3 | None = Field(
        None,
        description="where protocols given relative to the home pose are placed [m, base frame]",
    )
    payload: PayloadFit | None = Field(
        None, description="the handle's identified payload, subtracted before the tare"
    )
    payload_message: str = Field("", description="the payload identification's progress")
    ft_cutoff_hz: float | None = Field(
        None, description="the F/T filter's cut-off [Hz]; None: unfiltered"
    )
    ft_filter: str = Field("off", description="the F/T filter in words (kind, order, delay)")
    ft_filter_delay: NonNegative = Field(
        0.0, description="the F/T filter's group delay at low frequencies [s]"
    )
    dry_run: DryRunResult | None = Field(None, description="the last dry run of the path")
    dry_run_message: str = Field("", description="the dry run's progress or outcome")
    driver: DriverStats | None = Field(
        None,
        description="a robot driver's latest report (rates, latency, refusals): a plant fed "
        "over a link whose driver reports; None otherwise",
    )
