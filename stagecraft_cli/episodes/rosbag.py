"""ROS 2 bags in MCAP storage (profile ``ros2``, CDR messages, ``ros2msg`` schemas).

A bag is a rosbag2 folder (``metadata.yaml`` beside one or more ``.mcap`` files, which are read
in time order as one episode) or a bare ``.mcap`` file; ``metadata.yaml`` is never needed.
Messages are decoded per channel with mcap-ros2-support's decoder; a channel whose schema does not
decode (service-event schemas, for instance) is skipped with a warning.

Cameras: ``sensor_msgs/msg/Image`` (rgb8, bgr8, rgba8, bgra8, mono8; 16UC1/mono16 millimetres and
32FC1 metres are depth) and ``sensor_msgs/msg/CompressedImage`` (JPEG/PNG; ``compressedDepth``
PNG is depth). Each image topic gets a camera name from its namespace (``/wrist/color/image_raw``
-> ``wrist``); a depth topic joins the colour camera of the same name. ``CameraInfo`` beside an
image topic gives its calibration, ``/tf_static`` its pose in the base frame when present.
``camera_topics`` (``TOPIC`` or ``NAME=TOPIC`` entries) chooses the topics instead.

Frames: frame ``i`` of the first camera is its ``i``-th message (log-time order); other cameras
and depth give the message nearest in log time to it. A bag without any camera topic is still an
episode (zero cameras, zero frames) with a warning listing what it does hold.
"""

from __future__ import annotations

import bisect
import contextlib
import io
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from stagecraft_cli.episodes.mcap_episode import (
    DEPTH_ENCODINGS,
    DEPTH_MM,
    LABEL_METADATA,
    Series,
    compose_to_root,
    decode_compressed,
    quaternion_to_rotation,
    raw_pixels,
    raw_to_depth,
    raw_to_rgb,
)
from stagecraft_cli.episodes.mcap_index import McapIndex
from stagecraft_cli.episodes.model import CameraCalibration, Episode, LabelRecord, SourceRef
from stagecraft_cli.errors import BadInput

IMAGE = {"sensor_msgs/msg/Image", "sensor_msgs/Image"}
COMPRESSED = {"sensor_msgs/msg/CompressedImage", "sensor_msgs/CompressedImage"}
CAMERA_INFO = {"sensor_msgs/msg/CameraInfo", "sensor_msgs/CameraInfo"}
JOINT_STATE = {"sensor_msgs/msg/JointState", "sensor_msgs/JointState"}
TF = {"tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage"}
BASE_FRAMES = ("base_link", "base", "base_footprint", "panda_link0", "world")

_IMAGE_LEAVES = {"compressed", "compresseddepth", "image_raw", "image_rect_raw", "image_rect",
                 "image_rect_color", "image_color", "image_mono", "image_rect_mono", "image",
                 "raw", "theora", "zstd"}
_COLOUR_TOKENS = {"color", "colour", "rgb"}
_DEPTH_TOKENS = {"depth", "aligned_depth_to_color", "aligned_depth_to_colour", "depth_registered",
                 "aligned_depth", "registered_depth"}


def camera_name(topic: str, *, depth: bool = False) -> str:
    """A camera name from an image topic's namespace: ``/cam/color/image_raw`` -> ``cam``."""
    tokens = [t for t in topic.strip("/").split("/") if t]
    while len(tokens) > 1 and tokens[-1].lower() in _IMAGE_LEAVES:
        tokens.pop()
    strip = _DEPTH_TOKENS if depth else _COLOUR_TOKENS
    if len(tokens) > 1 and tokens[-1].lower() in strip:
        tokens.pop()
    if len(tokens) == 1 and tokens[0].lower() in _IMAGE_LEAVES | strip:
        return "camera"
    return "_".join(tokens) or "camera"


def _namespace(topic: str) -> str:
    tokens = [t for t in topic.strip("/").split("/") if t]
    while tokens and tokens[-1].lower() in _IMAGE_LEAVES:
        tokens.pop()
    return "/" + "/".join(tokens) if tokens else ""


@dataclass
class TopicInfo:
    topic: str
    type: str
    messages: int
    decodes: bool
    error: str | None = None


