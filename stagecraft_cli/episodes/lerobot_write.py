"""Write LeRobot datasets: v3.0 (``LeRobotV3Writer``, what ``record`` uses) and v2.1 (for tests).

The v3.0 output loads in the real lerobot 0.4.4 offline (tests/test_lerobot_compat.py):

- ``meta/info.json`` declares every parquet column (the five defaults included), the cameras as
  ``observation.images.<camera>`` video features with their video info, ``observation.state`` and
  ``action`` with names, and ``next.success`` when any episode has a measured outcome;
- ``meta/tasks.parquet`` keeps the task strings as the pandas index (with pandas' own schema
  metadata, written by hand: pandas is not needed);
- ``meta/episodes/chunk-000/file-000.parquet``: one row per episode, with where its rows and
  frames are, and its stats; ``meta/stats.json``: the same stats over the dataset;
- ``data/chunk-000/file-000.parquet``: one row per frame;
- ``videos/observation.images.<camera>/chunk-000/file-000.mp4``: one stream per camera, all
  episodes back to back, each episode's first frame forced to be a keyframe.

Depth and calibration have no LeRobot convention: they go into ``meta/stagecraft/`` (see
``lerobot_v3.Sidecar``), which lerobot never reads. The inventory goes into the label store
(``meta/stagecraft_labels.json``); the measured outcome is data, not a label: it is the
per-frame ``next.success`` (true on the last frame of a successful episode, false elsewhere) and
the sidecar's ``recorded_outcome``, so ``label --from-data`` can take it over.

Everything is written into a temporary folder beside ``root`` and renamed at ``close()``: a
crash never leaves half a dataset at ``root``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from stagecraft_cli.episodes.labels import JsonLabelStore
from stagecraft_cli.episodes.lerobot_v3 import LABELS_FILE, SIDECAR_FILE, SIDECAR_SCHEMA
from stagecraft_cli.episodes.model import LabelRecord, Outcome
from stagecraft_cli.episodes.recording import EpisodeRecording
from stagecraft_cli.errors import BadInput

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
CAMERA_KEY = "observation.images.{camera}"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
DEPTH_SCALE = 0.001  # metres per unit of the sidecar's 16-bit depth PNGs

# codec argument -> (FFmpeg encoder, options). g: keyframe interval, as lerobot's default of 2,
# so any frame is at most one frame away from a keyframe.
ENCODERS: dict[str, tuple[str, dict[str, str]]] = {
    "h264": ("libx264", {"crf": "23", "g": "2", "preset": "fast", "x264-params": "forced-idr=1"}),
    "av1": ("libsvtav1", {"crf": "30", "g": "2", "preset": "12"}),
}

DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


# --------------------------------------------------------------------------------------------
# Video encoding


class VideoEncoder:
    """One camera's mp4; ``add_episode`` appends frames, the first forced to a keyframe."""

    def __init__(self, path: Path, *, fps: int, codec: str, width: int, height: int):
        import av

        if codec not in ENCODERS:
            raise BadInput(f"unknown video codec {codec!r} (choose from {sorted(ENCODERS)})")
        if width % 2 or height % 2:
            raise BadInput(f"image size {width}x{height}: width and height must be even "
                           "(yuv420p video)")
        name, options = ENCODERS[codec]
        if name == "libsvtav1":
            # SVT-AV1 prints its whole configuration to stderr for every encoder unless told
            # otherwise (1 = errors only); a user's own setting wins.
            os.environ.setdefault("SVT_LOG", "1")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.width, self.height = width, height
        self._container = av.open(str(path), "w")
        self._stream = self._container.add_stream(name, rate=Fraction(fps), options=options)
        self._stream.width, self._stream.height = width, height
        self._stream.pix_fmt = "yuv420p"
        self._stream.codec_context.time_base = Fraction(1, fps)
        self.frames = 0

    def add_episode(self, images: list[np.ndarray]) -> None:
        import av

        for i, img in enumerate(images):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            frame.pts = self.frames
            frame.time_base = self._stream.codec_context.time_base
            if i == 0:
                frame.pict_type = av.video.frame.PictureType.I
            self._container.mux(self._stream.encode(frame))
            self.frames += 1

    def close(self) -> None:
        if self._container is not None:
            self._container.mux(self._stream.encode(None))
            self._container.close()
            self._container = None

    def abort(self) -> None:
        if self._container is not None:
            with contextlib.suppress(Exception):  # the file is thrown away anyway
                self._container.close()
            self._container = None


