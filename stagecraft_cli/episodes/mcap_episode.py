"""StageCraft's own MCAP episode layout: one episode per ``.mcap`` file (see docs/formats-mcap.md).

Topics (Foxglove schemas, protobuf-encoded as foxglove-sdk writes them, so Foxglove shows the
file as it is):

- ``/camera/<name>/image``        ``foxglove.CompressedImage``, JPEG, one per frame
- ``/camera/<name>/depth``        ``foxglove.RawImage``, ``16UC1`` millimetres (0 = invalid)
- ``/camera/<name>/calibration``  ``foxglove.CameraCalibration`` (K and P row-major), once
- ``/tf``                         ``foxglove.FrameTransforms``: base frame -> each camera's optical
                                   frame (OpenCV convention, as Foxglove's image frames), once
- ``/joint_states``               JSON, schema ``stagecraft.JointState``: name[], position[]
- ``/action``                     JSON, schema ``stagecraft.Action``: name[], value[]

Metadata records: ``stagecraft.episode`` (written when the first frame arrives and again, complete,
on ``finish``; the last one wins) and ``stagecraft.label`` (appended later by ``mcap_amend``).
"""

from __future__ import annotations

import json
import math
import os
import re
import struct
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stagecraft_cli import __version__
from stagecraft_cli.episodes.mcap_index import McapIndex
from stagecraft_cli.episodes.model import (
    CameraCalibration,
    Episode,
    Inventory,
    LabelRecord,
    Outcome,
    SourceRef,
)
from stagecraft_cli.episodes.recording import EpisodeRecording
from stagecraft_cli.errors import BadInput

LAYOUT = "stagecraft.mcap-episode/1"
EPISODE_METADATA = "stagecraft.episode"
LABEL_METADATA = "stagecraft.label"
TF_TOPIC = "/tf"
STATE_TOPIC = "/joint_states"
ACTION_TOPIC = "/action"
PARTIAL_SUFFIX = ".partial"
DEPTH_MM = 0.001  # metres per stored depth unit

STATE_SCHEMA = {
    "title": "stagecraft.JointState",
    "description": "Robot state at one frame: the values of `name[i]` in `position[i]` "
                   "(radians or metres).",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                       "nsec": {"type": "integer"}}},
        "frame": {"type": "integer"},
        "name": {"type": "array", "items": {"type": "string"}},
        "position": {"type": "array", "items": {"type": "number"}},
    },
}
ACTION_SCHEMA = {
    "title": "stagecraft.Action",
    "description": "The action commanded at one frame: `value[i]` for `name[i]`.",
    "type": "object",
    "properties": {
        "timestamp": STATE_SCHEMA["properties"]["timestamp"],
        "frame": {"type": "integer"},
        "name": {"type": "array", "items": {"type": "string"}},
        "value": {"type": "array", "items": {"type": "number"}},
    },
}

_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_CAMERA_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def image_topic(camera: str) -> str:
    return f"/camera/{camera}/image"


def depth_topic(camera: str) -> str:
    return f"/camera/{camera}/depth"


def calibration_topic(camera: str) -> str:
    return f"/camera/{camera}/calibration"


def optical_frame(camera: str) -> str:
    return f"{camera}_optical_frame"


# ---- geometry ---------------------------------------------------------------------------------

