"""Episode readers and writers; ``open_episodes`` detects the format from a path.

Every reader returns an object with the ``EpisodeSet`` shape (see ``model.py``):
``path``, ``format``, ``episodes()``, ``first_frames()``, ``label_store()``, and ``skipped``:
the ``EpisodeError`` of each bad episode that was reported and left out (with ``strict=True``
the first bad episode raises instead).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from stagecraft_cli.errors import BadInput

if TYPE_CHECKING:
    from stagecraft_cli.episodes.model import (
        CameraCalibration,
        Episode,
        EpisodeSet,
        Inventory,
        InventoryObject,
        Label,
        LabelRecord,
        Outcome,
        Pose,
        SourceRef,
    )

__all__ = [
    "CameraCalibration", "Episode", "EpisodeSet", "Inventory", "InventoryObject", "Label",
    "LabelRecord", "Outcome", "Pose", "SourceRef", "detect_format", "open_episodes",
]
_MODEL_NAMES = set(__all__) - {"detect_format", "open_episodes"}


def __getattr__(name: str) -> Any:
    # The model (and pydantic) loads only when asked for: reading first frames does not need it.
    if name in _MODEL_NAMES:
        from stagecraft_cli.episodes import model

        return getattr(model, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


MCAP_MAGIC = b"\x89MCAP0\r\n"


def detect_format(path: str | Path) -> str:
    """'lerobot-v3', 'lerobot-v2.1', 'mcap' (a file or a folder of .mcap files, ours or ROS 2)."""
    p = Path(path)
    if not p.exists():
        raise BadInput("no such file or folder", path=p)
    if p.is_dir():
        info = p / "meta" / "info.json"
        if info.is_file():
            try:
                version = str(json.loads(info.read_text()).get("codebase_version", ""))
            except (json.JSONDecodeError, UnicodeDecodeError, OSError) as e:
                raise BadInput(f"meta/info.json is not valid JSON ({e})", path=p) from None
            if version.startswith("v3"):
                return "lerobot-v3"
            if version.startswith("v2"):
                return "lerobot-v2.1"
            raise BadInput(f"LeRobot codebase_version {version!r} is not supported "
                           "(v2.1 and v3.0 are)", path=p)
        if any(p.rglob("*.mcap")):
            return "mcap"
        if not any(p.iterdir()):
            raise BadInput("empty folder: no episodes", path=p)
        raise BadInput("unknown format: no LeRobot meta/info.json and no .mcap files", path=p)
    with open(p, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head == MCAP_MAGIC:
        return "mcap"
    raise BadInput("unknown format: not an MCAP file or a LeRobot dataset folder", path=p)


def open_episodes(path: str | Path, *, strict: bool = False,
                  camera_topics: list[str] | None = None, recover: bool = False) -> EpisodeSet:
    """Open whatever episodes live at ``path``.

    ``recover``: read MCAP files that were cut short or left unfinished by a crash, keeping
    every complete chunk (with a warning saying how much); by default they are bad episodes.
    """
    fmt = detect_format(path)
    if fmt == "lerobot-v3":
        from stagecraft_cli.episodes.lerobot_v3 import LeRobotV3Dataset
        return LeRobotV3Dataset(Path(path), strict=strict)
    if fmt == "lerobot-v2.1":
        from stagecraft_cli.episodes.lerobot_v21 import LeRobotV21Dataset
        return LeRobotV21Dataset(Path(path), strict=strict)
    from stagecraft_cli.episodes.mcap_folder import McapEpisodes
    return McapEpisodes(Path(path), strict=strict, camera_topics=camera_topics, recover=recover)
