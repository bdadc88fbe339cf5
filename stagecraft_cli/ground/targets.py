"""``targets.json`` (schema ``stagecraft.targets`` v1): where each planned object is, in the base
frame. Positions in metres, angles in radians, pixels of the scene image (see ``geometry.py``)."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum

from pydantic import BaseModel, ConfigDict, Field

from stagecraft_cli.episodes.model import CameraCalibration, utc_now

TARGETS_SCHEMA = {"name": "stagecraft.targets", "version": 1}


class Status(StrEnum):
    found = "found"
    not_found = "not_found"  # no candidate at or above --min-score
    ambiguous = "ambiguous"  # several distinct candidates rank alike; the best is given
    no_depth = "no_depth"  # found in the image, but no valid depth inside its mask


class FileRef(BaseModel):
    model_config = ConfigDict(extra="forbid")

    path: str
    digest: str


class Inputs(BaseModel):
    model_config = ConfigDict(extra="forbid")

    plan: FileRef
    scene: FileRef = Field(description="the RGB image the objects were found in")
    snapshot: FileRef | None = None
    depth: FileRef
    camera: FileRef | None = Field(None, description="--camera file; None: from the snapshot")
    segmentation: FileRef | None = None
    scene_check: str = Field(description="how the plan's scene was checked against this one")


class Grasp(BaseModel):
    """A top-down grasp: position (top surface, footprint centre), gripper pointing down (-z),
    fingers closing along ``yaw`` (the footprint's minor axis)."""

    model_config = ConfigDict(extra="forbid")

    position: tuple[float, float, float]
    yaw: float = Field(description="closing direction about base +z, radians, (-pi/2, pi/2]")
    quaternion: tuple[float, float, float, float] = Field(
        description="[w, x, y, z] of the gripper frame: z = (0, 0, -1), x = closing direction")
    approach: tuple[float, float, float] = (0.0, 0.0, -1.0)
    yaw_defined: bool = Field(description="False for a round footprint: any yaw will do")
    frame: str = "base"


class Extent(BaseModel):
    model_config = ConfigDict(extra="forbid")

    length: float = Field(description="along the footprint's major axis, m")
    width: float = Field(description="along its minor axis, m")
    height: float = Field(description="visible height (top to lowest seen point), m")
    major_axis_yaw: float


class Alternative(BaseModel):
    model_config = ConfigDict(extra="forbid")

    score: float
    rank: float
    agreement: float | None
    box_xyxy: tuple[float, float, float, float]
    label: str | None = None
    position: tuple[float, float, float] | None = None


class Target(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str
    description: str | None = None
    status: Status
    reason: str | None = None
    detector: str
    score: float | None = None
    agreement: float | None = Field(None, description="colour agreement with the description")
    rank: float | None = None
    label: str | None = None
    box_xyxy: tuple[float, float, float, float] | None = Field(
        None, description="pixels, edge coordinates (image spans [0, W] x [0, H])")
    mask_source: str | None = Field(None, description="'detector' or how it was built from "
                                    "depth inside the box")
    mask_area_px: int | None = None
    valid_depth_px: int | None = None
    inlier_px: int | None = None
    pixel: tuple[float, float] | None = Field(
        None, description="the grasp point projected into the image (u, v; pixel centres)")
    position: tuple[float, float, float] | None = Field(
        None, description="grasp point in the base frame, m (same as grasp.position)")
    centroid: tuple[float, float, float] | None = Field(
        None, description="mean of the inlier points, base frame, m")
    grasp: Grasp | None = None
    extent: Extent | None = None
    candidates: int = 0
    below_threshold: int = 0
    alternatives: list[Alternative] = Field(default_factory=list)


class Summary(BaseModel):
    model_config = ConfigDict(extra="forbid")

    found: int
    not_found: int
    ambiguous: int
    no_depth: int


class Targets(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    schema_: dict = Field(default_factory=lambda: dict(TARGETS_SCHEMA), alias="schema")
    tool_version: str
    created_at: datetime = Field(default_factory=utc_now)
    inputs: Inputs
    detector: dict
    min_score: float
    frame: str = "base"
    units: str = "m, rad"
    camera: CameraCalibration
    objects: list[Target]
    summary: Summary
    warnings: list[str] = Field(default_factory=list)

    def dump_json(self) -> str:
        return self.model_dump_json(by_alias=True, indent=2) + "\n"
