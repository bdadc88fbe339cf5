"""First frames of many MCAP episodes: StageCraft's reader against a bare floor.

    python tests/bench/bench_mcap_first_frames.py [--episodes 100] [--frames 30] [--size 320x240]

Writes the episodes (own layout: two JPEG cameras, 16UC1 depth on one, joint states and actions)
into a temporary folder, then times, in one process, alternating, ``--repeats`` times each:

- ours:  ``McapEpisodes(folder).first_frames()`` (discovery, index, episode id, first message
         of each camera, protobuf + JPEG decode to RGB);
- floor: for each file, ``mcap.reader.SeekingReader.iter_messages(topics=[both cameras])`` in
         log-time order until each topic's first message, then the same protobuf field read and
         JPEG decode (it knows the file list and topic names in advance).

Prints the median and best of each and their ratio. Both read warm files (page cache).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def write_episodes(root: Path, n: int, frames: int, width: int, height: int) -> float:
    from stagecraft_cli.episodes.mcap_episode import McapFolderWriter
    from stagecraft_cli.episodes.model import CameraCalibration
    from stagecraft_cli.episodes.recording import EpisodeRecording

    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:height, 0:width]
    base = np.stack([x * 255 // width, y * 255 // height, (x + y) % 256], axis=2)
    t0 = time.perf_counter()
    w = McapFolderWriter(root, start_time_ns=1_700_000_000_000_000_000)
    cal = CameraCalibration(width=width, height=height, fx=0.8 * width, fy=0.8 * width,
                            cx=width / 2, cy=height / 2, base_T_camera=np.eye(4).tolist())
    for e in range(n):
        noise = rng.integers(0, 30, size=(height, width, 3))
        imgs = [((base + noise + 3 * i) % 256).astype(np.uint8) for i in range(frames)]
        depth = [np.full((height, width), 0.8 + 0.001 * i, np.float32) for i in range(frames)]
        w.add(EpisodeRecording(
            id=f"episode_{e:04d}", task="bench", fps=10.0,
            images={"front": imgs, "wrist": [im[::-1].copy() for im in imgs]},
            depth={"front": depth},
            state=rng.normal(size=(frames, 8)).astype(np.float32),
            action=rng.normal(size=(frames, 7)).astype(np.float32),
            state_names=[f"q{i}" for i in range(8)], action_names=[f"a{i}" for i in range(7)],
            calibration={"front": cal, "wrist": cal}))
    w.close()
    return time.perf_counter() - t0


def ours(root: Path) -> dict:
    from stagecraft_cli.episodes.mcap_folder import McapEpisodes

    return {(eid, cam): img for eid, cam, img in McapEpisodes(root).first_frames()}


def floor(files: list[Path], topics: list[str]) -> dict:
    import cv2
    from mcap.reader import SeekingReader

    from stagecraft_cli.episodes.mcap_episode import ProtoSchema

    out = {}
    proto = None
    for p in files:
        with open(p, "rb") as f:
            r = SeekingReader(f)
            for schema, channel, msg in r.iter_messages(topics=topics):
                cam = channel.topic.split("/")[2]
                if (p.stem, cam) in out:
                    continue
                if proto is None:
                    proto = ProtoSchema(schema.data)
                jpeg = proto.decode(schema.name, msg.data)["data"]
                bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
                out[p.stem, cam] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                if len(out) == 2 * (files.index(p) + 1):
                    break
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--frames", type=int, default=30, help="frames per episode (10 fps)")
    ap.add_argument("--size", default="320x240", help="camera WxH")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--dir", type=Path, help="write the episodes here (default: a temp dir)")
    args = ap.parse_args(argv)
    width, height = (int(v) for v in args.size.split("x"))

    with tempfile.TemporaryDirectory(prefix="bench-mcap-") as tmp:
        root = args.dir or Path(tmp) / "episodes"
        wrote = write_episodes(root, args.episodes, args.frames, width, height)
        files = sorted(root.glob("*.mcap"))
        size = sum(p.stat().st_size for p in files)
        print(f"wrote {len(files)} episodes ({args.frames} frames, 2 cameras {width}x{height} "
              f"JPEG + 16UC1 depth) in {wrote:.1f} s, {size / 1e6:.1f} MB "
              f"({size / len(files) / 1e6:.2f} MB each)")
        topics = ["/camera/front/image", "/camera/wrist/image"]
        import cv2  # noqa: F401  (import cost outside the timings, for both)

        a, b = ours(root), floor(files, topics)  # warm-up, and the same frames from both
        assert a.keys() == b.keys() and len(a) == 2 * len(files)
        assert all(np.array_equal(a[k], b[k]) for k in a), "ours and the floor disagree"
        t_ours, t_floor = [], []
        for _ in range(args.repeats):
            t = time.perf_counter()
            ours(root)
            t_ours.append(time.perf_counter() - t)
            t = time.perf_counter()
            floor(files, topics)
            t_floor.append(time.perf_counter() - t)
        mo, mf = statistics.median(t_ours), statistics.median(t_floor)
        n = len(files)
        print(f"ours : median {mo * 1e3:7.1f} ms  best {min(t_ours) * 1e3:7.1f} ms  "
              f"({mo / n * 1e3:.2f} ms per episode)")
        print(f"floor: median {mf * 1e3:7.1f} ms  best {min(t_floor) * 1e3:7.1f} ms  "
              f"({mf / n * 1e3:.2f} ms per episode)")
        print(f"ratio ours/floor: median {mo / mf:.2f}x, best {min(t_ours) / min(t_floor):.2f}x"
              f"  ({args.repeats} alternating runs, python {sys.version.split()[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
