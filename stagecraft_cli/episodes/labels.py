"""Label storage that travels with the episodes.

LeRobot datasets (v2.1 and v3.0) keep labels in ``meta/stagecraft_labels.json`` inside the
dataset folder: lerobot reads only the files it knows, so the dataset still loads. MCAP episode
files keep them inside the file as a Metadata record (see ``mcap_amend.py``).

The sidecar JSON::

    {"schema": {"name": "stagecraft.labels", "version": 1},
     "episodes": {"<episode id>": {"label": {...} | null, "inventory": {...} | null}}}
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import ValidationError

from stagecraft_cli.episodes.model import LabelRecord
from stagecraft_cli.errors import BadInput
from stagecraft_cli.util.atomic import write_json

LABELS_SCHEMA = {"name": "stagecraft.labels", "version": 1}
SIDECAR_NAME = "stagecraft_labels.json"


class JsonLabelStore:
    """Labels of many episodes in one JSON file, written atomically."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def read(self) -> dict[str, LabelRecord]:
        if not self.path.exists():
            return {}
        try:
            doc = json.loads(self.path.read_text())
            if doc.get("schema", {}).get("name") != LABELS_SCHEMA["name"]:
                raise ValueError("not a stagecraft.labels file")
            return {str(k): LabelRecord.model_validate(v) for k, v in doc["episodes"].items()}
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, ValueError, AttributeError,
                ValidationError) as e:
            msg = str(e).splitlines()[0]
            raise BadInput(f"label file is unreadable ({msg})", path=self.path) from None

    def write(self, records: dict[str, LabelRecord]) -> None:
        """Merge ``records`` into the file (other episodes' labels are kept)."""
        merged = self.read()
        merged.update(records)
        write_json(self.path, {
            "schema": LABELS_SCHEMA,
            "episodes": {k: merged[k].model_dump(mode="json", exclude_none=True)
                         for k in sorted(merged, key=_natural)},
        })


def _natural(key: str) -> tuple:
    return (0, int(key), "") if key.isdigit() else (1, 0, key)