def video_info(path: Path) -> dict[str, Any]:
    """The ``info`` lerobot keeps for a video feature, read back from the written file."""
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        return {
            "video.height": s.height,
            "video.width": s.width,
            "video.codec": s.codec_context.codec.canonical_name,
            "video.pix_fmt": s.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": int(s.base_rate) if s.base_rate else None,
            "video.channels": 3,
            "has_audio": False,
        }


# --------------------------------------------------------------------------------------------
# Stats (the shape lerobot keeps: per feature min, max, mean, std, count and five quantiles)


def feature_stats(values: np.ndarray) -> dict[str, Any]:
    """Stats of a (T,) or (T, n) array over time; lists of length n (1 for scalars)."""
    a = np.asarray(values)
    if a.ndim == 1:
        a = a[:, None]
    f = a.astype(np.float64)
    out: dict[str, Any] = {
        "min": a.min(axis=0).tolist(),
        "max": a.max(axis=0).tolist(),
        "mean": f.mean(axis=0).tolist(),
        "std": f.std(axis=0).tolist(),
        "count": [int(a.shape[0])],
    }
    for q, v in zip(QUANTILES, np.quantile(f, QUANTILES, axis=0), strict=True):
        out[_qkey(q)] = v.tolist()
    return out


def image_stats(images: list[np.ndarray], max_samples: int = 100) -> dict[str, Any]:
    """Per-channel stats of RGB frames in [0, 1], each of shape (3, 1, 1), as lerobot keeps them.

    Computed exactly from per-channel histograms of the uint8 values (quantiles interpolated
    linearly, as numpy's default), over at most ``max_samples`` evenly spaced frames.
    """
    step = max(1, math.ceil(len(images) / max_samples))
    sample = images[::step]
    h, w = sample[0].shape[:2]
    stride = max(1, math.ceil(max(h, w) / 320))  # large frames: every k-th pixel is plenty
    px = np.stack([im[::stride, ::stride] for im in sample]).reshape(-1, 3)
    values = np.arange(256, dtype=np.float64)
    stats: dict[str, list] = {k: [] for k in ("min", "max", "mean", "std",
                                              *(_qkey(q) for q in QUANTILES))}
    for c in range(3):
        hist = np.bincount(px[:, c], minlength=256).astype(np.float64)
        n = hist.sum()
        nz = np.nonzero(hist)[0]
        mean = float((values * hist).sum() / n)
        stats["min"].append(nz[0] / 255.0)
        stats["max"].append(nz[-1] / 255.0)
        stats["mean"].append(mean / 255.0)
        stats["std"].append(math.sqrt(float(((values - mean) ** 2 * hist).sum() / n)) / 255.0)
        cum = np.cumsum(hist)
        for q in QUANTILES:
            pos = q * (n - 1)
            lo = math.floor(pos)
            v_lo = float(np.searchsorted(cum, lo, side="right"))
            v_hi = float(np.searchsorted(cum, min(lo + 1, n - 1), side="right"))
            stats[_qkey(q)].append((v_lo + (v_hi - v_lo) * (pos - lo)) / 255.0)
    out: dict[str, Any] = {k: [[[float(x)]] for x in v] for k, v in stats.items()}
    out["count"] = [len(sample)]
    return out


def aggregate_stats(per_episode: list[dict[str, Any]]) -> dict[str, Any]:
    """Dataset stats from episode stats: exact min, max, mean, std, count; quantiles are the
    count-weighted mean of the episodes' quantiles (an approximation, as lerobot's is)."""
    counts = np.array([s["count"][0] for s in per_episode], dtype=np.float64)
    n = counts.sum()
    w = (counts / n).reshape((-1,) + (1,) * np.asarray(per_episode[0]["mean"]).ndim)
    means = np.array([s["mean"] for s in per_episode], dtype=np.float64)
    stds = np.array([s["std"] for s in per_episode], dtype=np.float64)
    mean = (w * means).sum(axis=0)
    var = (w * (stds ** 2 + (means - mean) ** 2)).sum(axis=0)
    mins = np.array([s["min"] for s in per_episode])
    maxs = np.array([s["max"] for s in per_episode])
    out: dict[str, Any] = {
        "min": mins.min(axis=0).tolist(), "max": maxs.max(axis=0).tolist(),
        "mean": mean.tolist(), "std": np.sqrt(var).tolist(), "count": [int(n)],
    }
    for q in QUANTILES:
        qs = np.array([s[_qkey(q)] for s in per_episode], dtype=np.float64)
        out[_qkey(q)] = (w * qs).sum(axis=0).tolist()
    return out


