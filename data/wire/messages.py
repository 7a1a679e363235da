"""Messages exchanged between the controller, the console and a robot driver (key layout v1).

Every message is a pydantic record with a JSON schema (``Model.model_json_schema()``), sent as
UTF-8 JSON and validated on receive with :func:`decode`. Every record carries ``t_ns`` (Unix
epoch time in ns, the one epoch of the whole system, also the MCAP ``log_time``) and ``seq`` (a
counter per publisher and key). Units are SI; all vectors are in the robot base frame unless
stated; quaternions are ``(w, x, y, z)``.

The controller publishes one :class:`StateFrame` per tick: it holds the per-tick sub-records
(robot state, wrench, poses, end-effector pose, gains, interpretation, power, timing). The recorder
splits it into one MCAP channel per part (:data:`FRAME_PARTS`); :func:`frame_from_tick` builds a
frame from the loop's :class:`data.timeseries.TickRecord`, :func:`to_row` maps a frame to the flat
row of :mod:`data.timeseries`, and :func:`frames_to_dataframe`
builds the trial table. Events (phase, trial state, safety) and status have their own keys
(:mod:`data.wire.keys`).

Commands are Zenoh queries whose payload is a request record (or empty) and whose reply is a
:class:`CommandReply`; :data:`COMMAND_REQUESTS` names every command and its request type.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable
from typing import Annotated, Any, Literal, TypeVar

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from data.config import ProtocolConfig, SubjectParams, format_validation_error
from data.timeseries import COLUMN_NAMES, N_JOINTS, TickRecord, joints, vector

MESSAGE_VERSION = 1

Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Vec3 = tuple[Finite, Finite, Finite]
Vec6 = tuple[Finite, Finite, Finite, Finite, Finite, Finite]
Quat = tuple[Finite, Finite, Finite, Finite]
#: Joint vector of the arm [rad or rad/s], N_JOINTS long in a StateFrame.
Joints = Annotated[list[Finite], Field(min_length=N_JOINTS, max_length=N_JOINTS)]
#: Joint vector of any arm a driver serves (1 to 16 joints).
DriverJoints = Annotated[list[Finite], Field(min_length=1, max_length=16)]
ZERO3: tuple[float, float, float] = (0.0, 0.0, 0.0)

TrialState = Literal["idle", "running", "paused", "done", "holding"]
Mode = Literal["assist", "resist"]
Phase = Literal["idle", "settle", "assist", "resist", "hold", "done"]


class MessageError(ValueError):
    """A payload that is not valid JSON or not a valid record; the message names the field."""


def now_ns() -> int:
    """Unix epoch time [ns], the timestamp of every record."""
    return time.time_ns()


class Record(BaseModel):
    """Base of every message: no unknown fields, no NaN/inf, stamped with t_ns and seq."""

    model_config = ConfigDict(extra="forbid")

    t_ns: int = Field(ge=0, description="Unix epoch time [ns]")
    seq: int = Field(0, ge=0, description="message counter of the publisher on this key")

    def to_json(self) -> bytes:
        """UTF-8 JSON payload."""
        return self.model_dump_json().encode()


R = TypeVar("R", bound=BaseModel)


def decode(model: type[R], payload: bytes | bytearray | memoryview | str, source: str = "") -> R:
    """Parse and validate a received payload as `model`.

    Raises MessageError naming the source (a key) and every field that is wrong.
    """
    src = source or model.__name__
    if isinstance(payload, memoryview | bytearray):
        payload = bytes(payload)
    try:
        return model.model_validate_json(payload)
    except ValidationError as exc:
        if any(e["type"] == "json_invalid" for e in exc.errors()):
            raise MessageError(f"{src}: payload is not valid JSON: {_first_msg(exc)}") from None
        raise MessageError(format_validation_error(exc, src)) from None


def _first_msg(exc: ValidationError) -> str:
    errs = exc.errors()
    return errs[0]["msg"] if errs else str(exc)


# --------------------------------------------------------------------------------------------
# Per-tick records (the parts of a StateFrame)
# --------------------------------------------------------------------------------------------


class RobotState(Record):
    """Joint state of the arm and the command sent this tick."""

    q: Joints = Field(description="measured joint positions [rad]")
    dq: Joints = Field(description="measured joint velocities [rad/s]")
    dq_cmd: Joints = Field(description="commanded joint velocities [rad/s]")
    links: list[Vec3] = Field(
        default_factory=list,
        description="base, joint origins and end effector [m], base frame: the arm as a polyline",
    )


class Wrench(Record):
    """The F/T reading and the human force derived from it."""

    f_raw: Vec3 = Field(description="raw F/T force, sensor frame [N]")
    tau_raw: Vec3 = Field(ZERO3, description="raw F/T torque, sensor frame [N m]")
    f: Vec3 = Field(description="human force on the handle, tared, base frame [N]")


class ReferencePoses(Record):
    """Reference (path) and desired (admittance output) motion of the end effector."""

    p_r: Vec3 = Field(description="reference position [m]")
    v_r: Vec3 = Field(description="reference velocity [m/s]")
    p_d: Vec3 = Field(description="desired position [m]")
    v_d: Vec3 = Field(description="desired velocity [m/s]")
    quat_r: Quat | None = Field(None, description="reference orientation (w, x, y, z)")
    quat_d: Quat | None = Field(None, description="desired orientation (w, x, y, z)")


class EndEffectorPose(Record):
    """Measured end-effector pose (forward kinematics of q)."""

    p: Vec3 = Field(description="position [m]")
    quat: Quat | None = Field(None, description="orientation (w, x, y, z)")
    error: NonNegative = Field(description="tracking error |p_r - p| [m]")


class GainsRecord(Record):
    """Translational admittance gains of this tick, per axis."""

    K: Vec3 = Field(description="stiffness K_k [N/m]")
    D: Vec3 = Field(description="damping K_d [N s/m]")
    Kdot: Vec3 = Field(description="stiffness rate dK/dt [N/(m s)]")
    K_t: Vec3 = Field(description="target stiffness, eq. 11 [N/m]")
    t_comp: NonNegative = Field(description="time spent in the gain update [s]")


class InterpretationRecord(Record):
    """Human interpretation of this tick (eq. 4)."""

    cos_theta: Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)] = Field(
        description="force direction relative to the reference velocity"
    )
    f_n: Vec3 = Field(description="normalized force magnitude per axis, in [0, 1]")
    mode: Mode = Field(description="interpreted intention: assist (cos > 0) or resist")


class PowerRecord(Record):
    """Power terms of the passivity analysis (eqs. 12-13) [W] and the storage function [J]."""

    p_in: Finite = Field(description="input power (v_d - v_r) . f [W]")
    p_store: Finite = Field(description="storage power 1/2 x~' dK/dt x~ [W]")
    p_diss: Finite = Field(description="dissipated power v~' K_d v~ [W]")
    p_out: Finite = Field(description="output power p_store - p_diss [W]")
    storage: Finite = Field(description="storage function V [J]")


class TickTiming(Record):
    """Deadline accounting of the tick that produced the frame."""

    period: NonNegative = Field(description="time since the previous tick started [s]")
    jitter: Finite = Field(description="start time minus the scheduled (absolute) deadline [s]")
    duration: NonNegative = Field(description="work time of the tick [s]")
    overruns: int = Field(ge=0, description="ticks so far whose work ended after their deadline")
    missed: int = Field(0, ge=0, description="scheduled ticks skipped so far to resynchronize")


class StateFrame(Record):
    """Everything the controller knows after one tick; published on every tick."""

    t: Finite = Field(description="trial time [s] (time since trial start)")
    cycle: int = Field(ge=-1, description="cycle index (-1 while settling or idle)")
    phase: str = Field(description="protocol phase asked of the subject")
    trial_state: TrialState
    holding: bool = Field(description="a safety hold is active")
    robot: RobotState
    wrench: Wrench
    poses: ReferencePoses
    ee: EndEffectorPose
    gains: GainsRecord
    interpretation: InterpretationRecord
    power: PowerRecord
    timing: TickTiming | None = None


#: StateFrame field -> record type of each part (one MCAP channel each).
FRAME_PARTS: dict[str, type[Record]] = {
    "robot": RobotState,
    "wrench": Wrench,
    "poses": ReferencePoses,
    "ee": EndEffectorPose,
    "gains": GainsRecord,
    "interpretation": InterpretationRecord,
    "power": PowerRecord,
    "timing": TickTiming,
}


def frame_parts(frame: StateFrame) -> dict[str, Record]:
    """The sub-records of a frame by part name (absent optional parts left out)."""
    out: dict[str, Record] = {}
    for name in FRAME_PARTS:
        part = getattr(frame, name)
        if part is not None:
            out[name] = part
    return out


# --------------------------------------------------------------------------------------------
# Tick records -> frames -> flat rows (data/timeseries.py)
# --------------------------------------------------------------------------------------------


def _vec(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def frame_from_tick(
    record: TickRecord,
    *,
    t_ns: int,
    seq: int,
    trial_state: TrialState = "running",
    timing: TickTiming | None = None,
) -> StateFrame:
    """The validated StateFrame of one tick record (data/timeseries.py). Raises MessageError
    naming the invalid field (e.g. a non-finite power)."""
    head = {"t_ns": t_ns, "seq": seq}
    links = [] if record.links is None else [_vec(p) for p in record.links]
    raw = {
        **head,
        "t": record.t,
        "cycle": int(record.cycle),
        "phase": record.phase,
        "trial_state": trial_state,
        "holding": bool(record.holding),
        "robot": {
            **head,
            "q": [float(x) for x in record.q],
            "dq": [float(x) for x in record.dq],
            "dq_cmd": [float(x) for x in record.dq_cmd],
            "links": links,
        },
        "wrench": {
            **head,
            "f_raw": _vec(record.f_raw),
            "tau_raw": _vec(record.tau_raw),
            "f": _vec(record.f),
        },
        "poses": {
            **head,
            "p_r": _vec(record.p_r),
            "v_r": _vec(record.v_r),
            "p_d": _vec(record.p_d),
            "v_d": _vec(record.v_d),
            "quat_r": record.quat_r,
            "quat_d": record.quat_d,
        },
        "ee": {**head, "p": _vec(record.p), "quat": record.quat, "error": record.error},
        "gains": {
            **head,
            "K": _vec(record.K),
            "D": _vec(record.D),
            "Kdot": _vec(record.Kdot),
            "K_t": _vec(record.K_t),
            "t_comp": record.t_comp,
        },
        "interpretation": {
            **head,
            "cos_theta": min(1.0, max(-1.0, float(record.cos_theta))),
            "f_n": _vec(record.f_n),
            "mode": "assist" if record.assist else "resist",
        },
        "power": {
            **head,
            "p_in": record.p_in,
            "p_store": record.p_store,
            "p_diss": record.p_diss,
            "p_out": record.p_out,
            "storage": record.storage,
        },
        "timing": timing,
    }
    try:
        return StateFrame.model_validate(raw)
    except ValidationError as exc:
        raise MessageError(format_validation_error(exc, "tick")) from None


def to_row(frame: StateFrame, *, with_meta: bool = False) -> dict[str, Any]:
    """The flat time-series row of a frame: every column of data/timeseries.py, in order.

    with_meta adds 't_ns', 'seq' and 'trial_state' after the columns.
    """
    row: dict[str, Any] = {"t": frame.t, "cycle": frame.cycle}
    r = frame.robot
    for prefix, vals in (("q", r.q), ("dq", r.dq), ("dq_cmd", r.dq_cmd)):
        row.update(zip(joints(prefix), vals, strict=True))
    vecs = {
        "p": frame.ee.p,
        "p_r": frame.poses.p_r,
        "v_r": frame.poses.v_r,
        "p_d": frame.poses.p_d,
        "v_d": frame.poses.v_d,
        "f": frame.wrench.f,
        "f_raw": frame.wrench.f_raw,
        "K": frame.gains.K,
        "D": frame.gains.D,
        "Kdot": frame.gains.Kdot,
        "K_t": frame.gains.K_t,
        "f_n": frame.interpretation.f_n,
    }
    for prefix, vec in vecs.items():
        row.update(zip(vector(prefix), vec, strict=True))
    pw = frame.power
    row.update(
        cos_theta=frame.interpretation.cos_theta,
        assist=1.0 if frame.interpretation.mode == "assist" else 0.0,
        error=frame.ee.error,
        p_in=pw.p_in,
        p_store=pw.p_store,
        p_diss=pw.p_diss,
        p_out=pw.p_out,
        storage=pw.storage,
        t_comp=frame.gains.t_comp,
        safety=1.0 if frame.holding else 0.0,
        phase=frame.phase,
    )
    out = {c: row[c] for c in COLUMN_NAMES}
    if with_meta:
        out.update(t_ns=frame.t_ns, seq=frame.seq, trial_state=frame.trial_state)
    return out


def frames_to_dataframe(frames: Iterable[StateFrame], *, with_meta: bool = True) -> pd.DataFrame:
    """The trial table of a sequence of frames (columns of data/timeseries.py, + t_ns, seq)."""
    rows = [to_row(f, with_meta=with_meta) for f in frames]
    cols = COLUMN_NAMES + (["t_ns", "seq", "trial_state"] if with_meta else [])
    return pd.DataFrame(rows, columns=cols)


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
    "released",
]


class SafetyEvent(Record):
    """A safety monitor or watchdog acted (published on events/safety).

    holding: whether the motion is (now) held; kind 'passivity' means the passive gains are
    forced (holding stays as it was); 'released' ends a hold.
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