class _Topic:
    """One topic across the files of a bag (files in time order)."""

    def __init__(self, parts: list[tuple[McapIndex, int]]):
        self.parts = parts
        self.counts = [idx.message_count(cid) for idx, cid in parts]
        self._times: list[int] | None = None

    @property
    def count(self) -> int:
        return sum(self.counts)

    def message(self, i: int):
        if i < 0:
            i += self.count
        for (idx, cid), n in zip(self.parts, self.counts, strict=True):
            if i < n:
                return idx, cid, idx.message(cid, i)
            i -= n
        raise IndexError("message index out of range")

    def times(self) -> list[int]:
        if self._times is None:
            t: list[int] = []
            for idx, cid in self.parts:
                t.extend(idx.log_times(cid))
            self._times = sorted(t)
        return self._times

    def nearest_index(self, log_time: int) -> int:
        t = self.times()
        i = bisect.bisect_left(t, log_time)
        cands = [j for j in (i - 1, i) if 0 <= j < len(t)]
        return min(cands, key=lambda j: abs(t[j] - log_time))

    def first(self):
        for idx, cid in self.parts:
            got = idx.first_messages([cid])
            if cid in got:
                return idx, cid, got[cid]
        return None


class _Decoders:
    """mcap-ros2-support decoders, one per (file, schema); failures remembered."""

    def __init__(self):
        from mcap_ros2.decoder import DecoderFactory

        self._factory = DecoderFactory
        self._factories: dict[int, Any] = {}
        self._cache: dict[tuple[int, int], Callable | None] = {}
        self.errors: dict[tuple[int, int], str] = {}

    def get(self, idx: McapIndex, cid: int) -> Callable | None:
        ch = idx.channels[cid]
        key = (id(idx), ch.schema_id)
        if key in self._cache:
            return self._cache[key]
        schema = idx.schema_for(ch)
        fac = self._factories.setdefault(id(idx), self._factory())
        dec = None
        try:
            # the vendored rosidl parser prints its complaints to stderr: keep them
            with contextlib.redirect_stderr(io.StringIO()):
                dec = fac.decoder_for(ch.message_encoding, schema)
            if dec is None:
                self.errors[key] = (f"message encoding {ch.message_encoding!r} with schema "
                                    f"encoding {schema.encoding if schema else None!r} is not "
                                    "ROS 2 CDR")
        except Exception as e:  # the parser raises many kinds
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            self.errors[key] = f"its schema does not parse ({type(e).__name__}: {msg})"
        self._cache[key] = dec
        return dec

    def error(self, idx: McapIndex, cid: int) -> str | None:
        return self.errors.get((id(idx), idx.channels[cid].schema_id))


def _image_from_msg(kind: str, msg: Any) -> tuple[str, np.ndarray]:
    """('rgb'|'depth', array) of a decoded Image or CompressedImage message."""
    if kind == "image":
        px = raw_pixels(msg.encoding, msg.width, msg.height, msg.step, bytes(msg.data),
                        bool(msg.is_bigendian))
        if msg.encoding in DEPTH_ENCODINGS:
            return "depth", raw_to_depth(msg.encoding, px)
        return "rgb", raw_to_rgb(msg.encoding, px)
    fmt = (msg.format or "").lower()
    data = bytes(msg.data)
    if "compresseddepth" in fmt:
        import cv2

        # compressed_depth_image_transport: a 12-byte config header, then a 16-bit PNG (mm)
        if "32fc1" in fmt:
            raise ValueError("compressedDepth 32FC1 (quantised) is not supported")
        png = cv2.imdecode(np.frombuffer(data[12:], np.uint8), cv2.IMREAD_UNCHANGED)
        if png is None:
            raise ValueError("compressedDepth PNG does not decode")
        return "depth", png.astype(np.float32) * np.float32(DEPTH_MM)
    return "rgb", decode_compressed(data)


def _is_depth_message(kind: str, msg: Any, topic: str) -> bool | None:
    if kind == "image":
        enc = msg.encoding
        if enc in ("16UC1", "32FC1"):
            return True
        if enc == "mono16":
            return "depth" in topic.lower()
        return False if enc in ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC1", "8UC3") else None
    fmt = (msg.format or "").lower()
    return "compresseddepth" in fmt


@dataclass
class _Camera:
    name: str
    colour: tuple[str, str]  # (topic, kind)
    depth: tuple[str, str] | None = None
    info: str | None = None
    depth_scale: float = 1.0  # metres per stored depth unit (16UC1/mono16/compressedDepth: mm)


