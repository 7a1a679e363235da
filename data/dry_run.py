"""The dry run of a protocol's path, as the rig check records it: the arm travelled the path
slowly with nobody holding the handle (controller/dry_run.py), and what was measured on the way.
Carried in the controller's status and, through the rig check, in the session's ledger and in
every trial file's metadata."""

from __future__ import annotations

from pydantic import Field

from .config import NonNegative, Strict


class DryRunResult(Strict):
    """One dry run: whether it went the whole way, and its largest deviations."""

    protocol: str = Field(description="the protocol whose path was travelled")
    completed: bool = Field(description="the arm went the whole way (no hold, no touch)")
    reason: str = Field("", description="why it ended early; empty when completed")
    duration: NonNegative = Field(description="time travelled [s]")
    speed_scale: float = Field(gt=0, le=1, description="the path's timing slowed by this factor")
    max_speed: NonNegative = Field(description="highest end-effector speed commanded [m/s]")
    max_error: NonNegative = Field(description="largest distance from the reference [m]")
    max_force: NonNegative = Field(description="largest |f| on the handle after the tare [N]")
    min_joint_margin: float = Field(description="closest approach to a joint limit [rad]")
    closest_joint: int = Field(0, ge=0, description="the joint that came closest (1-based)")
    t_ns: int = Field(0, ge=0, description="when it ended (Unix epoch time [ns])")
