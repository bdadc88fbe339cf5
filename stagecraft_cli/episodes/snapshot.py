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

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from stagecraft_cli import __version__
from stagecraft_cli.episodes.model import CameraCalibration, Episode, Inventory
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


@dataclass
class SceneFrame:
    """One camera's images of a scene (what ``write_snapshot`` takes per camera)."""

    rgb: np.ndarray
    depth: np.ndarray | None = None
    segmentation: np.ndarray | None = None
    calibration: CameraCalibration | None = None


def snapshot_paths(png: Path, cameras) -> list[Path]:
    stem = png.name[: -len(png.suffix)] if png.suffix else png.name
    out = [png, png.with_name(stem + SUFFIX)]
    for c in cameras:
        out += [png.with_name(f"{stem}.{c}.{k}.png") for k in ("rgb", "depth", "seg")]
    return out


def write_snapshot(path: str | Path, frames: dict, *, main_camera: str, task: str | None,
                   inventory: Inventory | None, segmentation: dict[int, str],
                   metadata: dict, force: bool = False) -> Snapshot:
    """``frames``: camera -> an object with ``rgb``, ``depth`` (metres or None),
    ``segmentation`` (ids or None) and ``calibration`` (or None), such as ``SceneFrame`` or the
    simulator's ``CameraFrame``. All files are written to a temporary folder first and
    moved into place only when every one is complete; existing files need ``force``."""
    import cv2

    png = Path(path)
    if png.suffix.lower() != ".png":
        raise BadInput("the snapshot path must end in .png (e.g. scenes/now.png)", path=png)
    targets = snapshot_paths(png, frames)
    existing = [p for p in targets if p.exists()]
    if existing and not force:
        raise BadInput(f"{existing[0].name} already exists (use --force to overwrite)",
                       path=png.parent)
    png.parent.mkdir(parents=True, exist_ok=True)
    stem = png.name[: -len(png.suffix)]
    tmp = Path(tempfile.mkdtemp(prefix=f".{stem}.", dir=png.parent))
    try:
        cams: dict[str, SnapshotCamera] = {}
        for c, f in frames.items():
            rgb = f"{stem}.{c}.rgb.png"
            cv2.imwrite(str(tmp / rgb), cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
            dep = seg = None
            calib = (None if f.calibration is None
                     else f.calibration.model_copy(update={"depth_scale": 0.001}))
            if f.depth is not None:
                dep = f"{stem}.{c}.depth.png"
                mm = np.clip(np.round(f.depth * 1000.0), 0, 65535).astype(np.uint16)
                cv2.imwrite(str(tmp / dep), mm)
            if f.segmentation is not None:
                seg = f"{stem}.{c}.seg.png"
                cv2.imwrite(str(tmp / seg), f.segmentation.astype(np.uint16))
            cams[c] = SnapshotCamera(rgb=rgb, depth=dep, segmentation=seg, calibration=calib)
        shutil.copyfile(tmp / f"{stem}.{main_camera}.rgb.png", tmp / png.name)
        snap = Snapshot(tool_version=__version__, task=task, main_camera=main_camera,
                        cameras=cams, inventory=inventory,
                        segmentation={str(k): v for k, v in sorted(segmentation.items())},
                        metadata=metadata)
        (tmp / (stem + SUFFIX)).write_text(snap.model_dump_json(by_alias=True, indent=2) + "\n")
        # move the sidecar files first and the .png and .json last, so a reader that finds the
        # JSON finds everything it names
        names = sorted(p.name for p in tmp.iterdir())
        last = [png.name, stem + SUFFIX]
        for n in [n for n in names if n not in last] + last:
            os.replace(tmp / n, png.parent / n)
        return snap
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def snapshot_from_episode(ep: Episode, path: str | Path, *, main_camera: str | None = None,
                          force: bool = False) -> Snapshot:
    """Write an episode's first frame (every camera's RGB, depth where recorded, calibration,
    inventory) as a scene snapshot, so a recorded real-robot scene can be ``--scene`` for
    ``reason``, ``ground`` and ``execute``."""
    if not ep.cameras:
        raise BadInput(f"episode {ep.id} has no camera to make a scene from", path=ep.source.path)
    main = main_camera or ep.cameras[0]
    if main not in ep.cameras:
        raise BadInput(f"episode {ep.id} has no camera {main!r} (has {', '.join(ep.cameras)})",
                       path=ep.source.path)
    frames = {c: SceneFrame(rgb=ep.first_frame(c), depth=ep.depth(c, 0),
                            calibration=ep.calibration.get(c)) for c in ep.cameras}
    frames = {main: frames.pop(main), **frames}
    return write_snapshot(path, frames, main_camera=main, task=ep.task, inventory=ep.inventory,
                          segmentation={}, force=force,
                          metadata={"source": ep.source.model_dump(mode="json"),
                                    "episode": ep.id, "frame": 0})
