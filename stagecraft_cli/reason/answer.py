"""Reading a model's analysis: our structured form, or the reference implementation's strings.

Reference form (what existing plans on disk look like)::

    {"policy_execution_analysis": {"object_list": "red_cup, mug",
      "unique_environment_categories": "< red_cup >, < red_cup, mug >",
      "success_rates": "80%, 20%",
      "new_initial_state_image_environment_category": "< red_cup, mug, plush >",
      "deduced_actions": "@remove(mug), @remove(plush)", "rationale": "..."}}

The key may be written with spaces ("policy execution analysis"); names may come bracketed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from stagecraft_cli.models.parsing import (
    ReplyParseError,
    clean_name,
    loads_tolerant,
    normalize_keys,
    split_actions,
    split_categories,
    split_names,
    split_rates,
)

ROOT = "policy_execution_analysis"
FIELDS = ("object_list", "unique_environment_categories", "success_rates",
          "new_initial_state_image_environment_category", "deduced_actions", "rationale")


class AnswerError(ValueError):
    pass


@dataclass
class Category:
    objects: frozenset[str]
    rate: float | None
    episodes: list[str] | None = None


@dataclass
class Analysis:
    object_list: list[str]
    categories: list[Category]
    scene: frozenset[str] | None
    actions: list[str]
    descriptions: dict[str, str] = field(default_factory=dict)
    episodes: dict[str, frozenset[str]] = field(default_factory=dict)
    rationale: str = ""
    form: str = "structured"  # or "reference"


def is_analysis(doc: Any) -> bool:
    d = normalize_keys(doc) if isinstance(doc, dict) else None
    return bool(d) and (ROOT in d or sum(k in d for k in FIELDS) >= 3)


def parse_analysis(doc: Any) -> Analysis:
    """Parse a model answer (dict or text). Raises AnswerError when it is not an analysis."""
    if isinstance(doc, str):
        try:
            doc = loads_tolerant(doc)
        except ReplyParseError as e:
            raise AnswerError(str(e)) from None
    d = normalize_keys(doc)
    if isinstance(d, dict) and ROOT in d:
        d = d[ROOT]
        if isinstance(d, str):
            try:
                d = normalize_keys(loads_tolerant(d))
            except ReplyParseError as e:
                raise AnswerError(f"{ROOT} is not an object ({e})") from None
    if not isinstance(d, dict) or sum(k in d for k in FIELDS) < 3:
        raise AnswerError(f"not a policy execution analysis: expected the key {ROOT!r} or its "
                          f"fields ({', '.join(FIELDS)})")
    raw_cats = d.get("unique_environment_categories")
    structured = isinstance(raw_cats, list) and any(isinstance(c, dict) for c in raw_cats)
    cats: list[Category] = []
    if structured:
        for c in raw_cats:
            if not isinstance(c, dict):
                continue
            rates = split_rates(c.get("success_rate", c.get("rate")))
            eps = c.get("episodes")
            cats.append(Category(frozenset(split_names(c.get("objects"))),
                                 rates[0] if rates else None,
                                 [clean_name(e) for e in eps] if isinstance(eps, list) else None))
    else:
        rates_raw = d.get("success_rates")
        if isinstance(rates_raw, dict):  # {"< a, b >": "80%"}
            for k, v in rates_raw.items():
                r = split_rates(v)
                for objs in split_categories(k) or [[]]:
                    cats.append(Category(frozenset(objs), r[0] if r else None))
        else:
            groups = split_categories(raw_cats)
            rates = split_rates(rates_raw)
            for i, objs in enumerate(groups):
                cats.append(Category(frozenset(objs), rates[i] if i < len(rates) else None))
    scene_raw = d.get("new_initial_state_image_environment_category")
    scene_groups = split_categories(scene_raw)
    scene = frozenset().union(*map(frozenset, scene_groups)) if scene_groups else None
    actions_raw = d.get("deduced_actions")
    actions = split_actions(actions_raw)
    descriptions: dict[str, str] = {}
    if isinstance(actions_raw, list):
        for a in actions_raw:
            if isinstance(a, dict) and a.get("description"):
                n = split_names(a.get("object") or a.get("name"))
                if n:
                    descriptions[n[0]] = str(a["description"])
    episodes: dict[str, frozenset[str]] = {}
    for e in d.get("episodes") or []:
        if isinstance(e, dict) and e.get("id") is not None:
            episodes[clean_name(e["id"])] = frozenset(split_names(e.get("objects")))
    return Analysis(object_list=split_names(d.get("object_list")), categories=cats, scene=scene,
                    actions=actions, descriptions=descriptions, episodes=episodes,
                    rationale=str(d.get("rationale") or ""),
                    form="structured" if structured else "reference")


def answer_schema(naive: bool = False) -> dict[str, Any]:
    """The JSON Schema we ask for (strict-compatible: every property required, no extras)."""
    names = {"type": "array", "items": {"type": "string"}}
    action = {"type": "object", "additionalProperties": False,
              "required": ["action", "object", "description"],
              "properties": {"action": {"type": "string", "enum": ["remove"]},
                             "object": {"type": "string"}, "description": {"type": "string"}}}
    if naive:
        inner = {"type": "object", "additionalProperties": False,
                 "required": ["object_list", "new_initial_state_image_environment_category",
                              "deduced_actions", "rationale"],
                 "properties": {"object_list": names,
                                "new_initial_state_image_environment_category": names,
                                "deduced_actions": {"type": "array", "items": action},
                                "rationale": {"type": "string"}}}
    else:
        episode = {"type": "object", "additionalProperties": False, "required": ["id", "objects"],
                   "properties": {"id": {"type": "string"}, "objects": names}}
        category = {"type": "object", "additionalProperties": False,
                    "required": ["objects", "episodes", "success_rate"],
                    "properties": {"objects": names, "episodes": names,
                                   "success_rate": {"type": "number"}}}
        inner = {"type": "object", "additionalProperties": False,
                 "required": ["object_list", "episodes", "unique_environment_categories",
                              "new_initial_state_image_environment_category", "deduced_actions",
                              "rationale"],
                 "properties": {"object_list": names,
                                "episodes": {"type": "array", "items": episode},
                                "unique_environment_categories": {"type": "array",
                                                                  "items": category},
                                "new_initial_state_image_environment_category": names,
                                "deduced_actions": {"type": "array", "items": action},
                                "rationale": {"type": "string"}}}
    return {"type": "object", "additionalProperties": False, "required": [ROOT],
            "properties": {ROOT: inner}}


def parse_naive(doc: Any) -> Analysis:
    """The naive prompt's answer has no categories; parse what it has."""
    d = normalize_keys(doc if not isinstance(doc, str) else loads_tolerant(doc))
    d = d.get(ROOT, d) if isinstance(d, dict) else d
    if not isinstance(d, dict):
        raise AnswerError("the answer is not an object")
    actions_raw = d.get("deduced_actions")
    a = Analysis(object_list=split_names(d.get("object_list")), categories=[],
                 scene=frozenset().union(*map(frozenset, split_categories(
                     d.get("new_initial_state_image_environment_category")))) or None,
                 actions=split_actions(actions_raw), rationale=str(d.get("rationale") or ""))
    for x in actions_raw if isinstance(actions_raw, list) else []:
        if isinstance(x, dict) and x.get("description"):
            n = split_names(x.get("object"))
            if n:
                a.descriptions[n[0]] = str(x["description"])
    return a
