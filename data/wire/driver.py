"""The robot driver contract (controller/DRIVER.md): joint states, wrench, commands, human force,
reset and the driver's description."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, model_validator

from .commands import Request
from .records import DriverJoints, Record, Vec3, Vec6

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
    robot: str = Field(
        "", description="the arm served, as `--robot` names it (e.g. jaco2, panda); '' unknown"
    )


#: Every message record by name, e.g. for registering MCAP schemas.