def _qkey(q: float) -> str:
    return f"q{round(q * 100):02d}"


# --------------------------------------------------------------------------------------------
# Parquet helpers


def _vector_column(values: np.ndarray, dtype: str):
    """(T, n) -> fixed_size_list<dtype>[n], as Hugging Face datasets stores a fixed sequence."""
    import pyarrow as pa

    a = np.ascontiguousarray(values, dtype=dtype)
    return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), a.shape[1])


def _hf_features(columns: dict[str, tuple[str, int | None]]) -> bytes:
    """The ``huggingface`` schema metadata for the data parquet (column -> (dtype, length))."""
    feats: dict[str, Any] = {}
    for name, (dtype, length) in columns.items():
        value = {"dtype": dtype, "_type": "Value"}
        feats[name] = value if length is None else {"feature": value, "length": length,
                                                    "_type": "List"}
    return json.dumps({"info": {"features": feats}}).encode()


def tasks_table(tasks: list[str]):
    """``meta/tasks.parquet``: task_index with the task strings as the pandas index."""
    import pyarrow as pa

    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    schema = pa.schema([("task_index", pa.int64()), ("__index_level_0__", pa.string())],
                       metadata={b"pandas": json.dumps(pandas_meta).encode()})
    return pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                     "__index_level_0__": pa.array(tasks, pa.string())}, schema=schema)


def write_parquet(table, path: Path) -> None:
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="snappy")


def depth_png(depth: np.ndarray) -> bytes:
    """float32 metres -> 16-bit PNG in millimetres; NaN, <= 0 and > 65.535 m become 0 (invalid)."""
    import cv2

    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise BadInput(f"depth image has shape {d.shape}, expected (H, W)")
    mm = np.round(d / DEPTH_SCALE)
    valid = np.isfinite(mm) & (mm > 0) & (mm <= 65535)
    ok, buf = cv2.imencode(".png", np.where(valid, mm, 0).astype(np.uint16))
    if not ok:
        raise BadInput("could not encode a depth image as PNG")
    return buf.tobytes()


# --------------------------------------------------------------------------------------------
# The v3.0 writer


@dataclass
class _Layout:
    """What the first episode fixes for all later ones."""

    cameras: list[str]
    size: dict[str, tuple[int, int]]  # camera -> (height, width)
    state_names: list[str]
    action_names: list[str]


@dataclass
class _Written:
    rows: list[Any] = field(default_factory=list)  # one pyarrow table per episode
    episodes: list[dict[str, Any]] = field(default_factory=list)
    stats: list[dict[str, dict[str, Any]]] = field(default_factory=list)
    sidecar: dict[str, dict[str, Any]] = field(default_factory=dict)
    calibrations: list[dict[str, Any]] = field(default_factory=list)
    labels: dict[str, LabelRecord] = field(default_factory=dict)
    outcomes: list[Outcome | None] = field(default_factory=list)


def _check_root(root: Path, force: bool) -> None:
    if root.exists() and not root.is_dir():
        raise BadInput("exists and is not a folder", path=root)
    if root.is_dir() and any(root.iterdir()) and not force:
        raise BadInput("folder exists and is not empty (use --force to replace it)", path=root)


