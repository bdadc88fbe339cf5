"""Shared by the LeRobot tests: small seeded recordings, bare PyAV decoding, folder snapshots."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from stagecraft_cli.episodes.model import CameraCalibration, Inventory, Outcome
from stagecraft_cli.episodes.recording import EpisodeRecording

H, W = 32, 48
OUTCOMES = [Outcome.success, Outcome.failure, None]


def image(ep: int, cam: int, i: int, h: int = H, w: int = W) -> np.ndarray:
    """A smooth gradient with a bright square that moves with the frame index (codec-friendly)."""
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.empty((h, w, 3), np.uint8)
    img[..., 0] = 30 + (xx * 150) // w
    img[..., 1] = 30 + (yy * 150) // h + 10 * cam
    img[..., 2] = 40 + 25 * (ep % 6)
    x0 = 2 + 3 * i
    img[4:14, x0:x0 + 10] = (230, 220, 60 + 60 * cam)
    return img


def recording(ep: int, n: int = 5, *, cameras: tuple[str, ...] = ("front", "wrist"),
              outcome: Outcome | None | str = "cycle", depth: bool = True,
              h: int = H, w: int = W) -> EpisodeRecording:
    rng = np.random.default_rng(ep)
    depth_maps = {}
    if depth:
        d = np.full((h, w), 0.8 + 0.01 * ep, np.float32)
        d[0, 0], d[0, 1] = np.nan, 0.0  # invalid pixels stay invalid
        depth_maps = {cameras[0]: [d]}
    calib = {c: CameraCalibration(width=w, height=h, fx=40.0 + k, fy=40.0, cx=w / 2, cy=h / 2,
                                  base_T_camera=np.eye(4).tolist())
             for k, c in enumerate(cameras)}
    return EpisodeRecording(
        id=f"rec-{ep}", task=["pick the red cup", "clear the table"][ep % 2], fps=10,
        images={c: [image(ep, k, i, h, w) for i in range(n)] for k, c in enumerate(cameras)},
        state=rng.random((n, 3), dtype=np.float32),
        action=rng.random((n, 2), dtype=np.float32),
        state_names=["j0", "j1", "j2"], action_names=["dx", "dy"],
        depth=depth_maps, calibration=calib,
        outcome=OUTCOMES[ep % 3] if outcome == "cycle" else outcome, outcome_source="sim",
        inventory=Inventory.from_names(["red_cup", f"block_{ep}"], source="sim"),
        metadata={"seed": ep, "preset": "test"},
    )


def decode_all(path: Path) -> list[tuple[float, np.ndarray]]:
    """Every frame of an mp4 decoded front to back with bare PyAV: (time in s, RGB)."""
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        return [(float(f.pts * s.time_base), f.to_ndarray(format="rgb24")) for f in c.decode(s)]


def keyframe_times(path: Path) -> set[float]:
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        return {round(float(p.pts * s.time_base), 4) for p in c.demux(s)
                if p.pts is not None and p.is_keyframe}


def snapshot(root: Path) -> dict[str, tuple[int, int]]:
    """(size, mtime) of every file and folder under root, to show nothing was written."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = p.stat()
            out[str(p.relative_to(root))] = (st.st_size, st.st_mtime_ns)
    return out
