"""Benchmark: the first frame of every episode, 2 cameras, from a LeRobot v3.0 dataset.

    python tests/bench/bench_first_frames.py [--episodes 1000] [--size 64] [--frames 5]
                                             [--codec h264] [--repeat 3] [--json OUT]

Three whole processes, each timed from its start to its last frame (imports included), on the
same dataset, in the same run:

  ours    ``open_episodes(path).first_frames()`` (stagecraft's reader, pyarrow + PyAV);
  lerobot ``LeRobotDataset(root=...)[i]`` at each episode's first index, from the real lerobot
          0.4.4 in .venv-lerobot (torchcodec decoding; skipped if that venv is absent);
  floor   a bare loop that reads each episode's from_timestamp (pyarrow) and only seeks to that
          keyframe and decodes its one packet with PyAV (draining the decoder, so that it does
          not wait for the next packet), knowing the layout in advance and checking nothing.

Every process also sums the pixel values of all frames it got, so the three are checked to have
decoded the same frames. The dataset (our writer, smooth images) is cached under
.cache/bench/ and reused. lerobot gets a warm Hugging Face cache (one untimed run first), which
favours it. Each figure is the best of --repeat runs, wall clock and CPU (user + system) time.
Goals (issue 2): ours at least 5x faster than lerobot, and within 1.5x of the floor.

Other first-frame benchmarks (MCAP episodes) can reuse ``time_process`` and ``report``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests"))

from lerobot_compat.env import PYTHON as LEROBOT_PYTHON  # noqa: E402
from lerobot_compat.env import lerobot_env, missing_reason  # noqa: E402

OURS = """
import sys
from stagecraft_cli.episodes import open_episodes
ds = open_episodes(sys.argv[1])
n = total = 0
for _episode, _camera, rgb in ds.first_frames():
    n += 1
    total += int(rgb.sum(dtype="int64"))
print(n, total, len(ds.skipped))
"""

FLOOR = """
import glob, json, sys
import av
import pyarrow.parquet as pq
root = sys.argv[1]
info = json.load(open(root + "/meta/info.json"))
keys = [k for k, f in info["features"].items() if f["dtype"] == "video"]
cols = [f"videos/{k}/{c}" for k in keys for c in ("from_timestamp", "chunk_index", "file_index")]
eps = {}
for f in sorted(glob.glob(root + "/meta/episodes/*/*.parquet")):
    t = pq.ParquetFile(f).read(columns=["episode_index"] + cols).to_pydict()
    for j, e in enumerate(t["episode_index"]):
        eps[e] = {c: t[c][j] for c in cols}
containers, n, total = {}, 0, 0
for e in sorted(eps):
    for k in keys:
        path = root + "/" + info["video_path"].format(
            video_key=k, chunk_index=eps[e][f"videos/{k}/chunk_index"],
            file_index=eps[e][f"videos/{k}/file_index"])
        if path not in containers:
            c = av.open(path)
            containers[path] = (c, c.streams.video[0])
        c, s = containers[path]
        t = eps[e][f"videos/{k}/from_timestamp"]
        c.seek(round(t / s.time_base), stream=s, backward=True)
        packet = next(c.demux(s))  # the episode's keyframe
        frame = (s.codec_context.decode(packet) or s.codec_context.decode(None))[0]
        s.codec_context.flush_buffers()
        rgb = frame.to_ndarray(format="rgb24")
        n += 1
        total += int(rgb.sum(dtype="int64"))
print(n, total, 0)
"""

LEROBOT = """
import sys
from lerobot.datasets.lerobot_dataset import LeRobotDataset
ds = LeRobotDataset("local/bench", root=sys.argv[1])
keys = ds.meta.video_keys
n = total = 0
for start in ds.meta.episodes["dataset_from_index"]:
    item = ds[int(start)]
    for k in keys:
        n += 1
        total += int((item[k] * 255).round().sum().item())
