"""Camera geometry for grounding: pixels, depth, points and grasp estimates.

Frames and units, stated once (they match ``episodes/model.py``):
- ``camera``: OpenCV optical frame, x right, y down, z forward (along the optical axis), metres;
- ``base``: the robot's base frame, z up, metres; ``base_T_camera`` (4x4) maps ``p_camera`` to
  ``p_base = base_T_camera @ [p_camera, 1]``;
- pixel coordinates ``uv = (u, v)``: u to the right (column), v down (row); the centre of the pixel
  in column ``i``, row ``j`` is at ``(u, v) = (i, j)`` (OpenCV's convention, the one ``cx, cy``
  are given in). A MuJoCo camera has ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2`` in it;
- depth ``z`` is the distance along the optical axis (not along the ray), metres; 0 and non-finite
  values are invalid;
- boxes ``xyxy`` (see ``detectors.py``) use *edge* coordinates: the image spans ``[0, W] x [0, H]``
  and pixel ``(i, j)`` covers ``[i, i + 1) x [j, j + 1)``, so a pixel centre sits at ``+0.5``
  in box coordinates;
- yaw: angle about base +z, from base +x, radians, in ``(-pi/2, pi/2]`` (an axis, not a direction).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Robust statistics: 1.4826 * MAD estimates the standard deviation of a normal distribution.
MAD_TO_SIGMA = 1.4826


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """The 3x3 pinhole matrix K (pixel-centre convention above)."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def project(K: np.ndarray, p_camera: np.ndarray) -> np.ndarray:
    """Points in the camera frame (N, 3), z > 0 -> pixel coordinates uv (N, 2)."""
    p = np.atleast_2d(np.asarray(p_camera, dtype=float))
    z = p[:, 2]
    return np.stack([K[0, 0] * p[:, 0] / z + K[0, 2], K[1, 1] * p[:, 1] / z + K[1, 2]], axis=1)


def deproject(K: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Pixel coordinates uv (N, 2) and optical-axis depths z (N,) in metres -> p_camera (N, 3)."""
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    z = np.asarray(z, dtype=float).reshape(-1)
    x = (uv[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[:, 1] - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=1)


def undistort_uv(K: np.ndarray, distortion: list[float] | np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Remove lens distortion (OpenCV plumb_bob / rational coefficients) from pixel coordinates."""
    d = np.asarray(distortion, dtype=float).reshape(-1)
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    if d.size == 0 or not np.any(d):
        return uv
    import cv2

    out = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, d, P=K)
    return out.reshape(-1, 2)


