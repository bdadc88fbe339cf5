"""The ``vlm`` detector: ask a vision-language provider (``stagecraft_cli.models``) for boxes.

The image is resized by us before sending (``boxes.sent_size_for``), so the frame the model
answers in is known; its boxes are converted to pixels of the original image in its convention
(``boxes.py``). A box has no mask: ``ground`` builds one from depth inside the box.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from stagecraft_cli.errors import BadInput
from stagecraft_cli.ground.boxes import (
    BOX_FORMATS,
    default_box_format,
    sent_size_for,
    to_original_pixels,
)
from stagecraft_cli.ground.detectors import Candidate, Query

PROMPTS = Path(__file__).resolve().parents[2] / "prompts"
BOX_KEYS = ("box", "box_2d", "bbox_2d", "bbox")

ANSWER_SCHEMA: dict[str, Any] = {
    "type": "object",
    "additionalProperties": False,
    "required": ["objects"],
    "properties": {
        "objects": {
            "type": "array",
            "items": {
                "type": "object",
                "additionalProperties": False,
                "required": ["name", "box", "confidence", "label"],
                "properties": {
                    "name": {"type": "string"},
                    "box": {"type": "array", "items": {"type": "number"}},
                    "confidence": {"type": "number"},
                    "label": {"type": "string"},
                },
            },
        },
    },
}


def _prompt_file(name: str) -> str:
    """A template from ``$STAGECRAFT_PROMPTS`` (a user's edited copies) if it has it, else ours."""
    import os

    user = os.environ.get("STAGECRAFT_PROMPTS")
    path = Path(user) / name if user and (Path(user) / name).is_file() else PROMPTS / name
    if not path.is_file():
        raise BadInput("prompt template is missing", path=path)
    return path.read_text(encoding="utf-8")


def box_instruction(fmt: str) -> str:
    for line in _prompt_file("ground_box_formats.txt").splitlines():
        key, sep, text = line.partition(":")
        if sep and not line.startswith("#") and key.strip() == fmt:
            return text.strip()
    raise BadInput(f"no instruction for box format {fmt!r} in prompts/ground_box_formats.txt")


def build_prompt(queries: list[Query], fmt: str, sent_size: tuple[int, int]) -> str:
    objects = "\n".join(f"- {q.name}: {q.description or q.name.replace('_', ' ')}"
                        for q in queries)
    return _prompt_file("ground_boxes.txt").format(
        width=sent_size[0], height=sent_size[1], objects=objects,
        box_instruction=box_instruction(fmt))


def parse_answer(data: Any, queries: list[Query], fmt: str, original_size: tuple[int, int],
                 sent_size: tuple[int, int]) -> tuple[list[Candidate], list[str]]:
    """The model's JSON -> (candidates in original pixels, warnings about entries not used).

    Entries for names not asked for, or with malformed boxes, are reported, never used silently.
    """
    items = data.get("objects", data.get("detections")) if isinstance(data, dict) else data
    if not isinstance(items, list):
        raise BadInput("the model's answer has no list of objects")
    wanted = {q.name for q in queries}
    out: list[Candidate] = []
    warnings: list[str] = []
    for i, it in enumerate(items):
        if not isinstance(it, dict):
            warnings.append(f"entry {i} is not an object")
            continue
        name = str(it.get("name", "")).strip()
        if name not in wanted:
            warnings.append(f"entry {i} names {name!r}, which was not asked for")
            continue
        box = next((it[k] for k in BOX_KEYS if k in it), None)
        if box is None:
            continue  # the model says it is not there
        try:
            xyxy = to_original_pixels(box, fmt, original_size, sent_size)
        except (ValueError, TypeError) as e:
            warnings.append(f"entry {i} ({name}): unusable box {box!r} ({e})")
            continue
        conf = it.get("confidence", it.get("score"))
        try:
            score = float(conf) if conf is not None else 1.0
        except (TypeError, ValueError):
            warnings.append(f"entry {i} ({name}): confidence {conf!r} is not a number")
            continue
        out.append(Candidate(name=name, score=min(max(score, 0.0), 1.0), box_xyxy=xyxy,
                             mask=None, label=str(it.get("label") or "") or None,
                             extra={"raw_box": list(box), "box_format": fmt}))
    return out, warnings


def encode_png(image: np.ndarray, size: tuple[int, int]) -> bytes:
    import cv2

    img = image
    if (image.shape[1], image.shape[0]) != size:
        img = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    if not ok:
        raise BadInput("could not encode the image for the model")
    return buf.tobytes()


class VlmDetector:
    """Boxes from a vision-language model. ``provider`` is a ``stagecraft_cli.models`` Provider."""

    name = "vlm"

    def __init__(self, provider: Any, *, box_format: str | None = None,
                 max_side: int | None = None):
        self.provider = provider
        kind = getattr(provider, "kind", "")
        self.box_format = box_format or default_box_format(kind, getattr(provider, "model", ""))
        if self.box_format not in BOX_FORMATS:
            raise BadInput(f"unknown box format {self.box_format!r} "
                           f"(use one of {', '.join(BOX_FORMATS)})")
        limits = getattr(provider, "limits", None)
        self.max_side = max_side or min(getattr(limits, "max_side", 1024), 1024)
        self.warnings: list[str] = []
        self.sent_size: tuple[int, int] | None = None

    @classmethod
    def from_spec(cls, spec: str, *, box_format: str | None = None, **provider_options: Any):
        from stagecraft_cli.models import make_provider

        return cls(make_provider(spec, **provider_options), box_format=box_format)

    def describe(self) -> dict:
        return {"name": self.name, "model": getattr(self.provider, "spec", None),
                "box_format": self.box_format, "sent_size": self.sent_size}

    def detect(self, image: np.ndarray, queries: list[Query]) -> list[Candidate]:
        from stagecraft_cli.models import ImagePart, ModelRequest, TextPart

        h, w = image.shape[:2]
        sent = sent_size_for((w, h), self.max_side, self.box_format)
        self.sent_size = sent
        png = encode_png(image, sent)
        req = ModelRequest(parts=[ImagePart(data=png, mime="image/png", width=sent[0],
                                            height=sent[1]),
                                  TextPart(build_prompt(queries, self.box_format, sent))],
                           schema=ANSWER_SCHEMA, schema_name="boxes", temperature=None)
        reply = self.provider.complete(req)
        cands, warnings = parse_answer(reply.data, queries, self.box_format, (w, h), sent)
        self.warnings.extend(warnings)
        return cands
