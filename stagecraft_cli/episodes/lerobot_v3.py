"""Read LeRobot datasets in format v3.0 (and, through the shared base, v2.1) without lerobot.

Layout of v3.0 (see docs/formats-lerobot.md)::

    meta/info.json                         features, fps, paths, totals
    meta/tasks.parquet                     task strings (the pandas index) -> task_index
    meta/episodes/chunk-XXX/file-XXX.parquet
                                           one row per episode: where its rows and frames are
    data/chunk-XXX/file-XXX.parquet        one row per frame (state, action, timestamp, ...)
    videos/<key>/chunk-XXX/file-XXX.mp4    many episodes back to back in one mp4

A frame of episode ``e`` sits in its mp4 at ``from_timestamp(e) + timestamp`` (within
``TOLERANCE_S``), and every episode starts on a keyframe, so the first frame of an episode costs
one seek and the decoding of one keyframe. Metadata is read with pyarrow, only the columns needed.

Stagecraft's own additions never touch lerobot's files (lerobot reads only the files it knows):
labels in ``meta/stagecraft_labels.json`` (``labels.py``), depth and calibration in
``meta/stagecraft/`` (``Sidecar`` below, written by ``lerobot_write.py``).

Reading never writes anything.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from stagecraft_cli.errors import BadInput, EpisodeError

if TYPE_CHECKING:  # imported where used: first_frames() needs no pydantic model
    from stagecraft_cli.episodes.labels import JsonLabelStore
    from stagecraft_cli.episodes.model import CameraCalibration, Episode, LabelRecord, Outcome

TOLERANCE_S = 1e-4
MAX_OPEN_VIDEOS = 64
LABELS_FILE = "meta/stagecraft_labels.json"
SIDECAR_DIR = "meta/stagecraft"
SIDECAR_FILE = "meta/stagecraft/episodes.json"
SIDECAR_SCHEMA = {"name": "stagecraft.lerobot-sidecar", "version": 1}
CAMERA_PREFIXES = ("observation.images.", "observation.image.", "observation.")
# Per-episode outcome columns some datasets carry in meta/episodes (checked in this order).
EPISODE_SUCCESS_COLUMNS = ("success", "is_success", "episode_success", "next.success")


# --------------------------------------------------------------------------------------------
# Small helpers shared by the v3.0 and v2.1 readers


def load_info(root: Path) -> dict[str, Any]:
    """``meta/info.json``, checked for what the readers rely on."""
    path = root / "meta" / "info.json"
    if not path.is_file():
        raise BadInput("missing meta/info.json: not a LeRobot dataset", path=root)
    try:
        info = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as e:
        raise BadInput(f"not valid JSON ({str(e).splitlines()[0]})", path=path) from None
    if not isinstance(info, dict):
        raise BadInput("not a JSON object", path=path)
    for key in ("codebase_version", "features", "fps"):
        if key not in info:
            raise BadInput(f"has no {key!r}", path=path)
    if not isinstance(info["features"], dict):
        raise BadInput("'features' is not an object", path=path)
    try:
        fps = float(info["fps"])
    except (TypeError, ValueError):
        fps = float("nan")
    if not math.isfinite(fps) or fps <= 0:
        raise BadInput(f"'fps' is not a positive number ({info['fps']!r})", path=path)
    return info


def camera_names(keys: list[str]) -> dict[str, str]:
    """Short camera names for feature keys: ``observation.images.front`` -> ``front``.

    Returns ``{short: key}``; where two keys would get the same short name, the keys are used.
    """
    def short(key: str) -> str:
        for prefix in CAMERA_PREFIXES:
            if key.startswith(prefix) and len(key) > len(prefix):
                return key[len(prefix):]
        return key

    shorts = [short(k) for k in keys]
    if len(set(shorts)) != len(shorts):
        return {k: k for k in keys}
    return dict(zip(shorts, keys, strict=True))


def read_parquet(path: Path, columns: list[str] | None = None, *, episode: str | None = None,
                 skip_prefix: str | None = None):
    """A pyarrow table, or a one-line error naming the file.

    A missing column of ``columns`` is an error too; columns whose names start with
    ``skip_prefix`` are not read. Uses ``ParquetFile`` rather than ``read_table``, which would
    import pyarrow's dataset and compute modules (about 0.1 s).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not path.is_file():
        if episode is None:
            raise BadInput("missing parquet file", path=path)
        raise EpisodeError("missing parquet file", path=path, episode=episode)
    try:
        f = pq.ParquetFile(path)
        names = f.schema_arrow.names
        if columns is not None:
            missing = [c for c in columns if c not in names]
            if missing:
                msg = f"parquet file has no column {missing[0]!r}"
                if episode is None:
                    raise BadInput(msg, path=path)
                raise EpisodeError(msg, path=path, episode=episode)
        elif skip_prefix is not None:
            columns = [c for c in names if not c.startswith(skip_prefix)]
        return f.read(columns=columns)
    except (pa.ArrowException, OSError, KeyError, ValueError) as e:
        msg = f"unreadable parquet file ({str(e).splitlines()[0]})"
        if episode is None:
            raise BadInput(msg, path=path) from None
        raise EpisodeError(msg, path=path, episode=episode) from None


