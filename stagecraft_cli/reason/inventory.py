"""Object inventories from a vision-language model, one image per query, cached by image digest.

``infer_inventories`` is what ``label --inventory MODEL`` and ``reason --model`` call: each
episode's first frame (its cameras side by side, aspect kept) goes to the model once; the answer
is cached under ``cache_dir`` keyed by (image pixels, model spec, prompt), so an unchanged episode
is never sent twice. The names found so far are passed in each query so one object keeps one name.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stagecraft_cli.episodes.model import Episode, Inventory, InventoryObject
from stagecraft_cli.models import ModelRequest, Provider, TextPart, make_provider
from stagecraft_cli.models.parsing import clean_name, normalize_keys
from stagecraft_cli.reason.images import encode, fit, side_by_side
from stagecraft_cli.reason.prompts import Prompt, load_prompt
from stagecraft_cli.util.atomic import write_json
from stagecraft_cli.util.digest import array_digest

SCHEMA = {
    "type": "object", "additionalProperties": False, "required": ["objects"],
    "properties": {"objects": {"type": "array", "items": {
        "type": "object", "additionalProperties": False, "required": ["name", "description"],
        "properties": {"name": {"type": "string"}, "description": {"type": "string"}}}}},
}


@dataclass
class InventoryStats:
    queries: int = 0
    cache_hits: int = 0
    images_sent: int = 0
    bytes_sent: int = 0


def view_text(cameras: Sequence[str]) -> str:
    if len(cameras) <= 1:
        return f"It is the {cameras[0]} camera view." if cameras else ""
    return ("It shows the " + ", ".join(cameras) + " camera views side by side, left to right, "
            "of one scene.")


def views_phrase(cameras: Sequence[str]) -> str:
    """'front and wrist camera views side by side, left to right'."""
    if len(cameras) <= 1:
        return f"{cameras[0] if cameras else 'one'} camera view"
    return " and ".join([", ".join(cameras[:-1]), cameras[-1]]) + \
        " camera views side by side, left to right"


def vocabulary_text(vocabulary: Iterable[str]) -> str:
    names = sorted(set(vocabulary))
    if not names:
        return ""
    return ("Names already in use (reuse one when it is the same object; make a new name only "
            "for an object not among them): " + ", ".join(names) + ".")


def first_frame_image(ep: Episode, cameras: Sequence[str] | None = None) -> np.ndarray:
    cams = [c for c in (cameras or ep.cameras) if c in ep.cameras] or ep.cameras[:1]
    return side_by_side([ep.first_frame(c) for c in cams])


def _resolve(model: Provider | str) -> Provider:
    return make_provider(model) if isinstance(model, str) else model


def ask_objects(image: np.ndarray, model: Provider, cache_dir: str | Path | None, *,
                cameras: Sequence[str] = (), vocabulary: Iterable[str] = (),
                prompt: Prompt | None = None, stats: InventoryStats | None = None,
                max_side: int | None = None) -> list[InventoryObject]:
    """The objects one image shows, from the cache or the model."""
    prompt = prompt or load_prompt("reason_inventory")
    stats = stats if stats is not None else InventoryStats()
    stats.queries += 1
    img = fit(image, max_side or model.limits.max_side)
    key = hashlib.sha256("|".join([array_digest(img), model.spec, prompt.digest]).encode())
    path = Path(cache_dir) / f"{key.hexdigest()}.json" if cache_dir else None
    if path is not None and path.is_file():
        try:
            answer = json.loads(path.read_text())["answer"]
            stats.cache_hits += 1
            return _objects(answer)
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            pass  # a damaged cache entry is asked again
    part = encode(img)
    text = prompt.render(views=view_text(cameras), vocabulary=vocabulary_text(vocabulary))
    reply = model.complete(ModelRequest(parts=[part, TextPart(text)], schema=SCHEMA,
                                        schema_name="inventory", max_output_tokens=4096))
    stats.images_sent += reply.usage.images_sent
    stats.bytes_sent += reply.usage.bytes_sent
    objects = _objects(reply.data)
    if path is not None:
        write_json(path, {"model": model.spec, "prompt_digest": prompt.digest,
                          "image_digest": array_digest(img),
                          "answer": {"objects": [o.model_dump(exclude_none=True)
                                                 for o in objects]}})
    return objects


def _objects(answer: object) -> list[InventoryObject]:
    data = normalize_keys(answer)
    items = data.get("objects") if isinstance(data, dict) else data
    if not isinstance(items, list):
        raise ValueError("the inventory answer has no list of objects")
    out: dict[str, InventoryObject] = {}
    for it in items:
        name = clean_name(it.get("name", "") if isinstance(it, dict) else it)
        if name and name not in out:
            desc = it.get("description") if isinstance(it, dict) else None
            out[name] = InventoryObject(name=name, description=(desc or None))
    return list(out.values())


def infer_inventories(episodes: Sequence[Episode], model: Provider | str,
                      cache_dir: str | Path | None, cameras: Sequence[str] | None = None, *,
                      vocabulary: Iterable[str] = (), stats: InventoryStats | None = None,
                      on_progress: Callable[[str], None] | None = None,
                      ) -> dict[str, Inventory]:
    """Ask ``model`` for the objects in each episode's first frame.

    Returns {episode id: Inventory} with ``source="model:<spec>"``, descriptions included.
    Episodes are processed in the given order; the vocabulary grows as names are found.
    """
    provider = _resolve(model)
    prompt = load_prompt("reason_inventory")
    vocab = set(vocabulary)
    out: dict[str, Inventory] = {}
    for ep in episodes:
        cams = [c for c in (cameras or ep.cameras) if c in ep.cameras] or ep.cameras[:1]
        image = side_by_side([ep.first_frame(c) for c in cams])
        objects = ask_objects(image, provider, cache_dir, cameras=cams, vocabulary=vocab,
                              prompt=prompt, stats=stats)
        vocab.update(o.name for o in objects)
        out[ep.id] = Inventory(objects=objects, source=f"model:{provider.spec}")
        if on_progress:
            on_progress(ep.id)
    return out