class LeRobotV3Writer:
    """Write ``EpisodeRecording`` objects as one LeRobot v3.0 dataset at ``root``.

    ``add(rec)`` for each episode, then ``close()``; or use it as a context manager (an exception
    inside the ``with`` throws the partial dataset away). Episode ids become 0, 1, 2...; each
    recording's own id is kept in the sidecar as ``recording_id``.
    """

    def __init__(self, root: str | Path, *, fps: int, codec: str = "h264",
                 robot_type: str | None = None, force: bool = False):
        self.root = Path(root)
        if float(fps) != int(fps) or int(fps) <= 0:
            raise BadInput(f"fps must be a positive whole number for LeRobot (got {fps})")
        if codec not in ENCODERS:
            raise BadInput(f"unknown video codec {codec!r} (choose from {sorted(ENCODERS)})")
        self.fps = int(fps)
        self.codec = codec
        self.robot_type = robot_type
        self.force = force
        _check_root(self.root, force)
        self.root.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.root.name}.", suffix=".partial",
                                          dir=self.root.parent))
        self._layout: _Layout | None = None
        self._encoders: dict[str, VideoEncoder] = {}
        self._tasks: dict[str, int] = {}
        self._w = _Written()
        self._frames = 0
        self._closed = False

    # -- public ---------------------------------------------------------------------------------

    def add(self, rec: EpisodeRecording) -> None:
        if self._closed:
            raise BadInput("the writer is closed")
        try:
            self._add(rec)
        except BaseException:
            self.abort()
            raise

    def close(self) -> None:
        if self._closed:
            return
        try:
            if not self._w.episodes:
                raise BadInput("no episodes were recorded: nothing to write", path=self.root)
            self._finish()
            self._install()
        except BaseException:
            self.abort()
            raise
        self._closed = True

    def abort(self) -> None:
        """Throw away everything written so far; ``root`` is left as it was."""
        for enc in self._encoders.values():
            enc.abort()
        self._encoders.clear()
        shutil.rmtree(self._tmp, ignore_errors=True)
        self._closed = True

    def __enter__(self) -> LeRobotV3Writer:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # -- per episode ----------------------------------------------------------------------------

    def _validate(self, rec: EpisodeRecording) -> _Layout:
        where = f"episode {rec.id}"
        if abs(float(rec.fps) - self.fps) > 1e-6:
            raise BadInput(f"{where}: recorded at {rec.fps} fps, the dataset is {self.fps} fps")
        n = rec.length
        if n == 0:
            raise BadInput(f"{where}: has no frames")
        state, action = np.asarray(rec.state), np.asarray(rec.action)
        if state.ndim != 2 or action.ndim != 2 or action.shape[0] != n:
            raise BadInput(f"{where}: state and action must be (T, n) arrays of the same length "
                           f"(got {state.shape} and {action.shape})")
        if len(rec.state_names) != state.shape[1] or len(rec.action_names) != action.shape[1]:
            raise BadInput(f"{where}: {len(rec.state_names)} state names for {state.shape[1]} "
                           f"columns, {len(rec.action_names)} action names for "
                           f"{action.shape[1]} columns")
        if not rec.images:
            raise BadInput(f"{where}: has no camera images")
        size = {}
        for cam, frames in rec.images.items():
            if not cam or "/" in cam or cam != cam.strip():
                raise BadInput(f"{where}: camera name {cam!r} cannot be a LeRobot feature name")
            if len(frames) != n:
                raise BadInput(f"{where}: camera {cam!r} has {len(frames)} frames, "
                               f"state has {n}")
            shapes = {np.shape(f) for f in frames}
            if len(shapes) != 1 or len(next(iter(shapes))) != 3 or next(iter(shapes))[2] != 3:
                raise BadInput(f"{where}: camera {cam!r} frames must all be (H, W, 3) RGB "
                               f"(got {sorted(shapes)})")
            if any(np.asarray(f).dtype != np.uint8 for f in frames):
                raise BadInput(f"{where}: camera {cam!r} frames must be uint8")
            size[cam] = next(iter(shapes))[:2]
        for cam, frames in rec.depth.items():
            if cam not in rec.images:
                raise BadInput(f"{where}: depth for camera {cam!r}, which has no images")
            if frames and np.shape(frames[0]) != size[cam]:
                raise BadInput(f"{where}: depth of camera {cam!r} is {np.shape(frames[0])}, "
                               f"its images are {size[cam]}")
        layout = _Layout(list(rec.images), size, list(rec.state_names), list(rec.action_names))
        if self._layout is not None:
            first = self._layout
            if layout.cameras != first.cameras or layout.size != first.size:
                raise BadInput(f"{where}: cameras {layout.size} differ from the first "
                               f"episode's {first.size}")
            if (layout.state_names, layout.action_names) != (first.state_names,
                                                              first.action_names):
                raise BadInput(f"{where}: state or action names differ from the first episode's")
        return layout

    def _add(self, rec: EpisodeRecording) -> None:
        import pyarrow as pa

        layout = self._validate(rec)
        if self._layout is None:
            self._layout = layout
            for cam in layout.cameras:
                h, w = layout.size[cam]
                key = CAMERA_KEY.format(camera=cam)
                path = self._tmp / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0)
                self._encoders[cam] = VideoEncoder(path, fps=self.fps, codec=self.codec,
                                                   width=w, height=h)
        ep = len(self._w.episodes)
        n = rec.length
        task_index = self._tasks.setdefault(rec.task, len(self._tasks))
        start_frame = self._frames
        from_ts = start_frame / self.fps

        # Video: each episode continues the camera's stream, starting on a keyframe.
        video_meta: dict[str, Any] = {}
        stats: dict[str, dict[str, Any]] = {}
        for cam in layout.cameras:
            enc = self._encoders[cam]
            assert enc.frames == start_frame
            enc.add_episode(rec.images[cam])
            key = CAMERA_KEY.format(camera=cam)
            video_meta.update({
                f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                f"videos/{key}/from_timestamp": from_ts,
                f"videos/{key}/to_timestamp": (start_frame + n) / self.fps,
            })
            stats[key] = image_stats(rec.images[cam])

        # Frame rows.
        outcome = rec.outcome if rec.outcome in (Outcome.success, Outcome.failure) else None
        success = np.zeros(n, dtype=bool)
        if outcome is Outcome.success:
            success[-1] = True
        cols = {
            "observation.state": np.asarray(rec.state, dtype=np.float32),
            "action": np.asarray(rec.action, dtype=np.float32),
            "next.success": success,
            "timestamp": (np.arange(n) / self.fps).astype(np.float32),
            "frame_index": np.arange(n, dtype=np.int64),
            "episode_index": np.full(n, ep, dtype=np.int64),
            "index": np.arange(start_frame, start_frame + n, dtype=np.int64),
            "task_index": np.full(n, task_index, dtype=np.int64),
        }
        table = pa.table({
            "observation.state": _vector_column(cols["observation.state"], "float32"),
            "action": _vector_column(cols["action"], "float32"),
            "next.success": pa.array(success),
            "timestamp": pa.array(cols["timestamp"]),
            "frame_index": pa.array(cols["frame_index"]),
            "episode_index": pa.array(cols["episode_index"]),
            "index": pa.array(cols["index"]),
            "task_index": pa.array(cols["task_index"]),
        })
        self._w.rows.append(table)
        for name, values in cols.items():
            stats[name] = feature_stats(values)
        self._w.stats.append(stats)
        self._w.outcomes.append(outcome)

        self._w.episodes.append({
            "episode_index": ep,
            "tasks": [rec.task],
            "length": n,
            "data/chunk_index": 0,
            "data/file_index": 0,
            "dataset_from_index": start_frame,
            "dataset_to_index": start_frame + n,
            **video_meta,
        })

        # Sidecar: depth (first frame), calibration, outcome, metadata.
        eid = str(ep)
        side: dict[str, Any] = {"recording_id": rec.id,
                                "recorded_outcome": outcome.value if outcome else None,
                                "outcome_source": rec.outcome_source if outcome else None}
        depth = {}
        for cam, frames in rec.depth.items():
            if not frames:
                continue
            rel = f"depth/episode_{ep:06d}/{cam}.png"
            path = self._tmp / Path(SIDECAR_FILE).parent / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(depth_png(frames[0]))
            depth[cam] = rel
        if depth:
            side["depth"] = depth
            side["depth_scale"] = DEPTH_SCALE
        if rec.calibration:
            cal = {cam: c.model_dump(mode="json") for cam, c in rec.calibration.items()}
            if cal not in self._w.calibrations:
                self._w.calibrations.append(cal)
            side["calibration"] = self._w.calibrations.index(cal)
        if rec.metadata:
            side["metadata"] = json.loads(json.dumps(rec.metadata, default=str))
        self._w.sidecar[eid] = side
        if rec.inventory is not None:
            self._w.labels[eid] = LabelRecord(inventory=rec.inventory)
        self._frames += n

    # -- at close -------------------------------------------------------------------------------

    def _finish(self) -> None:
        import pyarrow as pa

        tmp, layout = self._tmp, self._layout
        assert layout is not None
        for enc in self._encoders.values():
            enc.close()
        with_success = any(o is not None for o in self._w.outcomes)

        # data/
        data = pa.concat_tables(self._w.rows)
        if not with_success:
            data = data.drop_columns(["next.success"])
        n_state, n_action = len(layout.state_names), len(layout.action_names)
        hf = {"observation.state": ("float32", n_state), "action": ("float32", n_action)}
        if with_success:
            hf["next.success"] = ("bool", None)
        hf.update({"timestamp": ("float32", None), "frame_index": ("int64", None),
                   "episode_index": ("int64", None), "index": ("int64", None),
                   "task_index": ("int64", None)})
        data = data.replace_schema_metadata({b"huggingface": _hf_features(hf)})
        write_parquet(data, tmp / DATA_PATH.format(chunk_index=0, file_index=0))

        # meta/tasks.parquet
        tasks = sorted(self._tasks, key=self._tasks.__getitem__)
        write_parquet(tasks_table(tasks), tmp / "meta" / "tasks.parquet")

        # meta/episodes/ with per-episode stats
        if not with_success:
            for s in self._w.stats:
                s.pop("next.success", None)
        rows = []
        for ep, stats in zip(self._w.episodes, self._w.stats, strict=True):
            row = dict(ep)
            for feat, st in stats.items():
                for k, v in st.items():
                    row[f"stats/{feat}/{k}"] = v
            row["meta/episodes/chunk_index"] = 0
            row["meta/episodes/file_index"] = 0
            rows.append(row)
        write_parquet(pa.Table.from_pylist(rows), tmp / EPISODES_PATH)

        # meta/stats.json
        feats = list(self._w.stats[0])
        stats_json = {f: aggregate_stats([s[f] for s in self._w.stats]) for f in feats}
        for f in ("next.success",):
            if f in stats_json:  # bools: min and max as bools, as lerobot keeps them
                stats_json[f]["min"] = [bool(v) for v in stats_json[f]["min"]]
                stats_json[f]["max"] = [bool(v) for v in stats_json[f]["max"]]
        _write_json(tmp / "meta" / "stats.json", stats_json)

        # meta/info.json
        features: dict[str, Any] = {
            "observation.state": {"dtype": "float32", "shape": [n_state],
                                  "names": layout.state_names},
            "action": {"dtype": "float32", "shape": [n_action], "names": layout.action_names},
        }
        for cam in layout.cameras:
            key = CAMERA_KEY.format(camera=cam)
            h, w = layout.size[cam]
            features[key] = {"dtype": "video", "shape": [h, w, 3],
                             "names": ["height", "width", "channels"],
                             "info": video_info(self._encoders[cam].path)}
        if with_success:
            features["next.success"] = {"dtype": "bool", "shape": [1], "names": None}
        features.update(json.loads(json.dumps(DEFAULT_FEATURES)))
        n_eps = len(self._w.episodes)
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": self.robot_type,
            "total_episodes": n_eps,
            "total_frames": self._frames,
            "total_tasks": len(tasks),
            "chunks_size": 1000,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": self.fps,
            "splits": {"train": f"0:{n_eps}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": features,
        }
        _write_json(tmp / "meta" / "info.json", info)

        # meta/stagecraft/ and the label store
        _write_json(tmp / SIDECAR_FILE, {"schema": SIDECAR_SCHEMA,
                                         "calibrations": self._w.calibrations,
                                         "episodes": self._w.sidecar})
        if self._w.labels:
            JsonLabelStore(tmp / LABELS_FILE).write(self._w.labels)

    def _install(self) -> None:
        """Put the finished folder at ``root`` (replacing it only under ``force``)."""
        root = self.root
        _check_root(root, self.force)
        old = None
        if root.is_dir():
            if any(root.iterdir()):
                old = Path(tempfile.mkdtemp(prefix=f".{root.name}.", suffix=".old",
                                            dir=root.parent))
                old.rmdir()
                os.replace(root, old)
            else:
                root.rmdir()
        os.replace(self._tmp, root)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def _write_json(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=4, ensure_ascii=False) + "\n")