def task_strings(table) -> dict[int, str]:
    """``task_index -> task`` from a tasks table.

    lerobot writes ``meta/tasks.parquet`` from a pandas frame whose index is the task string, so
    the strings sit in the index column named by the pandas metadata (often
    ``__index_level_0__``); other writers use a plain ``task`` column.
    """
    names = table.column_names
    col = None
    if "task" in names:
        col = "task"
    else:
        meta = (table.schema.metadata or {}).get(b"pandas")
        if meta:
            try:
                index_cols = json.loads(meta).get("index_columns", [])
            except (json.JSONDecodeError, UnicodeDecodeError):
                index_cols = []
            col = next((c for c in index_cols if isinstance(c, str) and c in names), None)
        if col is None and "__index_level_0__" in names:
            col = "__index_level_0__"
    if col is None or "task_index" not in names:
        raise ValueError("no task strings (neither a pandas index nor a 'task' column) "
                         "or no task_index column")
    return {int(i): str(t) for i, t in zip(table.column("task_index").to_pylist(),
                                           table.column(col).to_pylist(), strict=True)}


# --------------------------------------------------------------------------------------------
# Video


class VideoFile:
    """One mp4, opened once; frames by timestamp (seek to the keyframe at or before, decode on)."""

    def __init__(self, path: Path):
        self.path = path
        self._container = None
        self._stream = None
        self.duration_s: float | None = None

    def open(self) -> None:
        if self._container is not None:
            return
        import av

        if not self.path.is_file():
            raise BadInput("missing video file", path=self.path)
        try:
            container = av.open(str(self.path), "r")
        except (av.FFmpegError, OSError, ValueError) as e:
            raise BadInput(f"unreadable video ({_av_message(e)})", path=self.path) from None
        if not container.streams.video:
            container.close()
            raise BadInput("unreadable video (no video stream)", path=self.path)
        stream = container.streams.video[0]
        # One frame per seek: threads only add latency and frame delay here.
        stream.thread_type = "SLICE"
        stream.thread_count = 1
        self._tb = float(stream.time_base)
        if stream.duration is not None and stream.time_base is not None:
            self.duration_s = float(stream.duration * stream.time_base)
        elif container.duration is not None:
            self.duration_s = container.duration / 1_000_000
        self._container, self._stream = container, stream

    def frame_at(self, t: float, *, tolerance_s: float = TOLERANCE_S) -> np.ndarray:
        """RGB frame presented at ``t`` seconds (within ``tolerance_s``)."""
        frame = self._keyframe_at(t, tolerance_s)
        if frame is None:
            frame = self._decode_at(t, tolerance_s)
        return frame.to_ndarray(format="rgb24")

    def _keyframe_at(self, t: float, tolerance_s: float):
        """Fast path for a frame that is itself a keyframe (every episode's first frame): seek,
        decode that one packet and drain the decoder, instead of decoding on until the decoder's
        reordering delay lets the frame out. The same pixels; None if the frame is no keyframe."""
        import av

        if self._container is None:
            self.open()
        tb = self._tb
        codec = self._stream.codec_context
        try:
            self._container.seek(int(math.floor(t / tb + 0.5)), stream=self._stream,
                                 backward=True, any_frame=False)
            for packet in self._container.demux(self._stream):
                if packet.pts is None or not packet.is_keyframe or \
                        abs(packet.pts * tb - t) > tolerance_s:
                    return None
                frames = codec.decode(packet) or codec.decode(None)
                codec.flush_buffers()
                for frame in frames:
                    if frame.pts is not None and abs(frame.pts * tb - t) <= tolerance_s:
                        return frame
                return None
        except av.FFmpegError as e:
            raise BadInput(f"frame at t={t:.4f}s is not decodable ({_av_message(e)})",
                           path=self.path) from None
        return None

    def first_frame(self) -> np.ndarray:
        """The first frame in presentation order (for one-episode files)."""
        return self.frame_at(self._start_time(), tolerance_s=float("inf"))

    def _start_time(self) -> float:
        self.open()
        st = self._stream
        return float(st.start_time * st.time_base) if st.start_time is not None else 0.0

    def _decode_at(self, t: float, tolerance_s: float):
        import av

        self.open()
        tb = self._tb
        target = int(math.floor(t / tb + 0.5))
        back = 0
        try:
            while True:
                seek_to = max(target - back, 0)
                self._container.seek(seek_to, stream=self._stream, backward=True,
                                     any_frame=False)
                # Retry from earlier while there is an earlier place to seek to.
                frame = self._scan(t, tolerance_s, may_retry=back == 0 or seek_to > 0)
                if frame is not None:
                    return frame
                # The demuxer landed past the frame (its index keys on decode time): go back.
                back = max(2 * back, math.ceil(1 / tb))
        except av.FFmpegError as e:
            raise BadInput(f"frame at t={t:.4f}s is not decodable ({_av_message(e)})",
                           path=self.path) from None

    def _scan(self, t: float, tolerance_s: float, *, may_retry: bool):
        """Decode forward from the current position to the frame at ``t``; None: seek earlier."""
        tb = self._tb
        first = True
        for frame in self._container.decode(self._stream):
            if frame.pts is None:
                continue
            ft = frame.pts * tb
            if ft > t + tolerance_s:
                if first and may_retry:
                    return None
                raise BadInput(f"no frame at t={t:.4f}s (the nearest is at {ft:.4f}s)",
                               path=self.path)
            first = False
            if ft >= t - tolerance_s:
                return frame
        end = f"{self.duration_s:.4f}s" if self.duration_s is not None else "an unknown time"
        raise BadInput(f"no frame at t={t:.4f}s (the video ends at {end})", path=self.path)

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
            self._container = self._stream = None


