"""Choosing one candidate per name: score threshold, agreement with the description, ambiguity.

- Candidates below ``min_score`` are discarded (and counted): an object with none left is
  ``not_found``, never guessed.
- Candidates that overlap strongly (box IoU >= ``same_iou``) are one object seen twice: the best
  of them stands for the group.
- Each remaining candidate is ranked by ``score * (0.5 + 0.5 * agreement)``, where agreement
  (0..1) compares the colour words of the description with the candidate's pixels (1 when the
  description names no colour we know, so only the score counts).
- If the runner-up's rank is at least ``ambiguity_ratio`` of the best's, the object is
  ``ambiguous``: the best is still reported, with the alternatives, and nothing is hidden.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from stagecraft_cli.ground.detectors import Candidate, Query
from stagecraft_cli.ground.masks import box_pixels

# hue ranges in degrees (0..360); saturation/value rules for the achromatic ones
COLOUR_HUES: dict[str, tuple[tuple[float, float], ...]] = {
    "red": ((345, 360), (0, 12)),
    "orange": ((12, 40),),
    "yellow": ((40, 70),),
    "green": ((70, 170),),
    "cyan": ((170, 200),),
    "blue": ((200, 255),),
    "purple": ((255, 300),),
    "violet": ((255, 300),),
    "pink": ((300, 345),),
    "magenta": ((290, 330),),
}
ACHROMATIC = ("white", "black", "gray", "grey", "silver")
COLOUR_WORDS = tuple(COLOUR_HUES) + ACHROMATIC + ("brown",)


def colour_words(text: str | None) -> list[str]:
    if not text:
        return []
    words = re.findall(r"[a-z]+", text.lower())
    return [w for w in words if w in COLOUR_WORDS]


def _hsv(pixels_rgb: np.ndarray) -> np.ndarray:
    import cv2

    px = pixels_rgb.reshape(-1, 1, 3).astype(np.uint8)
    hsv = cv2.cvtColor(px, cv2.COLOR_RGB2HSV_FULL).reshape(-1, 3).astype(float)
    hsv[:, 0] *= 360.0 / 256.0
    hsv[:, 1:] /= 255.0
    return hsv


def _matches(colour: str, hsv: np.ndarray) -> np.ndarray:
    h, s, v = hsv[:, 0], hsv[:, 1], hsv[:, 2]
    chromatic = (s > 0.25) & (v > 0.2)
    if colour in COLOUR_HUES:
        hit = np.zeros(len(h), dtype=bool)
        for lo, hi in COLOUR_HUES[colour]:
            hit |= (h >= lo) & (h < hi)
        return hit & chromatic
    if colour == "brown":
        return (h >= 10) & (h < 45) & (s > 0.3) & (v > 0.1) & (v < 0.65)
    if colour == "white":
        return (s < 0.2) & (v > 0.75)
    if colour == "black":
        return v < 0.2
    return (s < 0.2) & (v >= 0.2) & (v <= 0.8)  # gray, grey, silver


def colour_agreement(image: np.ndarray, cand: Candidate, description: str | None) -> float | None:
    """Fraction of the candidate's pixels matching any colour word of the description (0..1);
    None when the description names no colour."""
    words = colour_words(description)
    if not words:
        return None
    region = cand.mask if cand.mask is not None else box_pixels(cand.box_xyxy, image.shape[:2])
    px = image[region]
    if len(px) == 0:
        return 0.0
    if len(px) > 4000:
        px = px[np.linspace(0, len(px) - 1, 4000).astype(int)]
    hsv = _hsv(px)
    hit = np.zeros(len(hsv), dtype=bool)
    for w in words:
        hit |= _matches(w, hsv)
    # a coloured object rarely covers its whole box; half the pixels matching is full agreement
    return float(min(1.0, hit.mean() * 2.0))


def box_iou(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return 0.0 if union <= 0 else inter / union


@dataclass
class Ranked:
    candidate: Candidate
    agreement: float | None
    rank: float


@dataclass
class Choice:
    """The outcome for one query."""

    query: Query
    status: str  # found | not_found | ambiguous
    best: Ranked | None
    alternatives: list[Ranked] = field(default_factory=list)
    below_threshold: int = 0
    reason: str | None = None


def choose(image: np.ndarray, query: Query, candidates: list[Candidate], *, min_score: float,
           ambiguity_ratio: float = 0.8, same_iou: float = 0.5) -> Choice:
    mine = [c for c in candidates if c.name == query.name]
    kept = [c for c in mine if c.score >= min_score]
    below = len(mine) - len(kept)
    if not kept:
        why = ("the detector did not find it" if not mine else
               f"{below} candidate(s), all below --min-score {min_score:g} "
               f"(best {max(c.score for c in mine):.2f})")
        return Choice(query, "not_found", None, below_threshold=below, reason=why)
    ranked = []
    for c in kept:
        agr = colour_agreement(image, c, query.description)
        rank = c.score * (1.0 if agr is None else 0.5 + 0.5 * agr)
        ranked.append(Ranked(c, agr, rank))
    ranked.sort(key=lambda r: (-r.rank, -r.candidate.score, r.candidate.box_xyxy))
    groups: list[Ranked] = []  # one representative per distinct object
    for r in ranked:
        if all(box_iou(r.candidate.box_xyxy, g.candidate.box_xyxy) < same_iou for g in groups):
            groups.append(r)
    best, rest = groups[0], groups[1:]
    if rest and rest[0].rank >= ambiguity_ratio * best.rank:
        return Choice(query, "ambiguous", best, rest, below,
                      reason=f"{len(groups)} distinct candidates; the runner-up ranks "
                      f"{rest[0].rank:.2f} against {best.rank:.2f}")
    return Choice(query, "found", best, rest, below)
