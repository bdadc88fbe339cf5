"""Prompt templates live in ``prompts/*.md`` at the top of the project, never as strings in code.

``STAGECRAFT_PROMPTS`` names another folder (a user's edited copies). Placeholders are written
``{{name}}`` and filled by ``render``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from stagecraft_cli.errors import BadInput
from stagecraft_cli.util.digest import bytes_digest

PACKAGED = Path(__file__).resolve().parents[2] / "prompts"


@dataclass(frozen=True)
class Prompt:
    name: str
    text: str
    path: Path

    @property
    def digest(self) -> str:
        return bytes_digest(self.text.encode("utf-8"))

    def render(self, **values: str) -> str:
        out = self.text
        for k, v in values.items():
            out = out.replace("{{" + k + "}}", v)
        return out


def prompt_dir() -> Path:
    return Path(os.environ.get("STAGECRAFT_PROMPTS") or PACKAGED)


def load_prompt(name: str) -> Prompt:
    path = prompt_dir() / f"{name}.md"
    if not path.is_file():
        raise BadInput(f"prompt template {name!r} not found (looked for {path})")
    return Prompt(name=name, text=path.read_text(encoding="utf-8"), path=path)
