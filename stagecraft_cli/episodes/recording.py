"""A format-neutral recorded episode, and the interface every episode writer offers.

``record`` (and tests) build ``EpisodeRecording`` objects and hand them to a writer:
``LeRobotV3Writer`` (``lerobot_write.py``) or ``McapFolderWriter`` (``mcap_episode.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from stagecraft_cli.episodes.model import CameraCalibration, Inventory, Outcome


@dataclass
class EpisodeRecording:
    """One episode in memory. Frames are at ``fps``; all per-frame arrays have ``length`` rows."""

    id: str
    task: str
    fps: float
    images: dict[str, list[np.ndarray]]  # camera -> RGB uint8 (H, W, 3) per frame
    state: np.ndarray  # (T, n) float32
    action: np.ndarray  # (T, m) float32
    state_names: list[str]
    action_names: list[str]
    depth: dict[str, list[np.ndarray]] = field(default_factory=dict)  # camera -> float32 metres
    calibration: dict[str, CameraCalibration] = field(default_factory=dict)
    outcome: Outcome | None = None  # measured outcome (e.g. simulator final state)
    outcome_source: str = "data"
    inventory: Inventory | None = None
    metadata: dict[str, Any] = field(default_factory=dict)  # seed, preset, policy...

    @property
    def length(self) -> int:
        return int(self.state.shape[0])

    @property
    def cameras(self) -> list[str]:
        return list(self.images)


class EpisodeWriter(Protocol):
    def add(self, rec: EpisodeRecording) -> None: ...

    def close(self) -> None: ...
