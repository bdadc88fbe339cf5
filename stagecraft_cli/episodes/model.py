"""The episode model shared by every reader, writer and stage.

Frames of reference and units, stated once:
- images are RGB ``uint8`` arrays of shape ``(H, W, 3)``;
- depth is ``float32`` metres along the camera's optical axis, shape ``(H, W)``, 0 or NaN = invalid;
- camera frames use the OpenCV optical convention (x right, y down, z forward);
- ``base_T_camera`` is the 4x4 homogeneous transform taking points in the camera frame to the
  robot's base frame (``p_base = base_T_camera @ p_camera``);
- object poses are positions in metres and quaternions ``[w, x, y, z]`` in the base frame.
"""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator


def utc_now() -> datetime:
    return datetime.now(UTC).replace(microsecond=0)


class Outcome(StrEnum):
    success = "success"
    failure = "failure"
    unknown = "unknown"


class Label(BaseModel):
    """An outcome label and who or what set it, and when."""

    model_config = ConfigDict(extra="forbid")

    outcome: Outcome
    source: str = Field(description="who or what set it: 'human:<user>', 'sim', "
                        "'data:next.success', 'import:<file>', 'model:<spec>'")
    set_at: datetime = Field(default_factory=utc_now)
    note: str | None = None


class Pose(BaseModel):
    model_config = ConfigDict(extra="forbid")

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # w, x, y, z
    frame: str = "base"


class InventoryObject(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str
    description: str | None = None
    pose: Pose | None = None

    @field_validator("name")
    @classmethod
    def _clean_name(cls, v: str) -> str:
        v = v.strip()
        if not v:
            raise ValueError("object name is empty")
        return v


class Inventory(BaseModel):
    """The objects present in an episode's initial scene."""

    model_config = ConfigDict(extra="forbid")

    objects: list[InventoryObject]
    source: str = Field(description="'sim', 'human:<user>', 'import:<file>', 'model:<spec>', ...")
    set_at: datetime = Field(default_factory=utc_now)

    @property
    def names(self) -> frozenset[str]:
        return frozenset(o.name for o in self.objects)

    @classmethod
    def from_names(cls, names: list[str], source: str) -> Inventory:
        return cls(objects=[InventoryObject(name=n) for n in names], source=source)


class CameraCalibration(BaseModel):
    """Pinhole intrinsics, image size and the camera's pose in the robot base frame."""

    model_config = ConfigDict(extra="forbid")

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: str = "none"
    distortion: list[float] = Field(default_factory=list)
    base_T_camera: list[list[float]] | None = Field(
        default=None,
        description="4x4 row-major, camera (OpenCV optical) frame to robot base frame")
    depth_scale: float = Field(1.0, description="metres per unit of the stored depth values")
    frame_id: str | None = None

    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def transform(self) -> np.ndarray | None:
        return None if self.base_T_camera is None else np.asarray(self.base_T_camera, dtype=float)


class SourceRef(BaseModel):
    """Where an episode came from."""

    model_config = ConfigDict(extra="forbid")

    format: str = Field(description="'lerobot-v3', 'lerobot-v2.1', 'mcap', 'ros2-mcap'")
    path: str = Field(description="the dataset folder or episode file")
    files: list[str] = Field(default_factory=list, description="files holding this episode's data")


class FrameAccess(Protocol):
    """How a reader gives frames of one episode on demand."""

    def frame(self, camera: str, index: int) -> np.ndarray: ...

    def depth(self, camera: str, index: int) -> np.ndarray | None: ...


class Episode(BaseModel):
    """One recorded rollout: metadata is eager, frames are read on demand."""

    model_config = ConfigDict(arbitrary_types_allowed=True, extra="forbid")

    id: str
    task: str
    fps: float
    length: int
    cameras: list[str]
    depth_cameras: list[str] = Field(default_factory=list)
    calibration: dict[str, CameraCalibration] = Field(default_factory=dict)
    label: Label | None = None
    inventory: Inventory | None = None
    recorded_outcome: Outcome | None = Field(
        default=None, description="an outcome already present in the data itself (next.success, "
        "MCAP metadata), which `label --from-data` can take over")
    source: SourceRef
    metadata: dict[str, Any] = Field(default_factory=dict)
    access: Any = Field(default=None, exclude=True, repr=False)

    @property
    def outcome(self) -> Outcome:
        return self.label.outcome if self.label else Outcome.unknown

    def frame(self, camera: str, index: int = 0) -> np.ndarray:
        if camera not in self.cameras:
            raise KeyError(f"episode {self.id} has no camera {camera!r} (has {self.cameras})")
        if index < 0:
            index += self.length
        return self.access.frame(camera, index)

    def first_frame(self, camera: str) -> np.ndarray:
        return self.frame(camera, 0)

    def last_frame(self, camera: str) -> np.ndarray:
        return self.frame(camera, self.length - 1)

    def depth(self, camera: str, index: int = 0) -> np.ndarray | None:
        if camera not in self.depth_cameras:
            return None
        return self.access.depth(camera, index)

    def summary(self) -> dict[str, Any]:
        """What `inspect --json` prints for this episode."""
        return {
            "id": self.id,
            "task": self.task,
            "fps": self.fps,
            "frames": self.length,
            "cameras": self.cameras,
            "depth_cameras": self.depth_cameras,
            "calibrated_cameras": sorted(self.calibration),
            "label": self.label.model_dump(mode="json") if self.label else None,
            "recorded_outcome": self.recorded_outcome.value if self.recorded_outcome else None,
            "objects": sorted(self.inventory.names) if self.inventory else None,
            "inventory": self.inventory.model_dump(mode="json") if self.inventory else None,
            "source": self.source.model_dump(mode="json"),
        }


class EpisodeSet(Protocol):
    """A readable collection of episodes in one format (a dataset folder, an MCAP file...)."""

    path: Path
    format: str

    def episodes(self) -> list[Episode]: ...

    def first_frames(
        self, cameras: list[str] | None = None
    ) -> Iterator[tuple[str, str, np.ndarray]]:
        """Yield (episode id, camera, RGB first frame) decoding only what that needs."""
        ...

    def label_store(self) -> LabelStoreProtocol: ...


class LabelRecord(BaseModel):
    """What the label store keeps per episode."""

    model_config = ConfigDict(extra="forbid")

    label: Label | None = None
    inventory: Inventory | None = None


class LabelStoreProtocol(Protocol):
    def read(self) -> dict[str, LabelRecord]: ...

    def write(self, records: dict[str, LabelRecord]) -> None: ...
