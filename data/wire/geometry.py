"""The arm's own geometry as the controller serves it (command ``robot_geometry``): every link of
the model, its parent in the kinematic tree and its visual meshes in the link's frame.

The controller extracts it from its MuJoCo model (controller/robot_geometry.py), so the console
draws the arm without MuJoCo: it places each link's meshes at the link's pose, which travels in
every StateFrame (``RobotState.link_poses``, in the order of :attr:`RobotGeometry.links`). The
trial files use the same record for their ``/tf`` tree and their ``foxglove.SceneUpdate`` arm.
"""

from __future__ import annotations

from typing import Annotated, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .records import Finite, Record

#: Name of the tree's root frame: the robot base frame every vector of a StateFrame is in.
ROOT_FRAME = "world"

#: Frames the trial files add to the tree: the end effector (on ``ee_parent``), the reference
#: and the desired pose (on the root).
RESERVED_FRAMES = ("ee", "reference", "desired")

Unit = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]


class LinkMesh(BaseModel):
    """One triangle mesh of one colour, in its link's frame."""

    model_config = ConfigDict(extra="forbid")

    rgba: tuple[Unit, Unit, Unit, Unit] = Field(description="colour and opacity, each in [0, 1]")
    vertices: list[Finite] = Field(description="x, y, z of every vertex, flat [m], link frame")
    faces: list[Annotated[int, Field(ge=0)]] = Field(
        description="three vertex indices per triangle, flat"
    )

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if len(self.vertices) % 3 or len(self.faces) % 3:
            raise ValueError(
                f"vertices ({len(self.vertices)}) and faces ({len(self.faces)}) must be "
                "multiples of 3"
            )
        n = len(self.vertices) // 3
        if self.faces and max(self.faces) >= n:
            raise ValueError(f"a face refers to vertex {max(self.faces)} of {n}")
        return self


class LinkGeometry(BaseModel):
    """One link (a body of the model): its name, its parent frame and its meshes."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, description="frame name (the model's body name)")
    parent: str = Field(min_length=1, description="parent link, or the root frame")
    meshes: list[LinkMesh] = Field(default_factory=list, description="visual meshes, link frame")


class RobotGeometry(Record):
    """The arm's links (parents before children), their meshes, and where the end effector
    hangs in the tree."""

    model: str = Field(description="name of the robot model")
    root: str = Field(ROOT_FRAME, description="the tree's root: the robot base frame")
    links: list[LinkGeometry] = Field(min_length=1)
    ee_frame: str = Field(min_length=1, description="name of the end-effector frame")
    ee_parent: str = Field(min_length=1, description="the link the end-effector frame is on")

    @model_validator(mode="after")
    def _tree(self) -> Self:
        seen = {self.root}
        for link in self.links:
            if link.name in RESERVED_FRAMES:
                raise ValueError(f"link name {link.name!r} is reserved for the trial's frames")
            if link.name in seen:
                raise ValueError(f"link {link.name!r} appears twice (or is the root's name)")
            if link.parent not in seen:
                raise ValueError(
                    f"link {link.name!r}: parent {link.parent!r} is not an earlier link or the root"
                )
            seen.add(link.name)
        if self.ee_parent not in seen:
            raise ValueError(f"ee_parent {self.ee_parent!r} is not a link of the model")
        return self

    @property
    def link_names(self) -> list[str]:
        """Names of the links, in order (the order of ``RobotState.link_poses``)."""
        return [link.name for link in self.links]

    @property
    def triangles(self) -> int:
        """Number of triangles over every mesh."""
        return sum(len(m.faces) // 3 for link in self.links for m in link.meshes)