@dataclass
class RosBag:
    """One ROS 2 bag (one episode)."""

    path: Path  # the bag folder or the bare file
    files: list[Path]
    episode_id: str
    camera_topics: Sequence[str] | None = None
    recover: bool = False
    warnings: list[str] = field(default_factory=list)
    indexes: list[McapIndex] | None = None  # already opened, else opened from ``files``

    def __post_init__(self):
        if self.indexes is None:
            opened = [McapIndex.open(f, recover=self.recover) for f in self.files]
            for ix in opened:
                if ix.recovery is not None:
                    self.warnings.append(f"{ix.path}: {ix.recovery.describe()}; reading the "
                                         "recovered part")
        else:
            opened = list(self.indexes)
        opened.sort(key=lambda ix: min((c.message_start_time for c in ix.chunk_indexes),
                                       default=0))
        self.indexes = opened
        indexes = opened
        self._episode: Episode | None = None
        self.decoders = _Decoders()
        self._topics: dict[str, _Topic] = {}
        self._types: dict[str, str] = {}
        for ix in indexes:
            for ch in sorted(ix.channels.values(), key=lambda c: c.id):
                schema = ix.schema_for(ch)
                self._types.setdefault(ch.topic, schema.name if schema else "")
                self._topics.setdefault(ch.topic, _Topic([])).parts.append((ix, ch.id))
        for t in self._topics.values():
            t.counts = [ix.message_count(cid) for ix, cid in t.parts]

    # ---- what is in the bag -------------------------------------------------------------------

    def topics(self) -> list[TopicInfo]:
        out = []
        for topic, t in self._topics.items():
            ix, cid = t.parts[0]
            dec = self.decoders.get(ix, cid)
            out.append(TopicInfo(topic, self._types[topic], t.count, dec is not None,
                                 self.decoders.error(ix, cid)))
        return out

    def _decode(self, ix: McapIndex, cid: int, data: bytes) -> Any:
        dec = self.decoders.get(ix, cid)
        if dec is None:
            raise ValueError(self.decoders.error(ix, cid) or "no decoder")
        return dec(data)

    def _first_decoded(self, topic: str) -> Any | None:
        t = self._topics[topic]
        got = t.first()
        if got is None:
            return None
        ix, cid, m = got
        return self._decode(ix, cid, m.data)

    # ---- cameras ------------------------------------------------------------------------------

    def _decodable(self, topic: str) -> bool:
        t = self._topics[topic]
        ix, cid = t.parts[0]
        return self.decoders.get(ix, cid) is not None

    def _choose_cameras(self) -> list[_Camera]:
        image_topics = {tp: ("image" if self._types[tp] in IMAGE else "compressed")
                        for tp in self._topics
                        if self._types[tp] in IMAGE | COMPRESSED and self._topics[tp].count > 0}
        infos = [tp for tp in self._topics if self._types[tp] in CAMERA_INFO]
        explicit: list[tuple[str | None, str]] = []
        if self.camera_topics:
            for entry in self.camera_topics:
                name, _, topic = entry.rpartition("=")
                topic = topic.strip()
                if topic not in image_topics:
                    have = ", ".join(sorted(image_topics)) or "none"
                    raise BadInput(f"camera topic {topic!r} is not an image topic with messages "
                                   f"in this bag (image topics: {have})", path=self.path)
                explicit.append((name.strip() or None, topic))
            chosen = [tp for _n, tp in explicit]
        else:
            chosen = sorted(image_topics)
        colour: dict[str, list[str]] = {}
        depth: dict[str, list[str]] = {}
        names = dict((tp, n) for n, tp in explicit if n)
        scales: dict[str, float] = {}
        for tp in chosen:
            kind = image_topics[tp]
            if not self._decodable(tp):
                continue  # reported with the other undecodable channels
            try:
                first = self._first_decoded(tp)
                is_depth = _is_depth_message(kind, first, tp) if first is not None else None
            except Exception as e:
                self.warnings.append(f"image topic {tp} skipped: its first message does not "
                                     f"decode ({e})")
                continue
            if is_depth and first is not None:
                enc = getattr(first, "encoding", "") or ""
                scales[tp] = 1.0 if enc == "32FC1" else DEPTH_MM
            if is_depth is None:
                is_depth = "depth" in tp.lower()
                if is_depth is False and kind == "image" and first is not None:
                    self.warnings.append(f"image topic {tp} skipped: encoding "
                                         f"{first.encoding!r} is not supported")
                    continue
            name = names.get(tp) or camera_name(tp, depth=is_depth)
            (depth if is_depth else colour).setdefault(name, []).append(tp)
        cams: list[_Camera] = []
        order = list(dict.fromkeys(names.get(tp) or "" for tp in chosen))
        for name in sorted(colour, key=lambda n: (order.index(n) if n in order else len(order),
                                                  n)):
            tps = sorted(colour[name], key=lambda tp: (image_topics[tp] != "image", tp))
            if len(tps) > 1:
                self.warnings.append(f"camera {name!r}: using {tps[0]}, not {', '.join(tps[1:])}")
            cam = _Camera(name, (tps[0], image_topics[tps[0]]))
            d = depth.pop(name, [])
            if d:
                d = sorted(d, key=lambda tp: ("aligned" not in tp and "registered" not in tp,
                                              image_topics[tp] != "image", tp))
                if len(d) > 1:
                    self.warnings.append(f"camera {name!r}: depth from {d[0]}, not "
                                         f"{', '.join(d[1:])}")
                cam.depth = (d[0], image_topics[d[0]])
                cam.depth_scale = scales.get(d[0], DEPTH_MM)
            ns = _namespace(cam.colour[0])
            for cand in (ns + "/camera_info", ns.rsplit("/", 1)[0] + "/camera_info"):
                if cand in infos:
                    cam.info = cand
                    break
            else:
                same = [tp for tp in infos if camera_name(tp.rsplit("/", 1)[0] + "/image")
                        == name]
                cam.info = same[0] if len(same) == 1 else None
            cams.append(cam)
        for name, tps in depth.items():
            self.warnings.append(f"depth topic(s) {', '.join(tps)} ignored: no colour image "
                                 f"topic for camera {name!r}")
        return cams

    def _transforms(self) -> dict[str, tuple[str, np.ndarray]]:
        links: dict[str, tuple[str, np.ndarray]] = {}
        for topic in ("/tf_static", "/tf"):
            if topic not in self._topics or self._types[topic] not in TF:
                continue
            if not self._decodable(topic):
                continue
            t = self._topics[topic]
            n = t.count if topic == "/tf_static" else min(t.count, 1)
            for i in range(n):
                ix, cid, m = t.message(i)
                try:
                    msg = self._decode(ix, cid, m.data)
                except Exception:
                    continue
                for tr in msg.transforms:
                    T = np.eye(4)
                    q = tr.transform.rotation
                    T[:3, :3] = quaternion_to_rotation(q.x, q.y, q.z, q.w)
                    v = tr.transform.translation
                    T[:3, 3] = [v.x, v.y, v.z]
                    links.setdefault(tr.child_frame_id.lstrip("/"),
                                     (tr.header.frame_id.lstrip("/"), T))
        return links

    def _calibration(self, cam: _Camera, links) -> CameraCalibration | None:
        if cam.info is None or not self._decodable(cam.info):
            return None
        try:
            info = self._first_decoded(cam.info)
        except Exception as e:
            self.warnings.append(f"{cam.info} does not decode ({e}); camera {cam.name!r} has no "
                                 "calibration")
            return None
        if info is None:
            return None
        k = list(info.k)
        frame = (info.header.frame_id or "").lstrip("/") or None
        T = None
        if frame and links:
            for base in BASE_FRAMES:
                chain = compose_to_root(frame, links, base)
                if chain is not None:
                    T = chain[1].tolist()
                    break
        d = [float(x) for x in info.d]
        model = info.distortion_model or "none"
        if model == "plumb_bob" and not any(d):
            model, d = "none", []
        return CameraCalibration(width=int(info.width), height=int(info.height), fx=k[0],
                                 fy=k[4], cx=k[2], cy=k[5], distortion_model=model,
                                 distortion=d, base_T_camera=T, frame_id=frame,
                                 depth_scale=cam.depth_scale if cam.depth else 1.0)

    # ---- the episode --------------------------------------------------------------------------

    def episode(self, *, label: LabelRecord | None = None) -> Episode:
        """The bag as an Episode (built once; warnings collect in ``self.warnings``)."""
        if self._episode is None:
            self._episode = self._make_episode(label)
        return self._episode

    def _make_episode(self, label: LabelRecord | None) -> Episode:
        for info in self.topics():
            if not info.decodes:
                self.warnings.append(f"channel {info.topic} ({info.type}) skipped: {info.error}")
        cams = self._choose_cameras()
        if not cams:
            listing = "; ".join(f"{i.topic} ({i.type}, {i.messages} msgs)" for i in self.topics())
            self.warnings.append(f"no camera topic (sensor_msgs Image or CompressedImage) in "
                                 f"this bag; its topics: {listing or 'none'}")
        links = self._transforms()
        calibration = {}
        for cam in cams:
            c = self._calibration(cam, links)
            if c is not None:
                calibration[cam.name] = c
        access = RosBagAccess(self, cams)
        primary = access.topics[cams[0].name] if cams else None
        length = primary.count if primary is not None else 0
        fps = 0.0
        if primary is not None and length > 1:
            t = primary.times()
            if t[-1] > t[0]:
                fps = (len(t) - 1) * 1e9 / (t[-1] - t[0])
        if label is None:
            for ix in self.indexes:
                from stagecraft_cli.episodes.mcap_episode import read_label

                if any(mi.name == LABEL_METADATA for mi in ix.metadata_indexes):
                    label = read_label(ix)
        return Episode(
            id=self.episode_id, task="", fps=round(fps, 6), length=length,
            cameras=[c.name for c in cams], depth_cameras=[c.name for c in cams if c.depth],
            calibration=calibration, label=label.label if label else None,
            inventory=label.inventory if label else None, recorded_outcome=None,
            source=SourceRef(format="ros2-mcap" if any(
                ix.header is not None and ix.header.profile == "ros2" for ix in self.indexes)
                else "mcap", path=str(self.path),
                             files=[str(ix.path) for ix in self.indexes]),
            metadata={"profile": "ros2",
                      "topics": [vars(i) for i in self.topics()],
                      "camera_topics": {c.name: c.colour[0] for c in cams},
                      "depth_topics": {c.name: c.depth[0] for c in cams if c.depth},
                      "camera_info_topics": {c.name: c.info for c in cams if c.info}},
            access=access)

    def states(self) -> Series | None:
        tps = [tp for tp in self._topics if self._types[tp] in JOINT_STATE and self._decodable(tp)]
        if not tps:
            return None
        tp = "/joint_states" if "/joint_states" in tps else sorted(tps)[0]
        t = self._topics[tp]
        times, rows, names = [], [], []
        for i in range(t.count):
            ix, cid, m = t.message(i)
            msg = self._decode(ix, cid, m.data)
            times.append(m.log_time)
            rows.append(list(msg.position))
            names = list(msg.name)
        width = max((len(r) for r in rows), default=0)
        values = np.full((len(rows), width), np.nan)
        for i, r in enumerate(rows):
            values[i, :len(r)] = r
        t0 = times[0] if times else 0
        return Series(np.asarray(times, np.int64) - t0, names, values)


