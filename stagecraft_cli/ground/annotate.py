"""The annotated scene: masks tinted, boxes, names with status and score, grasp point and axis."""

from __future__ import annotations

import numpy as np

STATUS_COLOURS = {  # RGB
    "found": (40, 200, 60),
    "ambiguous": (250, 170, 20),
    "no_depth": (220, 60, 220),
    "not_found": (230, 40, 40),
}


def annotate(image: np.ndarray, items: list[dict]) -> np.ndarray:
    """``items``: dicts with name, status, score, box (xyxy or None), mask (bool or None),
    pixel (u, v or None), yaw_pixel_dir ((du, dv) or None). Returns a new RGB image."""
    import cv2

    out = image.copy()
    for it in items:
        colour = STATUS_COLOURS.get(it["status"], (255, 255, 255))
        m = it.get("mask")
        if m is not None and m.any():
            out[m] = (0.55 * out[m] + 0.45 * np.array(colour)).astype(np.uint8)
    scale = max(0.35, min(out.shape[:2]) / 900)
    th = max(1, round(scale * 2))
    not_found_row = 0
    for it in items:
        colour = STATUS_COLOURS.get(it["status"], (255, 255, 255))
        score = it.get("score")
        text = f"{it['name']} {it['status']}" + (f" {score:.2f}" if score is not None else "")
        box = it.get("box")
        if box is None:
            not_found_row += 1
            org = (4, int(not_found_row * 22 * scale / 0.5))
            cv2.putText(out, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, th, cv2.LINE_AA)
            continue
        x1, y1, x2, y2 = (round(v) for v in box)
        cv2.rectangle(out, (x1, y1), (x2 - 1, y2 - 1), colour, th)
        (tw, tht), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, th)
        ty = y1 - 3 if y1 - tht - 4 >= 0 else y2 + tht + 3
        cv2.rectangle(out, (x1, ty - tht - 2), (x1 + tw + 2, ty + 2), (0, 0, 0), -1)
        cv2.putText(out, text, (x1 + 1, ty), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, th,
                    cv2.LINE_AA)
        px = it.get("pixel")
        if px is not None:
            u, v = round(px[0]), round(px[1])
            cv2.drawMarker(out, (u, v), (255, 255, 255), cv2.MARKER_CROSS, 12, th + 1)
            cv2.drawMarker(out, (u, v), (0, 0, 0), cv2.MARKER_CROSS, 10, th)
            d = it.get("yaw_pixel_dir")
            if d is not None:
                cv2.line(out, (round(u - d[0]), round(v - d[1])),
                         (round(u + d[0]), round(v + d[1])), (255, 255, 255), th, cv2.LINE_AA)
    return out