# --------------------------------------------------------------------------------------------
# Commands (queryables on controller/cmd/<name>)
# --------------------------------------------------------------------------------------------


class Request(BaseModel):
    """Base of command requests: no unknown fields."""

    model_config = ConfigDict(extra="forbid")


class EmptyRequest(Request):
    """Commands without arguments (start, pause, resume, stop, tare, reset, release, status).

    The query payload may be empty or '{}'.
    """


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
    "tare": EmptyRequest,
    "reset": EmptyRequest,
    "release": EmptyRequest,
    "status": EmptyRequest,
    "robot_model": EmptyRequest,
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


# --------------------------------------------------------------------------------------------
# Robot driver contract (controller/DRIVER.md)
# --------------------------------------------------------------------------------------------


class DriverJointState(Record):
    """Driver -> controller at the loop rate: measured joints (driver/joint_state)."""

    q: DriverJoints = Field(description="joint positions [rad]")
    dq: DriverJoints = Field(description="joint velocities [rad/s]")

    @model_validator(mode="after")
    def _same_length(self) -> DriverJointState:
        if len(self.q) != len(self.dq):
            raise ValueError(f"q has {len(self.q)} joints but dq has {len(self.dq)}")
        return self


class DriverWrench(Record):
    """Driver -> controller at the loop rate: raw F/T reading, sensor frame (driver/wrench)."""

    wrench: Vec6 = Field(description="force [N] then torque [N m], raw (no tare)")