class RosBagAccess:
    """Frames of a ROS 2 bag episode, read on demand."""

    def __init__(self, bag: RosBag, cams: list[_Camera]):
        self.bag = bag
        self.cams = {c.name: c for c in cams}
        self.topics = {c.name: bag._topics[c.colour[0]] for c in cams}
        self.depth_topics = {c.name: bag._topics[c.depth[0]] for c in cams if c.depth}
        self.primary = cams[0].name if cams else None

    def _decode_image(self, kind: str, ix, cid, m) -> tuple[str, np.ndarray]:
        return _image_from_msg("image" if kind == "image" else "compressed",
                               self.bag._decode(ix, cid, m.data))

    def _time_of(self, index: int) -> int:
        return self.topics[self.primary].times()[index]

    def frame(self, camera: str, index: int) -> np.ndarray:
        t = self.topics[camera]
        if camera != self.primary:
            index = t.nearest_index(self._time_of(index))
        ix, cid, m = t.message(index)
        _k, img = self._decode_image(self.cams[camera].colour[1], ix, cid, m)
        return img

    def depth(self, camera: str, index: int) -> np.ndarray | None:
        t = self.depth_topics.get(camera)
        if t is None:
            return None
        colour_time = self._time_of(index) if camera == self.primary else \
            self.topics[camera].times()[self.topics[camera].nearest_index(self._time_of(index))]
        ix, cid, m = t.message(t.nearest_index(colour_time))
        _k, d = self._decode_image(self.cams[camera].depth[1], ix, cid, m)
        return d

    def first_frames(self, cameras: Sequence[str]) -> dict[str, np.ndarray]:
        out = {}
        for cam in cameras:
            if cam in self.topics:
                out[cam] = self.frame(cam, 0)
        return out

    def states(self) -> Series | None:
        return self.bag.states()

    def actions(self) -> Series | None:
        return None


_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def bag_id(path: Path) -> str:
    """Episode id of a bag: its folder name (rosbag2 folder) or file stem."""
    name = path.name if path.is_dir() else path.stem
    return _SAFE.sub("_", name) or "bag"
