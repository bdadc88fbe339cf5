"""What ``ground`` needs from a plan: the objects to remove (name + description) and the scene
the plan was made for (its digest).

Read from ``plan.json`` (schema ``stagecraft.plan``), through the reason stage's pydantic model
when it is importable, else from the JSON directly; the reference implementation's output
(``policy_execution_analysis`` with ``@remove(name)`` actions) is accepted too, without a scene
digest (then the scene cannot be checked, which ``targets.json`` says).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stagecraft_cli.errors import BadInput
from stagecraft_cli.ground.detectors import Query

_REMOVE = re.compile(r"@?remove\s*\(\s*([^)]+?)\s*\)", re.I)
LIST_KEYS = ("remove", "removals", "objects_to_remove", "to_remove", "targets", "actions")
NAME_KEYS = ("name", "object", "inventory_name")
DESC_KEYS = ("description", "visual_description", "prompt", "detector_prompt")


@dataclass
class PlanInfo:
    queries: list[Query]
    scene_digests: list[str]  # digests the plan records for its scene (any may match)
    scene_path: str | None
    schema: str


def _first(d: dict, keys: tuple[str, ...]) -> Any:
    for k in keys:
        if d.get(k) not in (None, ""):
            return d[k]
    return None


def _digests(obj: Any) -> list[str]:
    """Every ``digest``-like string under a scene record."""
    out: list[str] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            if isinstance(v, str) and "digest" in k.lower() and v:
                out.append(v)
            elif isinstance(v, dict | list):
                out += _digests(v)
    elif isinstance(obj, list):
        for v in obj:
            out += _digests(v)
    return out


SCENE_ROLES = ("scene-image", "scene-snapshot", "scene")


def _scene_records(d: dict) -> list[dict]:
    """The plan's records of its scene: ``inputs`` entries with a scene image/snapshot role
    (the reason stage's layout), or a ``scene`` object carrying a digest."""
    out: list[dict] = []
    inputs = d.get("inputs")
    if isinstance(inputs, list):
        out += [it for it in inputs if isinstance(it, dict)
                and str(it.get("role", "")).lower() in SCENE_ROLES]
    for container in (d, inputs if isinstance(inputs, dict) else {}):
        for key in ("scene", "new_scene", "scene_image"):
            rec = container.get(key)
            if isinstance(rec, dict) and _digests(rec):
                out.append(rec)
    return out


def _queries_from_items(items: list) -> list[Query]:
    out: list[Query] = []
    seen: set[str] = set()
    for it in items:
        if isinstance(it, str):
            m = _REMOVE.search(it)
            name, desc = (m.group(1) if m else it).strip().strip("'\""), None
        elif isinstance(it, dict):
            action = str(it.get("action", it.get("primitive", "remove"))).lower()
            if "remove" not in action:
                continue
            name, desc = _first(it, NAME_KEYS), _first(it, DESC_KEYS)
            if isinstance(name, dict):  # {"object": {"name": ..., "description": ...}}
                name, desc = _first(name, NAME_KEYS), desc or _first(name, DESC_KEYS)
        else:
            continue
        if not name:
            raise BadInput(f"plan lists an object to remove without a name ({it!r})")
        name = str(name).strip()
        if name in seen:
            continue
        seen.add(name)
        out.append(Query(name=name, description=str(desc).strip() if desc else None))
    return out


def plan_info(d: dict) -> PlanInfo:
    """Read the parts ``ground`` needs from a plan's JSON. Raises BadInput if there are none."""
    if not isinstance(d, dict):
        raise BadInput("plan is not a JSON object")
    schema = d.get("schema")
    schema_name = schema.get("name") if isinstance(schema, dict) else schema
    legacy = d.get("policy_execution_analysis", d.get("policy execution analysis"))
    if isinstance(legacy, dict):
        actions = legacy.get("deduced_actions", legacy.get("deduced actions", []))
        if isinstance(actions, str):
            actions = _REMOVE.findall(actions)
        return PlanInfo(_queries_from_items(list(actions)), [], None, "reference")
    if schema_name not in (None, "stagecraft.plan"):
        raise BadInput(f"not a plan (schema {schema_name!r}, expected stagecraft.plan)")
    items = None
    for holder in (d, d.get("decision") or {}, d.get("plan") or {}):
        if isinstance(holder, dict):
            items = _first(holder, LIST_KEYS)
            if items is not None:
                break
    if items is None:
        raise BadInput("plan has no list of objects to remove (expected 'remove')")
    if not isinstance(items, list):
        raise BadInput("plan's list of objects to remove is not a list")
    scenes = _scene_records(d)
    paths = [str(r["path"]) for r in scenes if r.get("path")]
    return PlanInfo(_queries_from_items(items), _digests(scenes), paths[0] if paths else None,
                    str(schema_name or "stagecraft.plan"))


def read_plan(path: str | Path) -> tuple[PlanInfo, bytes]:
    """(plan info, the raw bytes) of ``path`` (``-`` reads stdin)."""
    import sys

    if str(path) == "-":
        raw = sys.stdin.buffer.read()
    else:
        p = Path(path)
        if not p.is_file():
            raise BadInput("plan not found", path=p)
        raw = p.read_bytes()
    try:
        data = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BadInput(f"plan is not JSON ({e})", path=path) from None
    _validate_with_reason_model(data, path)
    return plan_info(data), raw


def _validate_with_reason_model(data: Any, path: str | Path) -> None:
    """Validate with the reason stage's pydantic plan model, when it exists and fits."""
    if not isinstance(data, dict) or not isinstance(data.get("schema"), dict):
        return
    try:
        from stagecraft_cli.reason import plan as plan_module  # type: ignore[attr-defined]
    except ImportError:
        return
    model = getattr(plan_module, "Plan", None)
    if model is None or not hasattr(model, "model_validate"):
        return
    try:
        model.model_validate(data)
    except ValueError as e:
        raise BadInput(f"plan is invalid ({str(e).splitlines()[0]})", path=path) from None