def _av_message(e: Exception) -> str:
    msg = str(e).splitlines()[0] if str(e) else type(e).__name__
    return msg.replace("\n", " ")


# --------------------------------------------------------------------------------------------
# Stagecraft's sidecar: depth, calibration, recorded outcome and metadata per episode


class Sidecar:
    """``meta/stagecraft/episodes.json`` (written by ``LeRobotV3Writer``)::

        {"schema": {"name": "stagecraft.lerobot-sidecar", "version": 1},
         "calibrations": [{"<camera>": CameraCalibration, ...}, ...],
         "episodes": {"<episode index>": {
             "calibration": 0,                      # index into calibrations, or null
             "depth": {"<camera>": "depth/episode_000000/<camera>.png"},
             "depth_scale": 0.001,                  # metres per PNG unit
             "recorded_outcome": "success" | "failure" | null,
             "outcome_source": "sim",
             "recording_id": "...", "metadata": {...}}}}

    Depth is the first frame's, as a 16-bit PNG (0 = invalid), under ``meta/stagecraft/``.
    """

    def __init__(self, root: Path, doc: dict[str, Any]):
        self.root = root
        self.dir = root / SIDECAR_DIR
        self._episodes: dict[str, dict[str, Any]] = doc.get("episodes", {})
        self._raw_calibrations: list[dict[str, Any]] = doc.get("calibrations", [])
        if not isinstance(self._episodes, dict) or not isinstance(self._raw_calibrations, list):
            raise ValueError("'episodes' must be an object and 'calibrations' a list")
        self._calibrations: list[dict[str, CameraCalibration]] | None = None

    @classmethod
    def load(cls, root: Path) -> Sidecar | None:
        path = root / SIDECAR_FILE
        if not path.is_file():
            return None
        try:
            doc = json.loads(path.read_text())
            if doc.get("schema", {}).get("name") != SIDECAR_SCHEMA["name"]:
                raise ValueError("not a stagecraft.lerobot-sidecar file")
            return cls(root, doc)
        except (json.JSONDecodeError, UnicodeDecodeError, OSError, ValueError, TypeError,
                AttributeError) as e:
            raise BadInput(f"stagecraft sidecar is unreadable ({str(e).splitlines()[0]})",
                           path=path) from None

    def entry(self, episode_id: str) -> dict[str, Any]:
        return self._episodes.get(episode_id, {})

    def calibration(self, episode_id: str) -> dict[str, CameraCalibration]:
        if self._calibrations is None:
            from pydantic import ValidationError

            from stagecraft_cli.episodes.model import CameraCalibration

            try:
                self._calibrations = [
                    {cam: CameraCalibration.model_validate(c) for cam, c in cal.items()}
                    for cal in self._raw_calibrations]
            except (ValidationError, AttributeError) as e:
                raise BadInput("stagecraft sidecar has an invalid calibration "
                               f"({str(e).splitlines()[0]})", path=self.root / SIDECAR_FILE
                               ) from None
        i = self.entry(episode_id).get("calibration")
        if i is None or not 0 <= int(i) < len(self._calibrations):
            return {}
        return dict(self._calibrations[int(i)])

    def depth_cameras(self, episode_id: str) -> list[str]:
        return list(self.entry(episode_id).get("depth", {}))

    def depth(self, episode_id: str, camera: str) -> np.ndarray | None:
        entry = self.entry(episode_id)
        rel = entry.get("depth", {}).get(camera)
        if rel is None:
            return None
        from stagecraft_cli.episodes.snapshot import read_depth_png

        path = self.dir / rel
        if not path.is_file():
            raise EpisodeError("missing depth image", path=path, episode=episode_id)
        return read_depth_png(path, float(entry.get("depth_scale", 0.001)))

    def recorded_outcome(self, episode_id: str) -> tuple[bool, Outcome | None]:
        """(whether the sidecar knows, the outcome or None for unknown)."""
        entry = self.entry(episode_id)
        if "recorded_outcome" not in entry:
            return False, None
        from stagecraft_cli.episodes.model import Outcome

        v = entry["recorded_outcome"]
        return True, (Outcome(v) if v in ("success", "failure") else None)


