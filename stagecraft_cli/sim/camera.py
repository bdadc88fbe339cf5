"""Camera geometry: MuJoCo cameras to OpenCV calibration, and depth deprojection.

MuJoCo cameras look along their -z with y up; the OpenCV optical frame has x right, y down,
z forward, so ``base_R_optical = base_R_mujoco @ diag(1, -1, -1)``. ``fovy`` is vertical:
``f = 0.5 * H / tan(fovy / 2)``. Pixel centres sit at integer coordinates (OpenCV), so the
principal point is ``((W - 1) / 2, (H - 1) / 2)``. Depth is metres along the optical axis.
"""

from __future__ import annotations

import math

import numpy as np

from stagecraft_cli.episodes.model import CameraCalibration

MUJOCO_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])


def calibration(model, data, camera: str, width: int, height: int) -> CameraCalibration:
    """Exact calibration of a MuJoCo camera at the current state (needs ``mj_forward``)."""
    cid = model.camera(camera).id
    fovy = math.radians(float(model.cam_fovy[cid]))
    f = 0.5 * height / math.tan(fovy / 2)
    T = np.eye(4)
    T[:3, :3] = data.cam_xmat[cid].reshape(3, 3) @ MUJOCO_TO_OPTICAL
    T[:3, 3] = data.cam_xpos[cid]
    return CameraCalibration(width=width, height=height, fx=f, fy=f, cx=(width - 1) / 2,
                             cy=(height - 1) / 2, base_T_camera=T.tolist(), depth_scale=1.0,
                             frame_id=camera)


def deproject(depth: np.ndarray, calib: CameraCalibration, mask: np.ndarray | None = None,
              frame: str = "base") -> np.ndarray:
    """Pixels (all, or those in ``mask``) with valid depth -> (N, 3) points in metres, in the base
    frame (``frame="base"``, needs ``base_T_camera``) or the optical frame (``frame="camera"``)."""
    valid = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        valid &= mask
    v, u = np.nonzero(valid)
    z = depth[v, u].astype(np.float64)
    x = (u - calib.cx) / calib.fx * z
    y = (v - calib.cy) / calib.fy * z
    pts = np.stack([x, y, z], axis=1)
    if frame == "camera":
        return pts
    T = calib.transform()
    if T is None:
        raise ValueError("calibration has no base_T_camera")
    return pts @ T[:3, :3].T + T[:3, 3]


def project(points_base: np.ndarray, calib: CameraCalibration) -> np.ndarray:
    """(N, 3) base-frame points -> (N, 2) pixel coordinates (u, v)."""
    T = np.linalg.inv(calib.transform())
    p = np.asarray(points_base, float) @ T[:3, :3].T + T[:3, 3]
    return np.stack([calib.fx * p[:, 0] / p[:, 2] + calib.cx,
                     calib.fy * p[:, 1] / p[:, 2] + calib.cy], axis=1)
