"""Images as the models see them: cameras side by side at a common height, aspect kept,
downscaled to a provider's size limit, encoded once."""

from __future__ import annotations

import numpy as np

from stagecraft_cli.models.base import ImagePart


def side_by_side(frames: list[np.ndarray]) -> np.ndarray:
    """Join RGB frames left to right, each scaled to the first frame's height (aspect kept):
    the main camera keeps its full resolution."""
    import cv2

    if not frames:
        raise ValueError("no frames to join")
    h = frames[0].shape[0]
    out = []
    for f in frames:
        if f.ndim == 2:
            f = np.repeat(f[:, :, None], 3, axis=2)
        if f.shape[0] != h:
            w = max(1, round(f.shape[1] * h / f.shape[0]))
            how = cv2.INTER_AREA if f.shape[0] > h else cv2.INTER_LINEAR
            f = cv2.resize(f, (w, h), interpolation=how)
        out.append(np.ascontiguousarray(f[:, :, :3], dtype=np.uint8))
    return out[0] if len(out) == 1 else np.hstack(out)


def fit(img: np.ndarray, max_side: int) -> np.ndarray:
    """Downscale so the longer side is at most ``max_side`` (never upscales)."""
    import cv2

    h, w = img.shape[:2]
    s = max(h, w)
    if s <= max_side:
        return img
    k = max_side / s
    return cv2.resize(img, (max(1, round(w * k)), max(1, round(h * k))),
                      interpolation=cv2.INTER_AREA)


def encode(img: np.ndarray, fmt: str = "jpeg", quality: int = 90) -> ImagePart:
    """RGB array -> ImagePart (JPEG by default: a tenth of PNG's bytes for camera images)."""
    import cv2

    bgr = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR)
    if fmt == "png":
        ok, buf = cv2.imencode(".png", bgr)
        mime = "image/png"
    else:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
        mime = "image/jpeg"
    if not ok:
        raise ValueError("image encoding failed")
    return ImagePart(data=buf.tobytes(), mime=mime, width=img.shape[1], height=img.shape[0])