# --------------------------------------------------------------------------------------------
# The format-neutral part of a LeRobot reader


@dataclass
class EpisodeEntry:
    """What a LeRobot reader knows of one episode before decoding anything."""

    index: int
    tasks: list[str]
    length: int
    data_file: Path
    # Global frame indices [row_from, row_to) in ``data_file``; None: the file holds this episode
    # alone and frame i is row i (v2.1).
    row_from: int | None = None
    row_to: int | None = None
    # camera -> (mp4, where the episode starts in it, in seconds)
    videos: dict[str, tuple[Path, float]] = field(default_factory=dict)
    video_to: dict[str, float] = field(default_factory=dict)  # camera -> where it ends (s)
    # camera -> parquet image column
    image_columns: dict[str, str] = field(default_factory=dict)
    success: bool | None = None  # per-episode success from the data, if the dataset has one
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def id(self) -> str:
        return str(self.index)


class LeRobotBase:
    """Shared by ``LeRobotV3Dataset`` and ``LeRobotV21Dataset``; subclasses build the entries."""

    format = "lerobot"
    one_episode_per_video = False

    def __init__(self, path: str | Path, strict: bool = False):
        self.path = Path(path)
        self.strict = strict
        self.skipped: list[EpisodeError] = []
        self.info = load_info(self.path)
        features = self.info["features"]
        self.fps = float(self.info["fps"])
        dtypes = {k: f.get("dtype") for k, f in features.items() if isinstance(f, dict)}
        # camera short name -> feature key, named over all cameras so that names are unique
        self.camera_keys = camera_names([k for k, d in dtypes.items() if d in ("video", "image")])
        self.video_keys = {c: k for c, k in self.camera_keys.items() if dtypes[k] == "video"}
        self.image_keys = {c: k for c, k in self.camera_keys.items() if dtypes[k] == "image"}
        self._entries: list[EpisodeEntry] | None = None
        self._episodes: list[Episode] | None = None
        self._videos: dict[Path, VideoFile] = {}
        self._timestamps: dict[Path, tuple[int | None, np.ndarray, list[float]]] = {}
        self._image_tables: dict[tuple[Path, str], Any] = {}
        self._sidecar: Sidecar | None = None

    # -- for subclasses -----------------------------------------------------------------------

    def _load_entries(self) -> list[EpisodeEntry]:
        raise NotImplementedError

    def _frame_success(self, entries: list[EpisodeEntry]) -> dict[int, bool]:
        """Episode index -> any(next.success) over its frames, where that feature is declared."""
        raise NotImplementedError

    # -- bad episodes -------------------------------------------------------------------------

    def _bad(self, err: EpisodeError) -> None:
        if self.strict:
            raise err
        self.skipped.append(err)

    def _checked(self, entries: list[EpisodeEntry], bad: dict[int, EpisodeError]
                 ) -> list[EpisodeEntry]:
        """Drop (or, strict, raise for) bad episodes; with none left, raise the first."""
        for i in sorted(bad):
            self._bad(bad[i])
        good = [e for e in entries if e.index not in bad]
        if not good and bad:
            first = bad[min(bad)]
            more = f" (and {len(bad) - 1} more bad episodes)" if len(bad) > 1 else ""
            raise BadInput(first.message + more)
        return good

    # -- EpisodeSet ---------------------------------------------------------------------------

    def entries(self) -> list[EpisodeEntry]:
        if self._entries is None:
            self._sidecar = Sidecar.load(self.path)
            self._entries = self._load_entries()
        return self._entries

    def episodes(self) -> list[Episode]:
        """Every good episode's metadata (labels merged from the label store); no frame decoded."""
        if self._episodes is not None:
            return self._episodes
        entries = self.entries()
        labels = self.label_store().read()
        frame_success = self._frame_success(entries)
        out = []
        for e in entries:
            out.append(self._episode(e, labels.get(e.id), frame_success.get(e.index)))
        self._episodes = out
        return out

    def _episode(self, e: EpisodeEntry, record: LabelRecord | None,
                 frame_success: bool | None) -> Episode:
        from stagecraft_cli.episodes.model import Episode, Outcome, SourceRef

        sidecar = self._sidecar
        known, outcome = sidecar.recorded_outcome(e.id) if sidecar else (False, None)
        if not known:
            success = e.success if e.success is not None else frame_success
            outcome = None if success is None else (Outcome.success if success
                                                    else Outcome.failure)
        files = [e.data_file] + [v[0] for v in e.videos.values()]
        files = list(dict.fromkeys(files))
        metadata: dict[str, Any] = {
            "episode_index": e.index,
            "tasks": e.tasks,
            "camera_keys": {c: self.camera_keys[c] for c in self._cameras(e)},
        }
        if self.info.get("robot_type"):
            metadata["robot_type"] = self.info["robot_type"]
        metadata.update(e.extra)
        if sidecar:
            entry = sidecar.entry(e.id)
            if entry.get("recording_id") is not None:
                metadata["recording_id"] = entry["recording_id"]
            if entry.get("outcome_source"):
                metadata["outcome_source"] = entry["outcome_source"]
            metadata.update(entry.get("metadata", {}))
        return Episode(
            id=e.id,
            task=e.tasks[0] if len(e.tasks) == 1 else " | ".join(e.tasks),
            fps=self.fps,
            length=e.length,
            cameras=self._cameras(e),
            depth_cameras=sidecar.depth_cameras(e.id) if sidecar else [],
            calibration=sidecar.calibration(e.id) if sidecar else {},
            label=record.label if record else None,
            inventory=record.inventory if record else None,
            recorded_outcome=outcome,
            source=SourceRef(format=self.format, path=str(self.path),
                             files=[str(f) for f in files]),
            metadata=metadata,
            access=_Access(self, e),
        )

    def _cameras(self, e: EpisodeEntry) -> list[str]:
        return [c for c in self.camera_keys if c in e.videos or c in e.image_columns]

    def first_frames(self, cameras: list[str] | None = None
                     ) -> Iterator[tuple[str, str, np.ndarray]]:
        """(episode id, camera, RGB) for every good episode, in episode order.

        Each mp4 is opened once; per episode one seek and the decoding of its first keyframe.
        An episode whose frames do not decode is skipped (``skipped``) unless strict.
        """
        entries = self.entries()
        if cameras is not None:
            unknown = [c for c in cameras if c not in self.camera_keys]
            if unknown:
                raise BadInput(f"no camera {unknown[0]!r} (cameras: {list(self.camera_keys)})",
                               path=self.path)
        for e in entries:
            cams = [c for c in (cameras or self._cameras(e)) if c in self._cameras(e)]
            try:
                frames = [(c, self._frame(e, c, 0)) for c in cams]
            except EpisodeError as err:
                self._bad(err)
                continue
            finally:
                if self.one_episode_per_video:
                    for c in cams:
                        self._close_video(e, c)
            for c, rgb in frames:
                yield e.id, c, rgb

    def label_store(self) -> JsonLabelStore:
        from stagecraft_cli.episodes.labels import JsonLabelStore

        return JsonLabelStore(self.path / LABELS_FILE)

    def close(self) -> None:
        for v in self._videos.values():
            v.close()
        self._videos.clear()
        self._image_tables.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- frames ---------------------------------------------------------------------------------

    def _video(self, path: Path) -> VideoFile:
        v = self._videos.get(path)
        if v is None:
            if len(self._videos) >= MAX_OPEN_VIDEOS:  # close the least recently opened
                oldest = next(iter(self._videos))
                self._videos.pop(oldest).close()
            v = self._videos[path] = VideoFile(path)
        return v

    def _close_video(self, e: EpisodeEntry, camera: str) -> None:
        if camera in e.videos:
            v = self._videos.pop(e.videos[camera][0], None)
            if v is not None:
                v.close()

    def _frame(self, e: EpisodeEntry, camera: str, index: int) -> np.ndarray:
        if not 0 <= index < e.length:
            raise EpisodeError(f"has {e.length} frames; there is no frame {index}",
                               path=self.path, episode=e.id)
        try:
            if camera in e.videos:
                path, start = e.videos[camera]
                video = self._video(path)
                if self.one_episode_per_video and index == 0:
                    return video.first_frame()
                return video.frame_at(start + self._timestamp(e, index))
            if camera in e.image_columns:
                return self._image(e, camera, index)
        except EpisodeError:
            raise
        except BadInput as err:
            raise EpisodeError(err.message.removeprefix(f"{err.path}: "), path=err.path,
                               episode=e.id) from None
        raise KeyError(f"episode {e.id} has no camera {camera!r}")

    def _timestamp(self, e: EpisodeEntry, index: int) -> float:
        """The frame's ``timestamp`` from the data parquet (what lerobot seeks by)."""
        cached = self._timestamps.get(e.data_file)
        if cached is None:
            table = read_parquet(e.data_file, ["index", "timestamp"], episode=e.id)
            idx = np.asarray(table.column("index").to_numpy(), dtype=np.int64)
            ts = table.column("timestamp").to_numpy().astype(np.float64).tolist()
            contiguous = bool(len(idx)) and bool(np.all(np.diff(idx) == 1))
            cached = self._timestamps[e.data_file] = (
                int(idx[0]) if contiguous else None, idx, ts)
        first, idx, ts = cached
        if e.row_from is None:
            if index >= len(ts):
                raise EpisodeError(f"frame {index} is not in the data file ({len(ts)} rows)",
                                   path=e.data_file, episode=e.id)
            return ts[index]
        want = e.row_from + index
        if first is not None and 0 <= want - first < len(ts):
            return ts[want - first]
        hits = np.nonzero(idx == want)[0]
        if not len(hits):
            raise EpisodeError(f"frame {index} (index {want}) is not in the data file",
                               path=e.data_file, episode=e.id)
        return ts[int(hits[0])]

    def _image(self, e: EpisodeEntry, camera: str, index: int) -> np.ndarray:
        import cv2

        key = e.image_columns[camera]
        cache_key = (e.data_file, key)
        table = self._image_tables.get(cache_key)
        if table is None:
            self._image_tables.clear()  # keep one image column in memory at a time
            table = read_parquet(e.data_file, ["index", key], episode=e.id)
            self._image_tables[cache_key] = table
        if e.row_from is None:
            hits = [index] if index < table.num_rows else []
        else:
            idx = np.asarray(table.column("index").to_numpy(), dtype=np.int64)
            hits = np.nonzero(idx == e.row_from + index)[0]
        if not len(hits):
            raise EpisodeError(f"frame {index} is not in the data file", path=e.data_file,
                               episode=e.id)
        cell = table.column(key)[int(hits[0])].as_py()
        data = cell.get("bytes") if isinstance(cell, dict) else cell
        if data is None and isinstance(cell, dict) and cell.get("path"):
            p = Path(cell["path"])
            p = p if p.is_absolute() else self.path / p
            data = p.read_bytes() if p.is_file() else None
        img = None
        if data:
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise EpisodeError(f"image {key!r} of frame {index} is not decodable",
                               path=e.data_file, episode=e.id)
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def _depth(self, e: EpisodeEntry, camera: str, index: int) -> np.ndarray | None:
        if index != 0 or self._sidecar is None:
            return None  # only the first frame's depth is kept
        return self._sidecar.depth(e.id, camera)