def rotation_to_quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix -> unit quaternion (x, y, z, w), w >= 0."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x = 0.25 * s, (R[2, 1] - R[1, 2]) / s
        y, z = (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, x = (R[2, 1] - R[1, 2]) / s, 0.25 * s
        y, z = (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w, x = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s
        y, z = 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w, x = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s
        y, z = (R[1, 2] + R[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


def quaternion_to_rotation(x: float, y: float, z: float, w: float) -> np.ndarray:
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def compose_to_root(frame: str, parent_T_child: Mapping[str, tuple[str, np.ndarray]],
                    root: str | None) -> tuple[str, np.ndarray] | None:
    """Walk ``child -> parent`` links from ``frame`` up to ``root`` (or the top of its tree).

    Returns (root frame, root_T_frame) or None when ``frame`` has no parent or ``root`` is not
    above it."""
    if frame not in parent_T_child:
        return None
    T = np.eye(4)
    cur, seen = frame, set()
    while cur in parent_T_child and cur != root and cur not in seen:
        seen.add(cur)
        parent, pTc = parent_T_child[cur]
        T = pTc @ T
        cur = parent
    if root is not None and cur != root:
        return None
    return cur, T


# ---- protobuf (just what reading Foxglove schemas needs; no protobuf dependency) ---------------

def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, pos
        shift += 7
        if shift > 70:
            raise ValueError("varint too long")


def _fields(buf: bytes) -> Iterator[tuple[int, int, Any]]:
    """(field number, wire type, raw value) of one protobuf message."""
    pos, n = 0, len(buf)
    while pos < n:
        key, pos = _varint(buf, pos)
        num, wt = key >> 3, key & 7
        if wt == 0:
            val, pos = _varint(buf, pos)
        elif wt == 1:
            val = buf[pos:pos + 8]
            pos += 8
        elif wt == 2:
            ln, pos = _varint(buf, pos)
            val = buf[pos:pos + ln]
            pos += ln
        elif wt == 5:
            val = buf[pos:pos + 4]
            pos += 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wt}")
        if pos > n:
            raise ValueError("protobuf message cut short")
        yield num, wt, val


# FieldDescriptorProto.Type values
_DOUBLE, _FLOAT, _INT64, _UINT64, _INT32, _FIXED64, _FIXED32, _BOOL, _STRING = range(1, 10)
_GROUP, _MESSAGE, _BYTES, _UINT32, _ENUM, _SFIXED32, _SFIXED64, _SINT32, _SINT64 = range(10, 19)
_PACKED_FMT = {_DOUBLE: "d", _FLOAT: "f", _FIXED64: "Q", _FIXED32: "I", _SFIXED32: "i",
               _SFIXED64: "q"}


@dataclass(frozen=True)
class _Field:
    name: str
    type: int
    repeated: bool
    type_name: str


class ProtoSchema:
    """Message layouts from a serialized ``FileDescriptorSet`` (what an MCAP ``protobuf`` schema
    holds), enough to decode Foxglove messages into dicts."""

    def __init__(self, descriptor_set: bytes):
        self.messages: dict[str, dict[int, _Field]] = {}
        for num, _wt, file_bytes in _fields(descriptor_set):
            if num == 1:
                self._file(bytes(file_bytes))

    def _file(self, buf: bytes) -> None:
        package = ""
        messages = []
        for num, _wt, val in _fields(buf):
            if num == 2:
                package = bytes(val).decode()
            elif num == 4:
                messages.append(bytes(val))
        for m in messages:
            self._message(m, package)

    def _message(self, buf: bytes, scope: str) -> None:
        name, fields, nested = "", {}, []
        for num, _wt, val in _fields(buf):
            if num == 1:
                name = bytes(val).decode()
            elif num == 2:
                f = self._field(bytes(val))
                fields[f[0]] = f[1]
            elif num == 3:
                nested.append(bytes(val))
        full = f"{scope}.{name}" if scope else name
        self.messages[full] = fields
        for m in nested:
            self._message(m, full)

    @staticmethod
    def _field(buf: bytes) -> tuple[int, _Field]:
        name, number, label, ftype, type_name = "", 0, 1, 0, ""
        for num, _wt, val in _fields(buf):
            if num == 1:
                name = bytes(val).decode()
            elif num == 3:
                number = val
            elif num == 4:
                label = val
            elif num == 5:
                ftype = val
            elif num == 6:
                type_name = bytes(val).decode().lstrip(".")
        return number, _Field(name, ftype, label == 3, type_name)

    def decode(self, type_name: str, buf: bytes) -> dict[str, Any]:
        layout = self.messages.get(type_name)
        if layout is None:
            raise ValueError(f"schema has no message {type_name!r}")
        out: dict[str, Any] = {}
        for num, wt, val in _fields(buf):
            f = layout.get(num)
            if f is None:
                continue
            if f.repeated and wt == 2 and f.type not in (_STRING, _BYTES, _MESSAGE):
                values = self._packed(f.type, bytes(val))
                out.setdefault(f.name, []).extend(values)
                continue
            v = self._scalar(f, wt, val)
            if f.repeated:
                out.setdefault(f.name, []).append(v)
            else:
                out[f.name] = v
        return out

    def _scalar(self, f: _Field, wt: int, val: Any) -> Any:
        t = f.type
        if t == _MESSAGE:
            return self.decode(f.type_name, bytes(val))
        if t == _STRING:
            return bytes(val).decode()
        if t == _BYTES:
            return bytes(val)
        if t in _PACKED_FMT:
            return struct.unpack("<" + _PACKED_FMT[t], val)[0]
        if t == _BOOL:
            return bool(val)
        if t in (_SINT32, _SINT64):
            return (val >> 1) ^ -(val & 1)
        if t in (_INT32, _INT64) and val >= 1 << 63:
            return val - (1 << 64)
        return val

    @staticmethod
    def _packed(t: int, buf: bytes) -> list:
        if t in _PACKED_FMT:
            fmt = _PACKED_FMT[t]
            return list(struct.unpack(f"<{len(buf) // struct.calcsize(fmt)}{fmt}", buf))
        values, pos = [], 0
        while pos < len(buf):
            v, pos = _varint(buf, pos)
            values.append(v)
        return values


_PROTO_CACHE: dict[bytes, ProtoSchema] = {}


def decode_message(index: McapIndex, channel_id: int, data: bytes) -> dict[str, Any]:
    """A Foxglove-schema message (protobuf or JSON encoded) as a dict."""
    ch = index.channels[channel_id]
    if ch.message_encoding == "json":
        return json.loads(data)
    if ch.message_encoding != "protobuf":
        raise ValueError(f"{ch.topic}: message encoding {ch.message_encoding!r} is not supported")
    schema = index.schema_for(ch)
    if schema is None:
        raise ValueError(f"{ch.topic}: protobuf channel without a schema")
    proto = _PROTO_CACHE.get(schema.data)
    if proto is None:
        proto = _PROTO_CACHE[schema.data] = ProtoSchema(schema.data)
    return proto.decode(schema.name, data)


def _bytes_field(msg: dict, key: str = "data") -> bytes:
    v = msg.get(key, b"")
    if isinstance(v, str):  # JSON encoding carries bytes as base64
        import base64

        return base64.b64decode(v)
    return v


# ---- images -----------------------------------------------------------------------------------

def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def decode_compressed(data: bytes) -> np.ndarray:
    """JPEG/PNG/WebP bytes -> RGB uint8."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError("compressed image does not decode")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


_RAW_LAYOUT = {  # encoding -> (dtype, channels)
    "rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "rgba8": (np.uint8, 4), "bgra8": (np.uint8, 4),
    "mono8": (np.uint8, 1), "8UC1": (np.uint8, 1), "8UC3": (np.uint8, 3),
    "mono16": (np.uint16, 1), "16UC1": (np.uint16, 1), "32FC1": (np.float32, 1),
}
DEPTH_ENCODINGS = {"16UC1", "mono16", "32FC1"}


def raw_pixels(encoding: str, width: int, height: int, step: int, data: bytes,
               big_endian: bool = False) -> np.ndarray:
    """The pixel array of a raw image (rows may be padded to ``step`` bytes)."""
    if encoding not in _RAW_LAYOUT:
        raise ValueError(f"raw image encoding {encoding!r} is not supported")
    dtype, nch = _RAW_LAYOUT[encoding]
    dt = np.dtype(dtype).newbyteorder(">" if big_endian else "<")
    row = width * nch * dt.itemsize
    step = step or row
    if step < row or len(data) < step * (height - 1) + row:
        raise ValueError(f"raw image data is {len(data)} bytes, too short for {width}x{height} "
                         f"{encoding} with step {step}")
    buf = np.frombuffer(data, np.uint8)
    if len(buf) < step * height:  # the last row need not be padded to the full step
        buf = np.concatenate([buf, np.zeros(step * height - len(buf), np.uint8)])
    rows = buf[: step * height].reshape(height, step)[:, :row]
    px = np.ascontiguousarray(rows).view(dt).reshape(height, width, nch)
    px = px.astype(dt.newbyteorder("="), copy=False)
    return px[..., 0] if nch == 1 else px


def raw_to_rgb(encoding: str, px: np.ndarray) -> np.ndarray:
    if encoding in ("rgb8", "8UC3"):
        return np.ascontiguousarray(px)
    if encoding == "bgr8":
        return np.ascontiguousarray(px[..., ::-1])
    if encoding == "rgba8":
        return np.ascontiguousarray(px[..., :3])
    if encoding == "bgra8":
        return np.ascontiguousarray(px[..., 2::-1])
    if encoding in ("mono8", "8UC1"):
        return np.repeat(px[..., None], 3, axis=2)
    if encoding in ("mono16", "16UC1"):
        return np.repeat((px >> 8).astype(np.uint8)[..., None], 3, axis=2)
    raise ValueError(f"raw image encoding {encoding!r} is not a colour image")


def raw_to_depth(encoding: str, px: np.ndarray) -> np.ndarray:
    """Depth pixels -> float32 metres (16UC1/mono16 are millimetres, 32FC1 metres)."""
    if encoding in ("16UC1", "mono16"):
        return px.astype(np.float32) * np.float32(DEPTH_MM)
    if encoding == "32FC1":
        return px.astype(np.float32, copy=False)
    raise ValueError(f"raw image encoding {encoding!r} is not a depth image")


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """float32 metres -> uint16 millimetres; NaN, inf, <= 0 and > 65.535 m become 0 (invalid)."""
    d = np.asarray(depth_m, dtype=np.float64)
    mm = np.rint(d * 1000.0)
    bad = ~np.isfinite(mm) | (mm <= 0) | (mm > 65535)
    mm[bad] = 0
    return mm.astype("<u2")


# ---- writer -----------------------------------------------------------------------------------

def _timestamp(ns: int):
    from foxglove.messages import Timestamp

    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _check_id(episode_id: str) -> str:
    if not _ID_RE.match(episode_id or ""):
        raise BadInput(f"episode id {episode_id!r} cannot name a file (use letters, digits, "
                       "'.', '_' and '-')")
    return episode_id


class McapEpisodeWriter:
    """Write one episode, frame by frame, as ``path`` (an ``.mcap`` file in the layout above).

    Frames go to ``<path>.partial`` and are flushed about once a second of recorded time, so a
    crash loses at most the last second; ``finish`` writes the closing metadata and renames the
    file into place. Calibration and camera poses are written with the first frame.
    """

    def __init__(self, path: str | Path, *, force: bool = False, episode_id: str | None = None,
                 task: str = "", fps: float = 30.0,
                 calibration: Mapping[str, CameraCalibration] | None = None,
                 state_names: Sequence[str] = (), action_names: Sequence[str] = (),
                 base_frame: str = "base", metadata: Mapping[str, Any] | None = None,
                 start_time_ns: int | None = None, jpeg_quality: int = 90,
                 chunk_size: int = 1 << 20, flush_every_s: float = 1.0):
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        if self.path.exists() and not force:
            raise BadInput("already exists (use --force to replace it)", path=self.path)
        if self.partial.exists() and not force:
            raise BadInput("an unfinished recording is in the way (recover or remove it, or use "
                           "--force)", path=self.partial)
        if fps <= 0 or not math.isfinite(fps):
            raise BadInput(f"fps must be positive, not {fps}")
        self.episode_id = _check_id(episode_id or self.path.stem)
        self.task = task
        self.fps = float(fps)
        self.calibration = dict(calibration or {})
        self.state_names = list(state_names)
        self.action_names = list(action_names)
        self.base_frame = base_frame
        self.extra = dict(metadata or {})
        self.start_time_ns = time.time_ns() if start_time_ns is None else int(start_time_ns)
        self.jpeg_quality = jpeg_quality
        self.flush_every_ns = int(flush_every_s * 1e9)
        self.frames = 0
        self.cameras: list[str] = []
        self.depth_cameras: list[str] = []
        self._last_t: int | None = None
        self._last_flush: int | None = None
        self._closed = False
        self._channels: dict[str, Any] = {}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.partial.exists():
            self.partial.unlink()
        self._fg = foxglove
        self._ctx = foxglove.Context()
        options = MCAPWriteOptions(compression=MCAPCompression.Zstd, chunk_size=chunk_size,
                                   compression_threads=0, profile="")
        self._writer = foxglove.open_mcap(self.partial, allow_overwrite=True, context=self._ctx,
                                          writer_options=options)

    # channels are made when first needed, each bound to this file's own context
    def _channel(self, topic: str, kind: str):
        ch = self._channels.get(topic)
        if ch is None:
            from foxglove import channels as fc

            ctx = self._ctx
            if kind == "jpeg":
                ch = fc.CompressedImageChannel(topic, context=ctx)
            elif kind == "raw":
                ch = fc.RawImageChannel(topic, context=ctx)
            elif kind == "calibration":
                ch = fc.CameraCalibrationChannel(topic, context=ctx)
            elif kind == "tf":
                ch = fc.FrameTransformsChannel(topic, context=ctx)
            else:
                schema = STATE_SCHEMA if kind == "state" else ACTION_SCHEMA
                ch = self._fg.Channel(topic, schema=self._fg.Schema(
                    name=schema["title"], encoding="jsonschema",
                    data=json.dumps(schema).encode()), message_encoding="json", context=ctx)
            self._channels[topic] = ch
        return ch

    def _episode_metadata(self, **final: Any) -> dict[str, str]:
        md = {
            "layout": LAYOUT,
            "id": self.episode_id,
            "task": self.task,
            "fps": repr(self.fps),
            "cameras": json.dumps(self.cameras),
            "depth_cameras": json.dumps(self.depth_cameras),
            "base_frame": self.base_frame,
            "state_names": json.dumps(self.state_names),
            "action_names": json.dumps(self.action_names),
            "start_time_ns": str(self.start_time_ns),
            "tool": f"stagecraft {__version__}",
            "metadata": json.dumps(self.extra, default=str),
            "complete": "false",
        }
        md.update({k: v for k, v in final.items() if v is not None})
        return md

    def _write_setup(self, cameras: list[str], depth_cams: list[str], log_time: int) -> None:
        from foxglove.messages import (
            CameraCalibration as FgCalibration,
        )
        from foxglove.messages import (
            FrameTransform,
            FrameTransforms,
            Quaternion,
            Vector3,
        )

        self.cameras = list(cameras)
        self.depth_cameras = [c for c in depth_cams if c in self.cameras]
        for cam in set(self.calibration) - set(self.cameras):
            raise BadInput(f"calibration given for camera {cam!r}, which has no images")
        self._writer.write_metadata(EPISODE_METADATA, self._episode_metadata())
        transforms = []
        ts = _timestamp(log_time)
        for cam in self.cameras:
            cal = self.calibration.get(cam)
            if cal is None:
                continue
            frame = cal.frame_id or optical_frame(cam)
            model, dist = cal.distortion_model, list(cal.distortion)
            if model in ("", "none"):
                model, dist = "plumb_bob", [0.0] * 5
            fx, fy, cx, cy = cal.fx, cal.fy, cal.cx, cal.cy
            self._channel(calibration_topic(cam), "calibration").log(FgCalibration(
                timestamp=ts, frame_id=frame, width=cal.width, height=cal.height,
                distortion_model=model, D=dist,
                K=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
                R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                P=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]), log_time=log_time)
            T = cal.transform()
            if T is not None:
                qx, qy, qz, qw = rotation_to_quaternion(T[:3, :3])
                transforms.append(FrameTransform(
                    timestamp=ts, parent_frame_id=self.base_frame, child_frame_id=frame,
                    translation=Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                    rotation=Quaternion(x=qx, y=qy, z=qz, w=qw)))
        if transforms:
            self._channel(TF_TOPIC, "tf").log(FrameTransforms(transforms=transforms),
                                              log_time=log_time)
        # Setup in a chunk of its own: reading calibration then costs a tiny chunk.
        self._writer.flush()

    def write_frame(self, t: int | float, *, images: Mapping[str, np.ndarray] | None = None,
                    depth: Mapping[str, np.ndarray] | None = None,
                    state: Sequence[float] | np.ndarray | None = None,
                    action: Sequence[float] | np.ndarray | None = None) -> None:
        """Write frame ``self.frames`` at time ``t`` since the episode start: an ``int`` is
        nanoseconds, a ``float`` seconds. Images are RGB uint8 (H, W, 3); depth float32 metres."""
        from foxglove.messages import CompressedImage, RawImage

        if self._closed:
            raise RuntimeError("write_frame after finish")
        t_ns = int(t) if isinstance(t, (int, np.integer)) else int(round(float(t) * 1e9))
        if t_ns < 0 or (self._last_t is not None and t_ns < self._last_t):
            raise BadInput(f"frame {self.frames}: time {t_ns} ns goes backwards")
        images = dict(images or {})
        depth = dict(depth or {})
        if self.frames == 0:
            for cam in list(images) + list(depth):
                if not _CAMERA_RE.match(cam):
                    raise BadInput(f"camera name {cam!r} cannot be part of a topic")
            self._write_setup(list(images), list(depth), self.start_time_ns + t_ns)
        log_time = self.start_time_ns + t_ns
        ts = _timestamp(log_time)
        for cam, rgb in images.items():
            if cam not in self.cameras:
                raise BadInput(f"frame {self.frames}: camera {cam!r} was not in the first frame")
            rgb = np.asarray(rgb)
            if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
                raise BadInput(f"frame {self.frames}: camera {cam!r} image must be RGB uint8 "
                               f"(H, W, 3), not {rgb.dtype} {rgb.shape}")
            frame_id = self._frame_id(cam)
            self._channel(image_topic(cam), "jpeg").log(CompressedImage(
                timestamp=ts, frame_id=frame_id, data=encode_jpeg(rgb, self.jpeg_quality),
                format="jpeg"), log_time=log_time)
        for cam, d in depth.items():
            if cam not in self.depth_cameras:
                raise BadInput(f"frame {self.frames}: depth camera {cam!r} was not in the first "
                               "frame, or has no colour image")
            mm = depth_to_mm(d)
            if mm.ndim != 2:
                raise BadInput(f"frame {self.frames}: depth of {cam!r} must be (H, W)")
            h, w = mm.shape
            self._channel(depth_topic(cam), "raw").log(RawImage(
                timestamp=ts, frame_id=self._frame_id(cam), width=w, height=h, encoding="16UC1",
                step=2 * w, data=mm.tobytes()), log_time=log_time)
        stamp = {"sec": log_time // 1_000_000_000, "nsec": log_time % 1_000_000_000}
        if state is not None:
            values = [float(v) for v in np.asarray(state, dtype=float).ravel()]
            self._channel(STATE_TOPIC, "state").log(
                {"timestamp": stamp, "frame": self.frames,
                 "name": self.state_names or [f"q{i}" for i in range(len(values))],
                 "position": values}, log_time=log_time)
        if action is not None:
            values = [float(v) for v in np.asarray(action, dtype=float).ravel()]
            self._channel(ACTION_TOPIC, "action").log(
                {"timestamp": stamp, "frame": self.frames,
                 "name": self.action_names or [f"a{i}" for i in range(len(values))],
                 "value": values}, log_time=log_time)
        self.frames += 1
        self._last_t = t_ns
        if self._last_flush is None:
            self._last_flush = t_ns
        elif t_ns - self._last_flush >= self.flush_every_ns:
            self._writer.flush()
            self._last_flush = t_ns

    def _frame_id(self, cam: str) -> str:
        cal = self.calibration.get(cam)
        return (cal.frame_id if cal is not None and cal.frame_id else None) or optical_frame(cam)

    def flush(self) -> None:
        self._writer.flush()

    def finish(self, *, outcome: Outcome | str | None = None, inventory: Inventory | None = None,
               outcome_source: str = "data", metadata: Mapping[str, Any] | None = None) -> Path:
        """Write the closing ``stagecraft.episode`` record, close the file and move it into
        place. ``outcome`` is the measured one (recorded_outcome when read back)."""
        if self._closed:
            raise RuntimeError("finish called twice")
        if self.frames == 0:
            self.abort()
            raise BadInput("episode has no frames", path=self.path)
        if metadata:
            self.extra.update(metadata)
        oc = Outcome(outcome).value if outcome is not None else None
        self._writer.write_metadata(EPISODE_METADATA, self._episode_metadata(
            complete="true", frames=str(self.frames),
            end_time_ns=str(self.start_time_ns + (self._last_t or 0)),
            outcome=oc, outcome_source=outcome_source if oc else None,
            inventory=inventory.model_dump_json() if inventory is not None else None))
        self._close_writer()
        with open(self.partial, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(self.partial, self.path)
        return self.path

    def _close_writer(self) -> None:
        self._closed = True
        self._writer.close()
        for ch in self._channels.values():
            ch.close()
        self._channels.clear()

    def abort(self) -> None:
        """Stop and remove the unfinished file."""
        if not self._closed:
            self._close_writer()
        if self.partial.exists():
            self.partial.unlink()

    def __enter__(self) -> McapEpisodeWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        # On an error the file is closed (so it is a valid MCAP) but left at its .partial name:
        # what was recorded stays on disk for inspection or recovery.
        if not self._closed:
            self._close_writer()


def write_episode(path: str | Path, rec: EpisodeRecording, *, force: bool = False,
                  start_time_ns: int | None = None, jpeg_quality: int = 90) -> Path:
    """Write one in-memory episode as an MCAP file."""
    n = rec.length
    for cam, frames in rec.images.items():
        if len(frames) != n:
            raise BadInput(f"episode {rec.id}: camera {cam!r} has {len(frames)} frames, "
                           f"state has {n}")
    for cam, frames in rec.depth.items():
        if len(frames) != n:
            raise BadInput(f"episode {rec.id}: depth {cam!r} has {len(frames)} frames, "
                           f"state has {n}")
    if rec.action is not None and len(rec.action) != n:
        raise BadInput(f"episode {rec.id}: action has {len(rec.action)} rows, state has {n}")
    start = start_time_ns if start_time_ns is not None else rec.metadata.get("start_time_ns")
    w = McapEpisodeWriter(path, force=force, episode_id=rec.id, task=rec.task, fps=rec.fps,
                          calibration=rec.calibration, state_names=rec.state_names,
                          action_names=rec.action_names, metadata=rec.metadata,
                          start_time_ns=start, jpeg_quality=jpeg_quality)
    try:
        for i in range(n):
            w.write_frame(int(round(i * 1e9 / rec.fps)),
                          images={c: f[i] for c, f in rec.images.items()},
                          depth={c: f[i] for c, f in rec.depth.items()},
                          state=rec.state[i], action=rec.action[i] if rec.action is not None
                          else None)
        return w.finish(outcome=rec.outcome, inventory=rec.inventory,
                        outcome_source=rec.outcome_source)
    except BaseException:
        w.abort()
        raise


class McapFolderWriter:
    """An ``EpisodeWriter``: each added episode becomes ``root/<id>.mcap``.

    Refuses a folder that already holds ``.mcap`` files unless ``force``; with ``force``,
    episodes with the same id are replaced and, on ``close``, StageCraft episode files that this
    writer did not write are removed (so the folder holds exactly the new set). Other files are
    left alone.
    """

    def __init__(self, root: str | Path, *, force: bool = False, jpeg_quality: int = 90,
                 start_time_ns: int | None = None):
        self.root = Path(root)
        self.force = force
        self.jpeg_quality = jpeg_quality
        self.start_time_ns = start_time_ns
        self.written: list[Path] = []
        self._ids: set[str] = set()
        if self.root.exists() and not self.root.is_dir():
            raise BadInput("is a file, not a folder for episodes", path=self.root)
        existing = sorted(self.root.glob("*.mcap")) if self.root.exists() else []
        if existing and not force:
            raise BadInput(f"already holds {len(existing)} episode file(s) (use --force to "
                           "replace them)", path=self.root)
        self.root.mkdir(parents=True, exist_ok=True)

    def add(self, rec: EpisodeRecording) -> Path:
        _check_id(rec.id)
        if rec.id in self._ids:
            raise BadInput(f"episode id {rec.id!r} was already written")
        path = write_episode(self.root / f"{rec.id}.mcap", rec, force=self.force,
                             start_time_ns=self.start_time_ns, jpeg_quality=self.jpeg_quality)
        self._ids.add(rec.id)
        self.written.append(path)
        return path

    def close(self) -> None:
        if not self.force:
            return
        keep = {p.resolve() for p in self.written}
        for p in sorted(self.root.glob("*.mcap")):
            if p.resolve() in keep:
                continue
            try:
                idx = McapIndex.open(p)
            except Exception:
                continue
            if idx.last_metadata(EPISODE_METADATA) is not None:
                p.unlink()

    def abort(self) -> None:
        """Remove the episode files this writer wrote (after a failure part way)."""
        for p in self.written:
            if p.exists():
                p.unlink()
        self.written.clear()
        self._ids.clear()

    def __enter__(self) -> McapFolderWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# ---- reader -----------------------------------------------------------------------------------

_IMAGE_SCHEMAS = {"foxglove.CompressedImage", "foxglove.RawImage"}
_TOPIC_RE = re.compile(r"^/camera/([^/]+)/(image|depth|calibration)$")


def is_own_layout(index: McapIndex) -> bool:
    """A StageCraft episode file, or at least a Foxglove-schema file with camera images."""
    if index.header is not None and index.header.profile in ("ros1", "ros2"):
        return False
    if any(mi.name == EPISODE_METADATA for mi in index.metadata_indexes):
        return True
    return any((s := index.schema_for(c)) is not None and s.name in _IMAGE_SCHEMAS
               for c in index.channels.values())


@dataclass
class Series:
    """A per-frame vector signal: times (ns since the episode start), names, values (T, n)."""

    t_ns: np.ndarray
    names: list[str]
    values: np.ndarray


class McapEpisodeAccess:
    """Frames of one own-layout episode file, read on demand through its index."""

    def __init__(self, index: McapIndex, images: dict[str, int], depths: dict[str, int],
                 start_time_ns: int | None = None):
        self.index = index
        self.images = images
        self.depths = depths
        self.start_time_ns = start_time_ns

    def _image(self, channel_id: int, data: bytes) -> np.ndarray:
        msg = decode_message(self.index, channel_id, data)
        schema = self.index.schema_for(self.index.channels[channel_id])
        if schema is not None and schema.name == "foxglove.RawImage":
            enc = msg.get("encoding", "")
            px = raw_pixels(enc, msg.get("width", 0), msg.get("height", 0), msg.get("step", 0),
                            _bytes_field(msg))
            return raw_to_rgb(enc, px)
        return decode_compressed(_bytes_field(msg))

    def _depth(self, channel_id: int, data: bytes) -> np.ndarray:
        msg = decode_message(self.index, channel_id, data)
        enc = msg.get("encoding", "")
        px = raw_pixels(enc, msg.get("width", 0), msg.get("height", 0), msg.get("step", 0),
                        _bytes_field(msg))
        return raw_to_depth(enc, px)

    def frame(self, camera: str, index: int) -> np.ndarray:
        cid = self.images[camera]
        return self._image(cid, self.index.message(cid, index).data)

    def depth(self, camera: str, index: int) -> np.ndarray | None:
        cid = self.depths.get(camera)
        if cid is None:
            return None
        return self._depth(cid, self.index.message(cid, index).data)

    def first_frames(self, cameras: Sequence[str]) -> dict[str, np.ndarray]:
        want = {self.images[c]: c for c in cameras if c in self.images}
        got = self.index.first_messages(want)
        return {want[cid]: self._image(cid, m.data) for cid, m in got.items()}

    def _series(self, topic: str, key: str) -> Series | None:
        ch = self.index.channels_by_topic().get(topic)
        if ch is None:
            return None
        n = self.index.message_count(ch.id)
        t, rows, names = [], [], []
        for i in range(n):
            m = self.index.message(ch.id, i)
            d = decode_message(self.index, ch.id, m.data)
            t.append(m.log_time - (self.start_time_ns or 0))
            rows.append(d.get(key, []))
            names = d.get("name", names)
        return Series(np.asarray(t, dtype=np.int64), list(names),
                      np.asarray(rows, dtype=np.float64).reshape(len(rows), -1))

    def states(self) -> Series | None:
        return self._series(STATE_TOPIC, "position")

    def actions(self) -> Series | None:
        return self._series(ACTION_TOPIC, "value")


def _json_field(md: Mapping[str, str], key: str, default: Any) -> Any:
    raw = md.get(key)
    if raw is None:
        return default
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return default


def read_label(index: McapIndex) -> LabelRecord | None:
    """The last ``stagecraft.label`` record of the file (the last one wins)."""
    md = index.last_metadata(LABEL_METADATA)
    if md is None or "record" not in md:
        return None
    try:
        return LabelRecord.model_validate_json(md["record"])
    except ValueError as e:
        raise BadInput(f"its stagecraft.label record is invalid ({str(e).splitlines()[0]})",
                       path=index.path) from None


def read_episode_index(index: McapIndex, *, default_id: str | None = None,
                       source_format: str = "mcap") -> tuple[Episode, list[str]]:
    """The Episode held by an own-layout file, and warnings about it."""
    warnings: list[str] = []
    md = index.last_metadata(EPISODE_METADATA) or {}
    by_topic = index.channels_by_topic()
    images: dict[str, int] = {}
    depths: dict[str, int] = {}
    calibs: dict[str, int] = {}
    for topic, ch in by_topic.items():
        schema = index.schema_for(ch)
        sname = schema.name if schema else ""
        m = _TOPIC_RE.match(topic)
        if m:
            cam, kind = m.groups()
            if kind == "image" and sname in _IMAGE_SCHEMAS:
                images[cam] = ch.id
            elif kind == "depth" and sname == "foxglove.RawImage":
                depths[cam] = ch.id
            elif kind == "calibration" and sname == "foxglove.CameraCalibration":
                calibs[cam] = ch.id
        elif sname in _IMAGE_SCHEMAS:
            images[topic.strip("/").replace("/", "_")] = ch.id
    listed = _json_field(md, "cameras", None)
    cameras = [c for c in listed if c in images] if isinstance(listed, list) else []
    cameras += sorted(c for c in images if c not in cameras)
    if isinstance(listed, list):
        for c in listed:
            if c not in images:
                warnings.append(f"camera {c!r} is listed but has no image messages")
    cameras = [c for c in cameras if index.message_count(images[c]) > 0]
    depth_cameras = [c for c in cameras if c in depths and index.message_count(depths[c]) > 0]

    # calibration and camera poses: the first message of each calibration topic and of /tf
    tf_ch = by_topic.get(TF_TOPIC)
    first = index.first_messages([calibs[c] for c in cameras if c in calibs]
                                 + ([tf_ch.id] if tf_ch is not None else []))
    links: dict[str, tuple[str, np.ndarray]] = {}
    if tf_ch is not None and tf_ch.id in first:
        try:
            tf = decode_message(index, tf_ch.id, first[tf_ch.id].data)
            items = tf.get("transforms", [tf]) if "transforms" in tf or "child_frame_id" in tf \
                else []
            for tr in items:
                T = np.eye(4)
                # protobuf leaves zero fields off the wire: inside a present rotation a
                # missing w is 0 (a half turn), only a missing rotation is the identity
                r = tr.get("rotation")
                if r is not None:
                    T[:3, :3] = quaternion_to_rotation(r.get("x", 0.0), r.get("y", 0.0),
                                                       r.get("z", 0.0), r.get("w", 0.0))
                p = tr.get("translation", {})
                T[:3, 3] = [p.get("x", 0.0), p.get("y", 0.0), p.get("z", 0.0)]
                links[tr.get("child_frame_id", "")] = (tr.get("parent_frame_id", ""), T)
        except (ValueError, KeyError, TypeError) as e:
            warnings.append(f"{TF_TOPIC} does not decode ({e}); camera poses unknown")
    base = md.get("base_frame") or None
    calibration: dict[str, CameraCalibration] = {}
    for cam in cameras:
        cid = calibs.get(cam)
        if cid is None or cid not in first:
            continue
        try:
            c = decode_message(index, cid, first[cid].data)
            K = list(c.get("K", [])) or [0.0] * 9
            D = [float(v) for v in c.get("D", [])]
            model = c.get("distortion_model", "") or "none"
            if model == "plumb_bob" and not any(D):
                model, D = "none", []
            frame_id = c.get("frame_id") or None
            T = None
            if frame_id:
                chain = compose_to_root(frame_id, links, base)
                if chain is not None:
                    T = chain[1].tolist()
            calibration[cam] = CameraCalibration(
                width=int(c.get("width", 0)), height=int(c.get("height", 0)),
                fx=float(K[0]), fy=float(K[4]), cx=float(K[2]), cy=float(K[5]),
                distortion_model=model, distortion=D, base_T_camera=T,
                depth_scale=DEPTH_MM if cam in depth_cameras else 1.0, frame_id=frame_id)
        except (ValueError, KeyError, TypeError, IndexError) as e:
            warnings.append(f"calibration of camera {cam!r} does not decode ({e})")

    counts = {c: index.message_count(images[c]) for c in cameras}
    complete = md.get("complete") == "true"
    length = int(md["frames"]) if complete and md.get("frames", "").isdigit() else (
        min(counts.values()) if counts else 0)
    if complete and counts and set(counts.values()) != {length}:
        warnings.append(f"cameras hold {counts} images, the episode says {length} frames")
        length = min([length, *counts.values()])
    try:
        fps = float(md.get("fps", "nan"))
    except ValueError:
        fps = float("nan")
    if not math.isfinite(fps) or fps <= 0:
        fps = _estimate_fps(index, images[cameras[0]]) if cameras else 0.0
    recorded = md.get("outcome")
    recorded_outcome = Outcome(recorded) if recorded in Outcome._value2member_map_ else None
    inventory = None
    if md.get("inventory"):
        try:
            inventory = Inventory.model_validate_json(md["inventory"])
        except ValueError:
            warnings.append("its recorded inventory is invalid; ignored")
    label_rec = read_label(index)
    label = label_rec.label if label_rec else None
    if label_rec is not None and label_rec.inventory is not None:
        inventory = label_rec.inventory
    extra = _json_field(md, "metadata", {})
    metadata: dict[str, Any] = dict(extra) if isinstance(extra, dict) else {}
    for key in ("layout", "tool", "base_frame", "outcome_source"):
        if key in md:
            metadata[key] = md[key]
    metadata["state_names"] = _json_field(md, "state_names", [])
    metadata["action_names"] = _json_field(md, "action_names", [])
    metadata["complete"] = complete
    start_ns = int(md["start_time_ns"]) if md.get("start_time_ns", "").isdigit() else None
    if index.recovery is not None:
        metadata["recovered"] = {"messages": index.recovery.messages,
                                 "chunks": index.recovery.chunks,
                                 "lost_bytes": index.recovery.lost_bytes}
    ep = Episode(
        id=md.get("id") or default_id or index.path.stem, task=md.get("task", ""), fps=fps,
        length=length, cameras=cameras, depth_cameras=depth_cameras, calibration=calibration,
        label=label, inventory=inventory, recorded_outcome=recorded_outcome,
        source=SourceRef(format=source_format, path=str(index.path), files=[str(index.path)]),
        metadata=metadata,
        access=McapEpisodeAccess(index, {c: images[c] for c in cameras},
                                 {c: depths[c] for c in depth_cameras}, start_ns))
    return ep, warnings


def _estimate_fps(index: McapIndex, channel_id: int) -> float:
    times = index.log_times(channel_id)
    if len(times) < 2 or times[-1] <= times[0]:
        return 0.0
    return (len(times) - 1) * 1e9 / (times[-1] - times[0])


def read_episode(path: str | Path, *, recover: bool = False) -> Episode:
    """Open one own-layout episode file (convenience for tests and scripts)."""
    from stagecraft_cli.episodes.mcap_folder import McapEpisodes

    eps = McapEpisodes(Path(path), strict=True, recover=recover).episodes()
    return eps[0]