# --------------------------------------------------------------------------------------------
# v2.1 (for tests and fixtures: lerobot 0.4.4 no longer writes it)


def write_lerobot_v21(root: str | Path, recordings: list[EpisodeRecording], *, fps: int,
                      codec: str = "h264", robot_type: str | None = None) -> Path:
    """Write ``recordings`` as a LeRobot v2.1 dataset (one parquet and one mp4 per episode and
    camera, ``meta/episodes.jsonl``, ``meta/tasks.jsonl``). Returns ``root``."""
    import pyarrow as pa

    root = Path(root)
    _check_root(root, force=False)
    if not recordings:
        raise BadInput("no episodes to write")
    first = recordings[0]
    tasks: dict[str, int] = {}
    episodes, frames = [], 0
    data_tpl = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
    video_tpl = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
    for ep, rec in enumerate(recordings):
        n = rec.length
        ti = tasks.setdefault(rec.task, len(tasks))
        for cam, imgs in rec.images.items():
            key = CAMERA_KEY.format(camera=cam)
            h, w = np.shape(imgs[0])[:2]
            enc = VideoEncoder(root / video_tpl.format(episode_chunk=ep // 1000, video_key=key,
                                                       episode_index=ep),
                               fps=fps, codec=codec, width=w, height=h)
            enc.add_episode(imgs)
            enc.close()
        success = np.zeros(n, dtype=bool)
        if rec.outcome is Outcome.success:
            success[-1] = True
        table = pa.table({
            "observation.state": _vector_column(np.asarray(rec.state), "float32"),
            "action": _vector_column(np.asarray(rec.action), "float32"),
            "next.success": pa.array(success),
            "timestamp": pa.array((np.arange(n) / fps).astype(np.float32)),
            "frame_index": pa.array(np.arange(n, dtype=np.int64)),
            "episode_index": pa.array(np.full(n, ep, dtype=np.int64)),
            "index": pa.array(np.arange(frames, frames + n, dtype=np.int64)),
            "task_index": pa.array(np.full(n, ti, dtype=np.int64)),
        })
        write_parquet(table, root / data_tpl.format(episode_chunk=ep // 1000, episode_index=ep))
        episodes.append({"episode_index": ep, "tasks": [rec.task], "length": n})
        frames += n
    features: dict[str, Any] = {
        "observation.state": {"dtype": "float32", "shape": [np.shape(first.state)[1]],
                              "names": list(first.state_names)},
        "action": {"dtype": "float32", "shape": [np.shape(first.action)[1]],
                   "names": list(first.action_names)},
    }
    for cam, imgs in first.images.items():
        h, w = np.shape(imgs[0])[:2]
        features[CAMERA_KEY.format(camera=cam)] = {
            "dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
            "info": {"video.fps": fps, "video.height": h, "video.width": w,
                     "video.channels": 3, "video.codec": codec, "video.pix_fmt": "yuv420p",
                     "video.is_depth_map": False, "has_audio": False}}
    features["next.success"] = {"dtype": "bool", "shape": [1], "names": None}
    features.update(json.loads(json.dumps(DEFAULT_FEATURES)))
    info = {
        "codebase_version": "v2.1", "robot_type": robot_type,
        "total_episodes": len(recordings), "total_frames": frames, "total_tasks": len(tasks),
        "total_videos": len(recordings) * len(first.images),
        "total_chunks": (len(recordings) - 1) // 1000 + 1, "chunks_size": 1000, "fps": fps,
        "splits": {"train": f"0:{len(recordings)}"},
        "data_path": data_tpl, "video_path": video_tpl, "features": features,
    }
    _write_json(root / "meta" / "info.json", info)
    (root / "meta" / "episodes.jsonl").write_text(
        "".join(json.dumps(e) + "\n" for e in episodes))
    (root / "meta" / "tasks.jsonl").write_text(
        "".join(json.dumps({"task_index": i, "task": t}) + "\n" for t, i in tasks.items()))
    return root
