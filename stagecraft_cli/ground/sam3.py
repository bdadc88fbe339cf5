"""The ``sam3`` detector: SAM 3 through Hugging Face transformers, from a local checkpoint.

Install the optional extra (``pip install 'stagecraft-cli[sam3]'``) and pass ``--model PATH`` to
a folder holding a SAM 3 checkpoint as transformers saves it (config, weights, processor files).
Weights are never downloaded: loading uses ``local_files_only=True``. Each object's description
is one text prompt; SAM 3 returns every instance matching it, with masks, boxes and scores.

API used (transformers >= 5): ``Sam3Processor`` / ``Sam3Model`` ``.from_pretrained``;
``processor(images=..., return_tensors="pt")``, ``model.get_vision_features(pixel_values=...)``
once per image, then per prompt ``processor(text=..., return_tensors="pt")`` and
``model(vision_embeds=..., **text_inputs)``; ``processor.post_process_instance_segmentation(
outputs, threshold, mask_threshold, target_sizes)`` -> per image ``{"masks", "boxes", "scores"}``
with masks at the original size and boxes ``xyxy`` in its absolute pixels.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from stagecraft_cli.errors import BadInput
from stagecraft_cli.ground.detectors import Candidate, Query

INSTALL_HINT = "install the optional extra: pip install 'stagecraft-cli[sam3]'"


def check_checkpoint(path: str | Path | None) -> Path:
    """The checkpoint folder, or BadInput with one line saying what is wrong."""
    if not path:
        raise BadInput("--detector sam3 needs --model PATH: a local SAM 3 checkpoint folder "
                       "(weights are never downloaded)")
    p = Path(path).expanduser()
    if not p.exists():
        raise BadInput("SAM 3 checkpoint not found (weights are never downloaded; pass a local "
                       "folder with config.json and the weights)", path=p)
    if not p.is_dir() or not (p / "config.json").is_file():
        raise BadInput("not a SAM 3 checkpoint folder (no config.json in it)", path=p)
    if not any(p.glob("*.safetensors")) and not any(p.glob("*.bin")):
        raise BadInput("SAM 3 checkpoint folder has no weights (*.safetensors or *.bin)", path=p)
    return p


def _as_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach()
        if hasattr(x, "float") and str(getattr(x, "dtype", "")).startswith("torch.bfloat"):
            x = x.float()
        x = x.cpu().numpy()
    return np.asarray(x)


def candidates_from_results(query: Query, results: dict, image_shape: tuple[int, int]
                            ) -> list[Candidate]:
    """One image's post-processed SAM 3 results -> candidates for ``query``.

    ``results`` holds ``masks`` (N, H, W) (bool or probabilities), ``boxes`` (N, 4) ``xyxy``
    pixels and ``scores`` (N,), as tensors or arrays. Masks of another size than the image are
    an error (the post-processing was given the wrong target size).
    """
    masks = _as_numpy(results.get("masks", np.zeros((0,) + image_shape)))
    boxes = _as_numpy(results.get("boxes", np.zeros((0, 4)))).reshape(-1, 4)
    scores = _as_numpy(results.get("scores", np.zeros((0,)))).reshape(-1)
    if masks.ndim == 2:
        masks = masks[None]
    n = len(scores)
    if len(boxes) != n or len(masks) != n:
        raise ValueError(f"SAM 3 results disagree: {len(masks)} masks, {len(boxes)} boxes, "
                         f"{n} scores")
    if n and masks.shape[1:] != tuple(image_shape):
        raise ValueError(f"SAM 3 masks are {masks.shape[2]}x{masks.shape[1]}, the image is "
                         f"{image_shape[1]}x{image_shape[0]}")
    h, w = image_shape
    out = []
    for i in range(n):
        m = masks[i] if masks.dtype == bool else masks[i] > 0.5
        x1, y1, x2, y2 = (float(v) for v in boxes[i])
        box = (min(max(x1, 0.0), w), min(max(y1, 0.0), h), min(max(x2, 0.0), w),
               min(max(y2, 0.0), h))
        out.append(Candidate(name=query.name, score=float(scores[i]), box_xyxy=box, mask=m,
                             label=query.prompt, extra={"prompt": query.prompt}))
    return out


class Sam3Detector:
    """SAM 3 (transformers) with a local checkpoint; CPU unless ``device`` says otherwise."""

    name = "sam3"

    def __init__(self, checkpoint: str | Path | None, *, device: str | None = None,
                 threshold: float = 0.3, mask_threshold: float = 0.5):
        self.checkpoint = check_checkpoint(checkpoint)
        self.threshold = threshold
        self.mask_threshold = mask_threshold
        try:
            import torch
            from transformers import Sam3Model, Sam3Processor
        except ImportError as e:
            raise BadInput(f"--detector sam3 needs torch and transformers ({e}); "
                           f"{INSTALL_HINT}") from None
        self._torch = torch
        self.device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        try:
            self.processor = Sam3Processor.from_pretrained(str(self.checkpoint),
                                                           local_files_only=True)
            self.model = Sam3Model.from_pretrained(str(self.checkpoint),
                                                   local_files_only=True).to(self.device)
        except (OSError, ValueError) as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise BadInput(f"cannot load SAM 3 from this checkpoint ({first})",
                           path=self.checkpoint) from None
        self.model.eval()

    def describe(self) -> dict:
        return {"name": self.name, "model": str(self.checkpoint), "device": self.device,
                "threshold": self.threshold, "mask_threshold": self.mask_threshold}

    def detect(self, image: np.ndarray, queries: list[Query]) -> list[Candidate]:
        from PIL import Image

        torch = self._torch
        pil = Image.fromarray(image)
        img_inputs = self.processor(images=pil, return_tensors="pt").to(self.device)
        sizes = img_inputs.get("original_sizes").tolist()
        out: list[Candidate] = []
        with torch.no_grad():
            vision = self.model.get_vision_features(pixel_values=img_inputs.pixel_values)
            for q in queries:
                text_inputs = self.processor(text=q.prompt, return_tensors="pt").to(self.device)
                outputs = self.model(vision_embeds=vision, **text_inputs)
                results = self.processor.post_process_instance_segmentation(
                    outputs, threshold=self.threshold, mask_threshold=self.mask_threshold,
                    target_sizes=sizes)[0]
                out.extend(candidates_from_results(q, results, image.shape[:2]))
        return out
