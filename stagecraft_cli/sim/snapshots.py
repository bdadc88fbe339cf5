"""Write a captured scene in the snapshot layout of ``stagecraft_cli.episodes.snapshot``."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from stagecraft_cli import __version__
from stagecraft_cli.episodes.model import Inventory
from stagecraft_cli.episodes.snapshot import SUFFIX, Snapshot, SnapshotCamera
from stagecraft_cli.errors import BadInput


def snapshot_paths(png: Path, cameras) -> list[Path]:
    stem = png.name[: -len(png.suffix)] if png.suffix else png.name
    out = [png, png.with_name(stem + SUFFIX)]
    for c in cameras:
        out += [png.with_name(f"{stem}.{c}.{k}.png") for k in ("rgb", "depth", "seg")]
    return out


def write_snapshot(path: str | Path, frames: dict, *, main_camera: str, task: str | None,
                   inventory: Inventory | None, segmentation: dict[int, str],
                   metadata: dict, force: bool = False) -> Snapshot:
    """``frames``: camera -> CameraFrame. All files are written to a temporary folder first and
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
            calib = f.calibration.model_copy(update={"depth_scale": 0.001})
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
