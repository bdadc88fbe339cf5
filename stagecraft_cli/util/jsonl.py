"""JSON-lines files: one object per line, blank lines ignored."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from stagecraft_cli.errors import BadInput


def read_jsonl(path: Path, *, missing: str = "no such file") -> list[tuple[int, dict[str, Any]]]:
    """(line number, object) per line; a bad line is a one-line error naming the file and line."""
    if not path.is_file():
        raise BadInput(missing, path=path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise BadInput(f"unreadable ({e})", path=path) from None
    rows = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            raise BadInput(f"line {n} is not valid JSON ({e.msg})", path=path) from None
        if not isinstance(row, dict):
            raise BadInput(f"line {n} is not a JSON object", path=path)
        rows.append((n, row))
    return rows
