"""Tolerant reading of model answers: JSON in code fences or prose, keys written with spaces,
names in brackets. Strict where it matters: an answer that cannot be read is an error, never
"remove nothing"."""

from __future__ import annotations

import json
import re
from typing import Any


class ReplyParseError(ValueError):
    pass


_FENCE = re.compile(r"```(?:json|JSON)?\s*\n?(.*?)```", re.S)
_THINK = re.compile(r"<think>.*?</think>", re.S | re.I)
_TRAILING_COMMA = re.compile(r",(\s*[}\]])")


def loads_tolerant(text: str) -> Any:
    """The first JSON object in ``text``: bare, in a code fence, or inside prose."""
    if text is None:
        raise ReplyParseError("empty answer")
    text = _THINK.sub("", text).strip()
    if not text:
        raise ReplyParseError("empty answer")
    candidates = [text] + [m.group(1).strip() for m in _FENCE.finditer(text)]
    candidates += _balanced_objects(text)
    for c in candidates:
        for attempt in (c, _TRAILING_COMMA.sub(r"\1", c)):
            try:
                value = json.loads(attempt)
            except json.JSONDecodeError:
                continue
            if isinstance(value, dict | list):
                return value
    raise ReplyParseError(f"no JSON object found in {len(text)} characters of answer")


def _balanced_objects(text: str) -> list[str]:
    """Every top-level {...} span, respecting strings (largest first)."""
    out = []
    depth = 0
    start = None
    in_str = False
    esc = False
    for i, ch in enumerate(text):
        if in_str:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == '"':
                in_str = False
            continue
        if ch == '"':
            in_str = True
        elif ch == "{":
            if depth == 0:
                start = i
            depth += 1
        elif ch == "}" and depth:
            depth -= 1
            if depth == 0 and start is not None:
                out.append(text[start:i + 1])
    return sorted(out, key=len, reverse=True)


def norm_key(k: str) -> str:
    """'Policy Execution Analysis' / 'policy-execution-analysis' -> 'policy_execution_analysis'."""
    return re.sub(r"[\s\-]+", "_", str(k).strip()).lower()


def normalize_keys(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {norm_key(k): normalize_keys(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [normalize_keys(v) for v in obj]
    return obj


_STRIP = " \t\r\n[]<>()\"'`*.,;:"


def clean_name(name: str) -> str:
    """'[Red Block]' -> 'red_block'. Names are compared in this form."""
    s = str(name).strip(_STRIP)
    s = re.sub(r"[\s\-]+", "_", s)
    return s.lower()


def split_names(value: Any) -> list[str]:
    """'< a, b >' or '[a], [b]' or ['a', 'b'] -> ['a', 'b'] (cleaned, order kept, no repeats)."""
    if value is None:
        return []
    items: list[str] = []
    if isinstance(value, list):
        for v in value:
            items.extend(split_names(v))
    else:
        for piece in re.split(r"[,;\n]", str(value)):
            c = clean_name(piece)
            if c and c not in ("none", "empty", "null", "nothing"):
                items.append(c)
    seen: set[str] = set()
    return [x for x in items if not (x in seen or seen.add(x))]


_CATEGORY = re.compile(r"<([^<>]*)>")


def split_categories(value: Any) -> list[list[str]]:
    """'< a, b >, < c >' (or a list of such strings) -> [['a', 'b'], ['c']]."""
    if value is None:
        return []
    if isinstance(value, list):
        out: list[list[str]] = []
        for v in value:
            if isinstance(v, list):
                out.append(split_names(v))
            elif isinstance(v, dict):
                out.append(split_names(v.get("objects")))
            else:
                out.extend(split_categories(v))
        return out
    text = str(value)
    found = _CATEGORY.findall(text)
    if found:
        return [split_names(f) for f in found]
    return [split_names(text)] if text.strip() else []


_PCT = re.compile(r"(\d+(?:\.\d+)?)\s*(%?)")


def split_rates(value: Any) -> list[float]:
    """'80%, 50%' / ['80%', 0.5] / '4/5' -> [0.8, 0.5, 0.8] as fractions."""
    if value is None:
        return []
    if isinstance(value, int | float):
        v = float(value)
        return [v / 100 if v > 1 else v]
    if isinstance(value, list):
        return [r for v in value for r in split_rates(v)]
    out = []
    for piece in re.split(r"[,;\n]", str(value)):
        frac = re.search(r"(\d+)\s*/\s*(\d+)", piece)
        if frac and int(frac.group(2)):
            out.append(int(frac.group(1)) / int(frac.group(2)))
            continue
        m = _PCT.search(piece)
        if m:
            v = float(m.group(1))
            out.append(v / 100 if m.group(2) or v > 1 else v)
    return out


_ACTION = re.compile(r"@?\s*remove\s*\(\s*([^()]*?)\s*\)", re.I)


def split_actions(value: Any) -> list[str]:
    """'@remove(red_block), @remove([blue cup])' -> ['red_block', 'blue_cup']."""
    if value is None:
        return []
    if isinstance(value, list):
        out = []
        for v in value:
            if isinstance(v, dict):
                out.extend(split_names(v.get("object") or v.get("name")))
            else:
                out.extend(split_actions(v))
        return out
    return [clean_name(m) for m in _ACTION.findall(str(value)) if clean_name(m)]
