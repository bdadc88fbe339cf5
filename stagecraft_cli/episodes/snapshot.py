"""A captured scene ("the new scene"): what ``reason``, ``ground`` and ``execute`` take.

On disk, for a snapshot called ``now``::

    now.png                       the main camera's RGB (what users pass as --scene now.png)
    now.snapshot.json             this model (schema stagecraft.snapshot v1)
    now.<camera>.rgb.png          RGB of each camera
    now.<camera>.depth.png        16-bit depth, millimetres (depth_scale 0.001), 0 = invalid
    now.<camera>.seg.png          16-bit segmentation ids (simulator only), see ``segmentation``

Paths inside the JSON are relative to the JSON file's folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from stagecraft_cli.episodes.model import CameraCalibration, Inventory
from stagecraft_cli.errors import BadInput

SNAPSHOT_SCHEMA = {"name": "stagecraft.snapshot", "version": 1}
SUFFIX = ".snapshot.json"


class SnapshotCamera(BaseModel):
    model_config = ConfigDict(extra="forbid")

    rgb: str
    depth: str | None = None
    segmentation: str | None = None
    calibration: CameraCalibration | None = None


class Snapshot(BaseModel):
    model_config = ConfigDict(extra="forbid")

    schema_: dict = Field(default_factory=lambda: dict(SNAPSHOT_SCHEMA), alias="schema")
    tool_version: str
    task: str | None = None
    main_camera: str
    cameras: dict[str, SnapshotCamera]
    inventory: Inventory | None = Field(None, description="ground truth, when the source knows it")
    segmentation: dict[str, str] = Field(default_factory=dict,
                                         description="segmentation id (as string) -> object name")
    metadata: dict = Field(default_factory=dict)


def sidecar_for(png: str | Path) -> Path:
    """``now.png`` -> ``now.snapshot.json``."""
    p = Path(png)
    stem = p.name[: -len(p.suffix)] if p.suffix else p.name
    return p.with_name(stem + SUFFIX)


def load_snapshot(path: str | Path) -> tuple[Snapshot, Path]:
    """Load ``now.snapshot.json``, or ``now.png``'s sidecar. Returns (snapshot, its folder)."""
    p = Path(path)
    js = p if p.name.endswith(SUFFIX) else sidecar_for(p)
    if not js.is_file():
        raise BadInput("no snapshot file beside it (expected "
                       f"{js.name})", path=p)
    try:
        snap = Snapshot.model_validate_json(js.read_text())
    except Exception as e:  # pydantic ValidationError or JSON error
        raise BadInput(f"snapshot file is invalid ({str(e).splitlines()[0]})", path=js) from None
    return snap, js.parent


def read_rgb(path: str | Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise BadInput("image is unreadable", path=path)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth_png(path: str | Path, depth_scale: float = 0.001) -> np.ndarray:
    """16-bit PNG -> float32 metres (0 = invalid stays 0)."""
    import cv2

    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None or d.dtype != np.uint16 or d.ndim != 2:
        raise BadInput("depth image is unreadable or not a 16-bit single-channel PNG", path=path)
    return d.astype(np.float32) * np.float32(depth_scale)