class _Access:
    """``Episode.access`` for LeRobot episodes."""

    def __init__(self, dataset: LeRobotBase, entry: EpisodeEntry):
        self._dataset = dataset
        self._entry = entry

    def frame(self, camera: str, index: int) -> np.ndarray:
        return self._dataset._frame(self._entry, camera, index)

    def depth(self, camera: str, index: int) -> np.ndarray | None:
        return self._dataset._depth(self._entry, camera, index)


# --------------------------------------------------------------------------------------------
# v3.0


class LeRobotV3Dataset(LeRobotBase):
    """A LeRobot v3.0 dataset folder (the ``EpisodeSet`` shape; see ``model.py``)."""

    format = "lerobot-v3"

    def __init__(self, path: str | Path, strict: bool = False):
        super().__init__(path, strict)
        version = str(self.info["codebase_version"])
        if not version.startswith("v3"):
            raise BadInput(f"codebase_version is {version!r}, not v3.x", path=self.path)
        for key in ("data_path",) + (("video_path",) if self.video_keys else ()):
            if not isinstance(self.info.get(key), str):
                raise BadInput(f"meta/info.json has no {key!r}", path=self.path)

    def _load_entries(self) -> list[EpisodeEntry]:
        root = self.path
        tasks_path = root / "meta" / "tasks.parquet"
        try:
            tasks = task_strings(read_parquet(tasks_path))
        except ValueError as e:
            raise BadInput(str(e), path=tasks_path) from None
        ep_files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
        if not ep_files:
            raise BadInput("no episodes: meta/episodes/ has no parquet files", path=root)

        tables = []
        for f in ep_files:
            cols = read_parquet(f, skip_prefix="stats/").to_pydict()
            need = ["episode_index", "length", "dataset_from_index", "dataset_to_index"]
            missing = [c for c in need if c not in cols]
            if missing:
                raise BadInput(f"episodes parquet has no column {missing[0]!r}", path=f)
            tables.append((f, cols))
        data_tpl, video_tpl = self.info["data_path"], self.info.get("video_path")
        paths: dict[str, Path] = {}  # formatted template -> Path (one object per file)

        def path_of(rel: str) -> Path:
            p = paths.get(rel)
            if p is None:
                p = paths[rel] = root / rel
            return p

        entries: list[EpisodeEntry] = []
        bad: dict[int, EpisodeError] = {}
        for f, cols in tables:
            success_col = next((c for c in EPISODE_SUCCESS_COLUMNS if c in cols), None)
            n_rows = len(cols["episode_index"])
            for j in range(n_rows):
                i = int(cols["episode_index"][j])
                try:
                    data_file = path_of(data_tpl.format(
                        chunk_index=int(_col(cols, "data/chunk_index", j, 0)),
                        file_index=int(_col(cols, "data/file_index", j, 0)),
                        episode_chunk=0, episode_index=i))
                    ep_tasks = _col(cols, "tasks", j, None)
                    if ep_tasks is None:
                        ep_tasks = []
                    elif isinstance(ep_tasks, str):
                        ep_tasks = [ep_tasks]
                    videos, video_to = {}, {}
                    for cam, key in self.video_keys.items():
                        p = f"videos/{key}/"
                        vpath = path_of(video_tpl.format(
                            video_key=key, chunk_index=int(cols[p + "chunk_index"][j]),
                            file_index=int(cols[p + "file_index"][j])))
                        videos[cam] = (vpath, float(cols[p + "from_timestamp"][j]))
                        video_to[cam] = float(cols[p + "to_timestamp"][j])
                    length = int(cols["length"][j])
                    row_from = int(cols["dataset_from_index"][j])
                    row_to = int(cols["dataset_to_index"][j])
                except (KeyError, TypeError, ValueError) as e:
                    bad[i] = EpisodeError(f"episodes parquet row is incomplete (no {e})",
                                          path=f, episode=str(i))
                    continue
                success = cols[success_col][j] if success_col else None
                entries.append(EpisodeEntry(
                    index=i, tasks=[str(t) for t in ep_tasks], length=length,
                    data_file=data_file, row_from=row_from, row_to=row_to, videos=videos,
                    video_to=video_to, image_columns=dict(self.image_keys),
                    success=None if success is None else bool(success)))
        entries.sort(key=lambda e: e.index)

        # Metadata promising episodes that are not listed.
        listed = {e.index for e in entries} | set(bad)
        total = self.info.get("total_episodes")
        if isinstance(total, int):
            for i in range(total):
                if i not in listed:
                    bad[i] = EpisodeError(
                        f"meta/info.json promises {total} episodes but meta/episodes has no "
                        f"row for this one", path=root, episode=str(i))

        self._check_files(entries, bad)
        self._fill_tasks([e for e in entries if not e.tasks and e.index not in bad], tasks, bad)
        return self._checked(entries, bad)

    def _fill_tasks(self, entries: list[EpisodeEntry], tasks: dict[int, str],
                    bad: dict[int, EpisodeError]) -> None:
        """Episodes parquet without a ``tasks`` column: take them from the frames' task_index."""
        for f in dict.fromkeys(e.data_file for e in entries):
            try:
                table = read_parquet(f, ["episode_index", "task_index"])
            except BadInput as err:
                for e in entries:
                    if e.data_file == f:
                        bad[e.index] = EpisodeError(err.message, episode=e.id)
                continue
            eps = np.asarray(table.column("episode_index").to_numpy())
            tix = np.asarray(table.column("task_index").to_numpy())
            for e in entries:
                if e.data_file == f:
                    used = dict.fromkeys(int(t) for t in tix[eps == e.index])
                    e.tasks = [tasks.get(t, f"task {t}") for t in used]

    def _check_files(self, entries: list[EpisodeEntry], bad: dict[int, EpisodeError]) -> None:
        """Data rows and video spans of every episode exist (footers and headers only)."""
        import pyarrow.parquet as pq

        data_rows: dict[Path, int | Exception] = {}
        first_index: dict[Path, int] = {}
        for e in entries:
            first_index[e.data_file] = min(first_index.get(e.data_file, e.row_from), e.row_from)
        for e in entries:
            if e.index in bad:
                continue
            f = e.data_file
            if f not in data_rows:
                if not f.is_file():
                    data_rows[f] = FileNotFoundError()
                else:
                    try:
                        data_rows[f] = pq.read_metadata(f).num_rows
                    except Exception as err:  # noqa: BLE001
                        data_rows[f] = err
            n = data_rows[f]
            if isinstance(n, FileNotFoundError):
                bad[e.index] = EpisodeError("missing parquet file", path=f, episode=e.id)
                continue
            if isinstance(n, Exception):
                bad[e.index] = EpisodeError(
                    f"unreadable parquet file ({str(n).splitlines()[0] if str(n) else n!r})",
                    path=f, episode=e.id)
                continue
            if e.row_to - first_index[f] > n or e.row_to - e.row_from != e.length:
                bad[e.index] = EpisodeError(
                    f"the episodes parquet places frames {e.row_from}..{e.row_to - 1} here "
                    f"but the file has {n} rows", path=f, episode=e.id)
                continue
            for cam, (vpath, start) in e.videos.items():
                video = self._video(vpath)
                try:
                    video.open()
                except BadInput as err:
                    bad[e.index] = EpisodeError(err.message.removeprefix(f"{vpath}: "),
                                                path=vpath, episode=e.id)
                    break
                end = e.video_to.get(cam, start)
                dur = video.duration_s
                if dur is not None and end > dur + max(TOLERANCE_S, 0.5 / self.fps):
                    bad[e.index] = EpisodeError(
                        f"the episodes parquet places this episode at {start:.3f}-{end:.3f}s "
                        f"but the video ends at {dur:.3f}s", path=vpath, episode=e.id)
                    break

    def _frame_success(self, entries: list[EpisodeEntry]) -> dict[int, bool]:
        if "next.success" not in self.info["features"]:
            return {}
        out: dict[int, bool] = {}
        for f in dict.fromkeys(e.data_file for e in entries):
            table = read_parquet(f, ["episode_index", "next.success"])
            out.update(_any_by_episode(table))
        return out


def _col(cols: dict[str, list], name: str, j: int, default: Any) -> Any:
    values = cols.get(name)
    return default if values is None else values[j]


def _any_by_episode(table) -> dict[int, bool]:
    """Episode index -> whether any row's ``next.success`` is true."""
    import pyarrow as pa

    col = table.column("next.success")
    if pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type):
        col = pa.chunked_array([c.flatten() for c in col.chunks], type=col.type.value_type)
    ok = np.asarray(col.to_numpy(zero_copy_only=False), dtype=bool)
    eps = np.asarray(table.column("episode_index").to_numpy(), dtype=np.int64)
    out: dict[int, bool] = {}
    for ep in np.unique(eps):
        out[int(ep)] = bool(ok[eps == ep].any())
    return out
