"""Protocols: the path (a line or points), the workspace and the cycles of a trial."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from .base import Finite, NonNegative, Positive, Strict, Vec3


class LinePath(Strict):
    """A periodic straight line: start -> end -> start once per cycle, cosine time law."""

    kind: Literal["line"] = "line"
    start: Vec3
    end: Vec3

    @model_validator(mode="after")
    def _length(self) -> LinePath:
        if math.dist(self.start, self.end) < 0.02:
            raise ValueError("line start and end must be at least 0.02 m apart")
        return self


class PointsPath(Strict):
    """A closed periodic path through points in the robot base frame [m], one lap per cycle."""

    kind: Literal["points"] = "points"
    points: list[Vec3] = Field(min_length=8)
    source: str = Field("", description="where the points came from (provenance)")


class Workspace(Strict):
    """Where a path may go: a shell around the shoulder and a floor [m, base frame]."""

    center: Vec3 = (0.0, 0.0, 0.2755)
    min_radius: NonNegative = 0.25
    max_radius: Positive = 0.85
    min_z: Finite = 0.05

    def contains(self, p: tuple[float, float, float]) -> bool:
        """Whether a point lies inside the workspace."""
        r = math.dist(p, self.center)
        return self.min_radius <= r <= self.max_radius and p[2] >= self.min_z


class ProtocolConfig(Strict):
    """A trial protocol: the path, its period and the cycle modes the subject is asked for."""

    name: str = Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")
    description: str = ""
    path: LinePath | PointsPath = Field(discriminator="kind")
    period: float = Field(ge=2.0, le=120.0, allow_inf_nan=False, description="one cycle [s]")
    cycles: list[Literal["assist", "resist"]] = Field(min_length=1, max_length=50)
    settle: float = Field(
        1.0, ge=0, le=10, allow_inf_nan=False, description="hold still before the first cycle [s]"
    )
    reference_mode: Literal["timed", "nearest"] = Field(
        "timed",
        description="timed: the reference runs on the clock; nearest: it is the path point "
        "nearest to the end effector, advancing only forward",
    )
    workspace: Workspace = Workspace()
    origin: Literal["base", "home"] = Field(
        "base",
        description="base: path points in the robot base frame; home: relative to the robot's "
        "home point (its description's protocol_origin), placed there for the chosen arm",
    )
    subject_feedback: Literal["none", "path"] = Field(
        "none",
        description="what the subject screen draws besides the prompts: none, or path (the "
        "path, the point the robot follows and the handle, as a simple display)",
    )
    subject_stop: bool = Field(
        False, description="a STOP button on the subject screen (holds the arm, as the dashboard's)"
    )

    @model_validator(mode="after")
    def _inside(self) -> ProtocolConfig:
        if self.origin == "home":
            if self.workspace != Workspace():
                raise ValueError(
                    "a protocol given relative to the home pose (origin: home) takes the "
                    "robot's workspace: give no workspace"
                )
            return self  # checked once placed on an arm (placed_at)
        pts = (
            [self.path.start, self.path.end]
            if isinstance(self.path, LinePath)
            else self.path.points
        )
        for i, p in enumerate(pts):
            if not self.workspace.contains(p):
                raise ValueError(
                    f"path point {i} {tuple(round(c, 3) for c in p)} lies outside the workspace "
                    f"(radius {self.workspace.min_radius}-{self.workspace.max_radius} m "
                    f"around {self.workspace.center}, z >= {self.workspace.min_z} m)"
                )
        return self

    @property
    def duration(self) -> float:
        """Settling plus all cycles [s]."""
        return self.settle + self.period * len(self.cycles)

    def placed_at(self, home: Vec3, workspace: Workspace) -> ProtocolConfig:
        """This protocol in the base frame of an arm whose home point is `home` [m] and whose
        workspace is `workspace`. A protocol already in the base frame is returned as it is (its
        own workspace kept). ValueError if a placed point leaves the workspace."""
        if self.origin == "base":
            return self
        data = self.model_dump()
        data["origin"] = "base"
        data["workspace"] = workspace.model_dump()

        def shift(p: tuple[float, float, float]) -> list[float]:
            return [p[k] + home[k] for k in range(3)]

        if isinstance(self.path, LinePath):
            data["path"] = {
                "kind": "line",
                "start": shift(self.path.start),
                "end": shift(self.path.end),
            }
        else:
            data["path"]["points"] = [shift(p) for p in self.path.points]
        return ProtocolConfig.model_validate(data)
