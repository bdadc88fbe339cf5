"""Box conventions of vision-language models, converted to pixels of the original image.

Every model answers in its own frame. We resize the image ourselves before sending it (``sent``
size known exactly), then map the model's numbers back to the original image's edge coordinates
(the image spans ``[0, W] x [0, H]``):

============  ==========================================  ===================================
format        the model's numbers                         models
============  ==========================================  ===================================
``yx1000``    ``[ymin, xmin, ymax, xmax]``, 0..1000        Gemini ``box_2d``
``xy1000``    ``[x1, y1, x2, y2]``, 0..1000                Qwen3-VL
``xy1``       ``[x1, y1, x2, y2]``, 0..1                   Moondream
``sent_px``   ``[x1, y1, x2, y2]``, pixels of the sent     Qwen2.5-VL (absolute coordinates of
              image                                       its input; we send a size it keeps)
``px``        ``[x1, y1, x2, y2]``, pixels of the sent    plain pixel answers (other models)
              image
============  ==========================================  ===================================
"""

from __future__ import annotations

import math
import re

from stagecraft_cli.errors import BadInput

BOX_FORMATS = ("yx1000", "xy1000", "xy1", "sent_px", "px")
Box = tuple[float, float, float, float]


def default_box_format(kind: str, model: str) -> str:
    """The convention a provider/model answers in, from its spec (``--box-format`` overrides)."""
    m = model.lower()
    if kind == "gemini" or "gemini" in m:
        return "yx1000"
    if re.search(r"qwen2(\.5)?-?vl|qwen2\.5", m):
        return "sent_px"
    if "qwen" in m:  # Qwen3-VL and later
        return "xy1000"
    if "moondream" in m:
        return "xy1"
    return "px"


def to_original_pixels(values: list[float] | tuple[float, ...], fmt: str,
                       original_size: tuple[int, int], sent_size: tuple[int, int]) -> Box:
    """A model's four numbers -> ``(x1, y1, x2, y2)`` in pixels of the original image, ordered
    and clipped to it. Sizes are ``(width, height)``. Raises ValueError on a malformed box."""
    if fmt not in BOX_FORMATS:
        raise BadInput(f"unknown box format {fmt!r} (use one of {', '.join(BOX_FORMATS)})")
    if len(values) != 4:
        raise ValueError(f"a box needs 4 numbers, got {len(values)}")
    a, b, c, d = (float(v) for v in values)
    if not all(math.isfinite(v) for v in (a, b, c, d)):
        raise ValueError("box has a non-finite number")
    w, h = original_size
    sw, sh = sent_size
    if fmt == "yx1000":
        x1, y1, x2, y2 = b / 1000 * w, a / 1000 * h, d / 1000 * w, c / 1000 * h
    elif fmt == "xy1000":
        x1, y1, x2, y2 = a / 1000 * w, b / 1000 * h, c / 1000 * w, d / 1000 * h
    elif fmt == "xy1":
        x1, y1, x2, y2 = a * w, b * h, c * w, d * h
    else:  # sent_px, px: pixels of the image as sent
        x1, y1, x2, y2 = a * w / sw, b * h / sh, c * w / sw, d * h / sh
    x1, x2 = sorted((x1, x2))
    y1, y2 = sorted((y1, y2))
    x1, x2 = min(max(x1, 0.0), w), min(max(x2, 0.0), w)
    y1, y2 = min(max(y1, 0.0), h), min(max(y2, 0.0), h)
    if x2 - x1 < 1.0 or y2 - y1 < 1.0:
        raise ValueError("box is empty after conversion")
    return (x1, y1, x2, y2)


def sent_size_for(original_size: tuple[int, int], max_side: int, fmt: str,
                  multiple: int = 28) -> tuple[int, int]:
    """The size to resize to before sending: aspect kept, longest side <= ``max_side``.

    For ``sent_px`` (Qwen2.5-VL answers in pixels of its own resized input) both sides are made
    multiples of ``multiple`` (its 28 px patch grid), so its own resize is the identity and its
    pixels are ours.
    """
    w, h = original_size
    s = min(1.0, max_side / max(w, h))
    nw, nh = max(1, round(w * s)), max(1, round(h * s))
    if fmt == "sent_px":
        nw = max(multiple, int(round(nw / multiple)) * multiple)
        nh = max(multiple, int(round(nh / multiple)) * multiple)
        while max(nw, nh) > max(max_side, multiple):
            nw, nh = max(multiple, nw - multiple), max(multiple, nh - multiple)
    return nw, nh
