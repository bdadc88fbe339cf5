"""Masks from boxes: a detector that gives only a box still yields many pixels for 3D.

Inside the box, the object is the foreground that stands above the supporting surface. The
surface is a plane fitted (RANSAC, in the base frame) to the valid depth in a ring around the box;
the mask is the largest connected set of in-box pixels more than ``min_height`` above it.
"""

from __future__ import annotations

import numpy as np

from stagecraft_cli.ground import geometry as geo


def box_pixels(box_xyxy: tuple[float, float, float, float], shape: tuple[int, int]) -> np.ndarray:
    """Boolean image of the pixels whose centres lie inside the box (edge coordinates)."""
    h, w = shape
    x1, y1, x2, y2 = box_xyxy
    cols = np.arange(w) + 0.5
    rows = np.arange(h) + 0.5
    in_x = (cols >= x1) & (cols <= x2)
    in_y = (rows >= y1) & (rows <= y2)
    return in_y[:, None] & in_x[None, :]


def mask_box(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    """Tight box (edge coordinates) of a boolean mask; None if empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return None
    return (float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1))


def mask_from_box_depth(depth: np.ndarray, box_xyxy: tuple[float, float, float, float],
                        K: np.ndarray, base_T_camera: np.ndarray, *,
                        distortion: list[float] | None = None, ring_frac: float = 0.25,
                        min_height: float = 0.008) -> tuple[np.ndarray, str]:
    """A mask for the object in ``box_xyxy`` built from depth: (mask, how it was made).

    ``how`` is ``"depth-above-plane"`` when a support plane was found around the box, else
    ``"depth-nearest-cluster"`` (the in-box pixels near the closest robust depth). The mask may be
    empty (no valid depth in the box); callers report that per object.
    """
    import cv2

    h, w = depth.shape
    inside = box_pixels(box_xyxy, (h, w)) & geo.valid_depth(depth)
    if not inside.any():
        return np.zeros((h, w), dtype=bool), "depth-empty"
    x1, y1, x2, y2 = box_xyxy
    mx, my = ring_frac * (x2 - x1) + 2, ring_frac * (y2 - y1) + 2
    outer = box_pixels((x1 - mx, y1 - my, x2 + mx, y2 + my), (h, w))
    ring = outer & ~box_pixels(box_xyxy, (h, w)) & geo.valid_depth(depth)

    fg = np.zeros((h, w), dtype=bool)
    how = "depth-nearest-cluster"
    plane = None
    if ring.sum() >= 30:
        p_ring, _ = geo.mask_points_camera(K, depth, ring, distortion)
        if len(p_ring) > 3000:  # a plane needs few points; keep the fit fast
            p_ring = p_ring[np.linspace(0, len(p_ring) - 1, 3000).astype(int)]
        plane = geo.fit_plane_ransac(geo.transform_points(base_T_camera, p_ring))
    if plane is not None and plane[0][2] > 0.9:  # a roughly horizontal support
        n, d = plane
        p_in, uv = geo.mask_points_camera(K, depth, inside, distortion)
        height = geo.transform_points(base_T_camera, p_in) @ n + d
        sel = height > min_height
        cols, rows = uv[sel, 0].astype(int), uv[sel, 1].astype(int)
        fg[rows, cols] = True
        how = "depth-above-plane"
    if not fg.any():
        z = depth[inside]
        near = float(np.percentile(z, 5))
        fg = inside & (depth <= near + max(0.03, 0.5 * (float(np.median(z)) - near)))
        how = "depth-nearest-cluster"
    n_lab, labels = cv2.connectedComponents(fg.astype(np.uint8), connectivity=8)
    if n_lab > 2:
        counts = np.bincount(labels.reshape(-1))[1:]
        fg = labels == (1 + int(np.argmax(counts)))
    return fg, how
