"""Detectors behind one interface: ``detect(image, queries) -> list[Candidate]``.

A detector returns every candidate it has for every queried name (several per name are fine,
none means "not seen"); choosing among them is ``select.py``'s job. Boxes are ``xyxy`` in pixels
of the image passed in, edge coordinates (the image spans ``[0, W] x [0, H]``); masks are boolean
``(H, W)`` arrays of that image, or None when the detector only gives boxes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from stagecraft_cli.errors import BadInput
from stagecraft_cli.ground.masks import mask_box

DETECTORS = ("sim", "vlm", "sam3")


@dataclass(frozen=True)
class Query:
    """An object to find: its inventory name and a short visual description (detector prompt)."""

    name: str
    description: str | None = None

    @property
    def prompt(self) -> str:
        """What a text-prompted detector is asked for: the description, else the name in words."""
        return (self.description or self.name.replace("_", " ")).strip()


@dataclass
class Candidate:
    """One detection of a queried name."""

    name: str
    score: float
    box_xyxy: tuple[float, float, float, float]
    mask: np.ndarray | None = None
    label: str | None = None  # what the detector called it, when it says
    extra: dict = field(default_factory=dict)


class Detector(Protocol):
    name: str

    def detect(self, image: np.ndarray, queries: list[Query]) -> list[Candidate]: ...

    def describe(self) -> dict: ...


class SimDetector:
    """The simulator's rendered segmentation, mapped to object names: exact masks, score 1.

    ``segmentation`` is the id image; ``id_to_name`` maps each id (as a string, as in the snapshot)
    to an object name. Several ids may map to one name (an object made of several geoms): their
    pixels are joined. A queried name with no visible pixel gives no candidate.
    """

    name = "sim"

    def __init__(self, segmentation: np.ndarray, id_to_name: dict[str, str]):
        if segmentation.ndim != 2:
            raise BadInput("segmentation image must be single-channel")
        self.segmentation = segmentation
        self.id_to_name = id_to_name

    def describe(self) -> dict:
        return {"name": self.name}

    def detect(self, image: np.ndarray, queries: list[Query]) -> list[Candidate]:
        if image.shape[:2] != self.segmentation.shape:
            raise BadInput(f"segmentation is {self.segmentation.shape[1]}x"
                           f"{self.segmentation.shape[0]} but the image is "
                           f"{image.shape[1]}x{image.shape[0]}")
        ids_by_name: dict[str, list[int]] = {}
        for sid, nm in self.id_to_name.items():
            try:
                ids_by_name.setdefault(nm, []).append(int(sid))
            except ValueError:
                raise BadInput(f"segmentation id {sid!r} is not an integer") from None
        out: list[Candidate] = []
        for q in queries:
            ids = ids_by_name.get(q.name)
            if not ids:
                continue
            mask = np.isin(self.segmentation, np.asarray(ids))
            box = mask_box(mask)
            if box is None:
                continue
            out.append(Candidate(name=q.name, score=1.0, box_xyxy=box, mask=mask, label=q.name,
                                 extra={"segmentation_ids": sorted(ids)}))
        return out
