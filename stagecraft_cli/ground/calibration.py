"""``--camera calib.json``: a camera's intrinsics, image size, depth scale and pose in the base
frame.

Accepted forms (one JSON object; see docs/ground.md):

1. StageCraft's own (``CameraCalibration``, as in snapshots)::

     {"width": 640, "height": 480, "fx": 515.0, "fy": 515.0, "cx": 319.5, "cy": 239.5,
      "depth_scale": 0.001, "base_T_camera": [[...4 rows of 4...]]}

2. ROS ``sensor_msgs/CameraInfo``-like: ``width``, ``height``, ``k`` (or ``K``) as 9 numbers
   row-major, optional ``d``/``D`` and ``distortion_model``, plus ``depth_scale`` and the pose.

The pose is either ``base_T_camera`` (4x4, camera = OpenCV optical frame) or
``{"base_T_camera": {"translation": [x, y, z], "quaternion": [w, x, y, z]}}``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from stagecraft_cli.episodes.model import CameraCalibration
from stagecraft_cli.errors import BadInput


def quaternion_matrix(q: list[float]) -> np.ndarray:
    """[w, x, y, z] (normalised here) -> 3x3 rotation matrix."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n < 1e-12:
        raise ValueError("zero quaternion")
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_quaternion(R: np.ndarray) -> list[float]:
    """3x3 rotation matrix -> [w, x, y, z] with w >= 0."""
    R = np.asarray(R, dtype=float)
    w = math.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    return [w, x, y, z]


def _pose(value: Any) -> list[list[float]] | None:
    if value is None:
        return None
    if isinstance(value, dict):
        t = value.get("translation")
        q = value.get("quaternion", value.get("rotation"))
        if t is None or q is None or len(t) != 3 or len(q) != 4:
            raise ValueError("base_T_camera as an object needs translation [x, y, z] and "
                             "quaternion [w, x, y, z]")
        T = np.eye(4)
        T[:3, :3] = quaternion_matrix(q)
        T[:3, 3] = [float(v) for v in t]
        return T.tolist()
    T = np.asarray(value, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"base_T_camera must be 4x4, not {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValueError("base_T_camera is not a rigid transform")
    return T.tolist()


def calibration_from_dict(d: dict) -> CameraCalibration:
    """Either accepted form -> CameraCalibration. Raises ValueError with what is wrong."""
    if not isinstance(d, dict):
        raise ValueError("not a JSON object")
    pose = _pose(d.get("base_T_camera"))
    K = d.get("k", d.get("K"))
    if K is not None and "fx" not in d:
        k = np.asarray(K, dtype=float).reshape(-1)
        if k.size != 9:
            raise ValueError("K must have 9 numbers (row-major 3x3)")
        if "width" not in d or "height" not in d:
            raise ValueError("width and height are required")
        return CameraCalibration(
            width=int(d["width"]), height=int(d["height"]), fx=k[0], fy=k[4], cx=k[2], cy=k[5],
            distortion_model=str(d.get("distortion_model") or "none"),
            distortion=[float(v) for v in (d.get("d", d.get("D")) or [])],
            base_T_camera=pose, depth_scale=float(d.get("depth_scale", 0.001)),
            frame_id=(d.get("header") or {}).get("frame_id") if isinstance(d.get("header"), dict)
            else d.get("frame_id"))
    fields = {k: v for k, v in d.items() if k in CameraCalibration.model_fields}
    unknown = sorted(set(d) - set(CameraCalibration.model_fields))
    if unknown:
        raise ValueError(f"unknown field(s) {', '.join(unknown)}")
    fields["base_T_camera"] = pose
    return CameraCalibration.model_validate(fields)


def load_calibration_file(path: str | Path) -> CameraCalibration:
    p = Path(path)
    if not p.is_file():
        raise BadInput("camera calibration file not found", path=p)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
        return calibration_from_dict(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BadInput(f"camera calibration is not JSON ({e})", path=p) from None
    except (ValueError, TypeError) as e:
        raise BadInput(f"camera calibration is invalid ({str(e).splitlines()[0]})",
                       path=p) from None