class DriverCommand(Record):
    """Controller -> driver at the loop rate: joint velocity command (driver/cmd)."""

    dq: DriverJoints = Field(description="joint velocities [rad/s]")


class DriverHumanForce(Record):
    """Controller -> simulated driver only: the virtual human's force, base frame [N]."""

    f: Vec3


class DriverResetRequest(Request):
    """driver/reset: a simulator moves to q0; a real driver checks the arm is near q0."""

    q0: DriverJoints


class DriverInfo(Record):
    """driver/info reply: what the driver serves."""

    name: str
    dof: int = Field(ge=1, le=16)
    rate_hz: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    simulated: bool
    has_ft: bool = True


#: Every message record by name, e.g. for registering MCAP schemas.
MESSAGE_TYPES: dict[str, type[BaseModel]] = {
    m.__name__: m
    for m in (
        StateFrame,
        RobotState,
        Wrench,
        ReferencePoses,
        EndEffectorPose,
        GainsRecord,
        InterpretationRecord,
        PowerRecord,
        TickTiming,
        PhaseEvent,
        TrialEvent,
        SafetyEvent,
        Status,
        CommandReply,
        ConfigureRequest,
        LoadProtocolRequest,
        ForceSourceRequest,
        EmptyRequest,
        MouseTarget,
        DriverJointState,
        DriverWrench,
        DriverCommand,
        DriverHumanForce,
        DriverResetRequest,
        DriverInfo,
    )
}


def schema_name(model: type[BaseModel]) -> str:
    """Schema name of a record, e.g. 'phri.v1.StateFrame' (MCAP schema name)."""
    return f"phri.v{MESSAGE_VERSION}.{model.__name__}"


def json_schema(model: type[BaseModel]) -> bytes:
    """JSON schema of a record as UTF-8 bytes (for MCAP's 'jsonschema' encoding)."""
    return json.dumps(model.model_json_schema(), separators=(",", ":")).encode()