def transform_points(a_T_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Points in frame b (N, 3) -> frame a, with the 4x4 transform ``a_T_b``."""
    p = np.atleast_2d(np.asarray(p_b, dtype=float))
    T = np.asarray(a_T_b, dtype=float)
    return p @ T[:3, :3].T + T[:3, 3]


def invert_transform(a_T_b: np.ndarray) -> np.ndarray:
    """``a_T_b`` -> ``b_T_a`` for a rigid transform."""
    T = np.asarray(a_T_b, dtype=float)
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """Boolean image: depth is finite and > 0."""
    d = np.asarray(depth)
    return np.isfinite(d) & (d > 0)


def mask_points_camera(K: np.ndarray, depth: np.ndarray, mask: np.ndarray,
                       distortion: list[float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The valid-depth pixels of ``mask`` deprojected: (p_camera (N, 3), uv (N, 2) centres)."""
    if depth.shape != mask.shape:
        raise ValueError(f"depth {depth.shape} and mask {mask.shape} differ in size")
    keep = mask.astype(bool) & valid_depth(depth)
    rows, cols = np.nonzero(keep)
    uv = np.stack([cols, rows], axis=1).astype(float)
    z = depth[rows, cols].astype(float)
    uv_u = undistort_uv(K, distortion or [], uv) if len(uv) else uv
    return deproject(K, uv_u, z), uv


def robust_inliers(values: np.ndarray, k: float = 3.5, floor: float = 0.0) -> np.ndarray:
    """Boolean: ``|v - median| <= k * max(1.4826 * MAD, floor)`` (all True for < 3 values)."""
    v = np.asarray(values, dtype=float)
    if v.size < 3:
        return np.ones(v.shape, dtype=bool)
    med = np.median(v)
    sigma = max(MAD_TO_SIGMA * float(np.median(np.abs(v - med))), floor)
    return np.abs(v - med) <= k * sigma


def reject_outliers(p_camera: np.ndarray, k: float = 3.5, depth_floor_m: float = 0.01,
                    spread_floor_m: float = 0.01) -> np.ndarray:
    """Inliers of a mask's points (boolean, N): robust on camera depth, then on 3D distance.

    Depth first (mask edges bleeding onto the table or background give far depths), then distance
    from the median point (flying pixels). The floors keep a genuinely deep object (seen edge-on)
    from losing its ends when its MAD is tiny.
    """
    p = np.atleast_2d(np.asarray(p_camera, dtype=float))
    keep = robust_inliers(p[:, 2], k=k, floor=depth_floor_m)
    if keep.sum() >= 3:
        q = p[keep]
        dist = np.linalg.norm(q - np.median(q, axis=0), axis=1)
        med = np.median(dist)
        sigma = max(MAD_TO_SIGMA * float(np.median(np.abs(dist - med))), spread_floor_m)
        keep[np.flatnonzero(keep)[dist > med + k * sigma]] = False
    return keep


def principal_axis_yaw(xy: np.ndarray) -> tuple[float, float]:
    """PCA of points in the base XY plane -> (yaw of the major axis, elongation in [0, 1]).

    Elongation is ``1 - minor/major`` of the standard deviations: 0 for a round footprint, where
    the yaw means nothing; near 1 for a long thin one.
    """
    q = np.atleast_2d(np.asarray(xy, dtype=float))
    if len(q) < 3:
        return 0.0, 0.0
    cov = np.cov((q - q.mean(axis=0)).T)
    evals, evecs = np.linalg.eigh(cov)  # ascending
    major = evecs[:, 1]
    yaw = wrap_axis(math.atan2(major[1], major[0]))
    lo, hi = math.sqrt(max(evals[0], 0.0)), math.sqrt(max(evals[1], 0.0))
    return yaw, (0.0 if hi <= 0 else 1.0 - lo / hi)


def wrap_axis(angle: float) -> float:
    """An axis angle into (-pi/2, pi/2]."""
    a = math.fmod(angle, math.pi)
    if a <= -math.pi / 2:
        a += math.pi
    elif a > math.pi / 2:
        a -= math.pi
    return a


def yaw_quaternion_top_down(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion [w, x, y, z] of a gripper frame pointing down (z = -base z), closing along x.

    The frame is Rz(yaw) @ Rx(pi): x = (cos yaw, sin yaw, 0), z = (0, 0, -1).
    """
    h = yaw / 2.0
    # Rz(yaw) = (cos h, 0, 0, sin h); Rx(pi) = (0, 1, 0, 0); product Rz * Rx:
    return (0.0, math.cos(h), math.sin(h), 0.0)


def _extent_elongation(xy: np.ndarray, yaw: float, trim: float = 2.0) -> float:
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.asarray(xy, dtype=float) @ np.array([[c, s], [-s, c]]).T
    ext = np.percentile(local, 100 - trim, axis=0) - np.percentile(local, trim, axis=0)
    return 0.0 if max(ext) <= 0 else float(1.0 - min(ext) / max(ext))


def footprint_axes(xy: np.ndarray, round_elongation: float = 0.15) -> tuple[float, float, bool]:
    """Orientation of a footprint: (major-axis yaw, elongation, whether the yaw is meaningful).

    The yaw is PCA's (the mask's principal axis); the elongation is ``1 - width/length`` of the
    trimmed extents along it (PCA's own ratio is skewed by the uneven density of the visible
    points). When no axis dominates (a square box, a disc), the minimum-area rectangle decides:
    a footprint that fills its rectangle (> 0.9: a square) takes the rectangle's edge direction;
    one that does not (a disc fills pi/4) is round and its yaw means nothing.
    """
    q = np.atleast_2d(np.asarray(xy, dtype=float))
    yaw, _ = principal_axis_yaw(q)
    if len(q) < 5:
        return yaw, 0.0, False
    elong = _extent_elongation(q, yaw)
    if elong >= round_elongation:
        return yaw, elong, True
    import cv2

    pts = q.astype(np.float32)
    r = np.linalg.norm(pts - np.median(pts, axis=0), axis=1)
    pts = pts[r <= np.percentile(r, 99)]  # flying pixels would stretch the rectangle
    (_, _), (w, h), angle = cv2.minAreaRect(pts)
    if w * h <= 0:
        return yaw, elong, False
    fill = cv2.contourArea(cv2.convexHull(pts)) / (w * h)
    edge = math.radians(angle) if w >= h else math.radians(angle) + math.pi / 2
    return wrap_axis(edge), elong, bool(fill > 0.9)


@dataclass(frozen=True)
class GraspEstimate:
    """Where to grasp an object seen as points in the base frame (metres, radians)."""

    position: tuple[float, float, float]  # grasp point: footprint centre, at the top surface
    centroid: tuple[float, float, float]  # mean of the inlier points
    yaw: float  # major axis of the footprint
    grasp_yaw: float  # closing direction of a top-down gripper: across the major axis
    yaw_defined: bool  # False for a round footprint (any yaw will do)
    elongation: float  # 1 - width/length: 0 round or square .. 1 long
    extent: tuple[float, float, float]  # length (major), width (minor), height (visible), metres
    points: int  # inlier points used
    rejected: int  # points rejected as outliers


def estimate_grasp(p_base: np.ndarray, *, top_percentile: float = 95.0,
                   trim_percentile: float = 2.0, rejected: int = 0) -> GraspEstimate:
    """Grasp point, yaw and extent from an object's (inlier) points in the base frame.

    XY is the centre of the footprint's trimmed extent along its axes (the top surface seen from
    above covers the whole footprint, while the visible side faces crowd the near edge, so a
    plain mean is pulled toward the camera); Z is a high percentile of the heights (the top
    surface, robust to a few flying pixels); yaw comes from PCA of the XY points
    (``footprint_axes``).
    """
    p = np.atleast_2d(np.asarray(p_base, dtype=float))
    if len(p) == 0:
        raise ValueError("no points")
    xy = p[:, :2]
    yaw, elong, defined = footprint_axes(xy)
    c, s = math.cos(yaw), math.sin(yaw)
    axes = np.array([[c, s], [-s, c]])  # rows: major, minor
    local = xy @ axes.T
    lo = np.percentile(local, trim_percentile, axis=0)
    hi = np.percentile(local, 100.0 - trim_percentile, axis=0)
    if hi[1] - lo[1] > hi[0] - lo[0]:  # keep "major" the longer side
        yaw = wrap_axis(yaw + math.pi / 2)
        lo, hi = lo[::-1], hi[::-1]
        axes = axes[::-1]
    centre_xy = ((lo + hi) / 2.0) @ axes
    z = p[:, 2]
    z_top = float(np.percentile(z, top_percentile))
    z_low = float(np.percentile(z, trim_percentile))
    mean = p.mean(axis=0)
    return GraspEstimate(
        position=(float(centre_xy[0]), float(centre_xy[1]), z_top),
        centroid=(float(mean[0]), float(mean[1]), float(mean[2])),
        yaw=yaw,
        grasp_yaw=wrap_axis(yaw + math.pi / 2),
        yaw_defined=defined,
        elongation=elong,
        extent=(float(hi[0] - lo[0]), float(hi[1] - lo[1]), max(z_top - z_low, 0.0)),
        points=len(p),
        rejected=rejected,
    )


def fit_plane_ransac(points: np.ndarray, *, threshold: float = 0.005, iterations: int = 200,
                     seed: int = 0) -> tuple[np.ndarray, float] | None:
    """Plane ``n . p + d = 0`` (unit n with n_z >= 0) with most points within ``threshold`` m.

    Refined by least squares on its inliers. None with fewer than 3 points. Seeded: deterministic.
    """
    p = np.atleast_2d(np.asarray(points, dtype=float))
    if len(p) < 3:
        return None
    rng = np.random.default_rng(seed)
    best_count, best = -1, None
    for _ in range(iterations):
        a, b, c = p[rng.choice(len(p), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue
        n = n / norm
        d = -float(n @ a)
        count = int((np.abs(p @ n + d) < threshold).sum())
        if count > best_count:
            best_count, best = count, (n, d)
    if best is None:
        return None
    n, d = best
    inl = p[np.abs(p @ n + d) < threshold]
    if len(inl) >= 3:
        centre = inl.mean(axis=0)
        _, _, vt = np.linalg.svd(inl - centre, full_matrices=False)
        n = vt[2]
        d = -float(n @ centre)
    if n[2] < 0:
        n, d = -n, -d
    return n, d