print(n, total, 0)
"""


def dataset(cache: Path, episodes: int, size: int, frames: int, codec: str) -> Path:
    """The benchmark dataset, generated once (our writer renames it into place when done)."""
    root = cache / f"lerobot-v3-{episodes}ep-2cam-{size}px-{frames}f-{codec}"
    if (root / "meta" / "info.json").is_file():
        return root
    import numpy as np

    from stagecraft_cli.episodes.lerobot_write import LeRobotV3Writer
    from stagecraft_cli.episodes.recording import EpisodeRecording

    print(f"generating {root} ...", file=sys.stderr)
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:size, 0:size]
    with LeRobotV3Writer(root, fps=10, codec=codec, force=True) as w:
        for e in range(episodes):
            base = rng.integers(0, 200, 3)
            images = {}
            for j, cam in enumerate(("front", "wrist")):
                imgs = []
                for k in range(frames):
                    im = np.empty((size, size, 3), np.uint8)
                    im[..., 0] = (xx * 2 + base[0] + 3 * k) % 256
                    im[..., 1] = (yy * 2 + base[1] + 40 * j) % 256
                    im[..., 2] = base[2]
                    imgs.append(im)
                images[cam] = imgs
            w.add(EpisodeRecording(
                id=str(e), task=f"task {e % 3}", fps=10, images=images,
                state=rng.random((frames, 4), dtype=np.float32),
                action=rng.random((frames, 4), dtype=np.float32),
                state_names=list("abcd"), action_names=list("wxyz")))
    print(f"generated in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return root


def time_process(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float, str]:
    """(wall s, CPU s of the child, its stdout) for one whole process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{cmd[:3]} failed:\n{proc.stderr[-3000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.stdout.strip()


def summary(runs: list[tuple[float, float, str]]) -> dict:
    outputs = {r[2] for r in runs}
    assert len(outputs) == 1, f"runs disagree: {outputs}"
    n, total, skipped = (int(x) for x in runs[0][2].split())
    return {"wall_s": min(r[0] for r in runs), "cpu_s": min(r[1] for r in runs),
            "walls": [round(r[0], 3) for r in runs], "frames": n, "pixel_sum": total,
            "skipped": skipped}


def report(results: dict[str, dict], goals: list[tuple[str, str, str, float]],
           repeat: int) -> list[str]:
    """Table lines, then one line per goal: (name, other, "faster" | "within", factor)."""
    lines = [f"{'':10} {'wall s':>8} {'cpu s':>8} {'frames':>7}  (best of {repeat} runs)"]
    for name, r in results.items():
        lines.append(f"{name:10} {r['wall_s']:8.3f} {r['cpu_s']:8.3f} {r['frames']:7d}")
    for name, other, kind, factor in goals:
        if other not in results or name not in results:
            continue
        a, b = results[name], results[other]
        if kind == "faster":
            wall, cpu = b["wall_s"] / a["wall_s"], b["cpu_s"] / a["cpu_s"]
            verdict = "ok" if wall >= factor else "MISSED"
            lines.append(f"{other} / {name}: {wall:.2f}x wall, {cpu:.2f}x cpu "
                         f"(goal: {name} >= {factor:g}x faster: {verdict})")
        else:
            wall, cpu = a["wall_s"] / b["wall_s"], a["cpu_s"] / b["cpu_s"]
            verdict = "ok" if wall <= factor else "MISSED"
            lines.append(f"{name} / {other}: {wall:.2f}x wall, {cpu:.2f}x cpu "
                         f"(goal: {name} within {factor:g}x: {verdict})")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--size", type=int, default=64, help="image width and height")
    ap.add_argument("--frames", type=int, default=5, help="frames per episode")
    ap.add_argument("--codec", default="h264", choices=["h264", "av1"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cache", type=Path, default=REPO / ".cache" / "bench")
    ap.add_argument("--no-lerobot", action="store_true", help="skip the lerobot process")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args()

    root = dataset(args.cache, args.episodes, args.size, args.frames, args.codec)
    py = sys.executable
    contestants = {
        "ours": ([py, "-c", OURS, str(root)], None),
        "floor": ([py, "-c", FLOOR, str(root)], None),
    }
    why_not = "--no-lerobot" if args.no_lerobot else missing_reason()
    with tempfile.TemporaryDirectory() as hf_home:
        if why_not is None:
            env = lerobot_env(Path(hf_home))
            contestants["lerobot"] = ([str(LEROBOT_PYTHON), "-c", LEROBOT, str(root)], env)
            time_process(*contestants["lerobot"])  # warm the Hugging Face cache (untimed)
        # Interleaved rounds, so that a busy moment of a shared machine hits all alike.
        runs: dict[str, list] = {name: [] for name in contestants}
        for _ in range(args.repeat):
            for name, (cmd, env) in contestants.items():
                runs[name].append(time_process(cmd, env))
    results = {name: summary(r) for name, r in runs.items()}
    sums = {r["pixel_sum"] for r in results.values()}
    frames = {r["frames"] for r in results.values()}
    assert frames == {2 * args.episodes}, f"frame counts differ: {results}"
    assert len(sums) == 1, "the processes decoded different pixels: " + json.dumps(
        {k: r["pixel_sum"] for k, r in results.items()})

    size_mb = sum(f.stat().st_size for f in root.rglob("*") if f.is_file()) / 1e6
    print(f"dataset: {root.name} ({size_mb:.1f} MB), {os.cpu_count()} CPUs, "
          f"python {sys.version.split()[0]}")
    goals = [("ours", "lerobot", "faster", 5.0), ("ours", "floor", "within", 1.5)]
    for line in report(results, goals, args.repeat):
        print(line)
    if why_not is not None:
        print(f"lerobot: not run ({why_not})")
    if args.json:
        args.json.write_text(json.dumps({"dataset": root.name, "repeat": args.repeat,
                                         "results": results}, indent=2))


if __name__ == "__main__":
    main()
