"""Setting outcomes and inventories: from flags, a CSV/JSONL file, the data itself, or a person.

All paths end in ``apply_updates``: it checks every update first (unknown episode ids, existing
labels that differ) and only then writes, so a refusal writes nothing.
"""

from __future__ import annotations

import csv
import getpass
import os
from dataclasses import dataclass
from pathlib import Path

from stagecraft_cli.episodes.model import (
    Episode,
    Inventory,
    Label,
    LabelRecord,
    Outcome,
)
from stagecraft_cli.errors import BadInput
from stagecraft_cli.util.jsonl import read_jsonl

_TRUE = {"success", "succeeded", "true", "1", "yes", "y", "s", "pass", "ok"}
_FALSE = {"failure", "failed", "fail", "false", "0", "no", "n", "f"}
_UNKNOWN = {"unknown", "", "?", "none", "null", "skip"}


def parse_outcome(value: object, *, where: str) -> Outcome | None:
    """'success'/'failure'/true/false/1/0/yes/no -> Outcome; '' or 'unknown' -> None."""
    if value is None:
        return None
    if isinstance(value, bool):
        return Outcome.success if value else Outcome.failure
    text = str(value).strip().lower()
    if text in _TRUE:
        return Outcome.success
    if text in _FALSE:
        return Outcome.failure
    if text in _UNKNOWN:
        return None
    raise BadInput(f"outcome {value!r} is not success/failure (or true/false, 1/0, yes/no)",
                   path=where)


def human_source(by: str | None) -> str:
    if by:
        return f"human:{by}"
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = os.environ.get("USER", "unknown")
    return f"human:{user}"


@dataclass
class Update:
    """One episode's new outcome and/or object list (None = leave as is)."""

    episode: str
    outcome: Outcome | None = None
    objects: list[str] | None = None
    descriptions: dict[str, str] | None = None


def read_import(path: Path) -> list[Update]:
    """Read a CSV (columns episode, outcome|success, objects) or JSONL file of labels."""
    rows: list[tuple[int, dict]] = []
    if path.suffix.lower() in (".jsonl", ".ndjson", ".json"):
        rows = read_jsonl(path)
    else:
        if not path.is_file():
            raise BadInput("no such file", path=path)
        try:
            text = path.read_text(encoding="utf-8-sig")
        except (OSError, UnicodeDecodeError) as e:
            raise BadInput(f"cannot read ({e})", path=path) from None
        reader = csv.DictReader(text.splitlines())
        if not reader.fieldnames:
            raise BadInput("empty CSV: expected a header row with episode,outcome,objects",
                           path=path)
        rows = [(n, {k.strip().lower(): v for k, v in row.items() if k})
                for n, row in enumerate(reader, 2)]
    updates = []
    for n, row in rows:
        where = f"{path}:{n}"
        ep = next((row[k] for k in ("episode", "episode_id", "episode_index", "id") if k in row),
                  None)
        if ep is None or str(ep).strip() == "":
            raise BadInput("no episode column (episode, episode_id, episode_index or id)",
                           path=where)
        raw_outcome = next((row[k] for k in ("outcome", "success", "label") if k in row), None)
        outcome = parse_outcome(raw_outcome, where=where)
        objects = row.get("objects")
        if isinstance(objects, str):
            from stagecraft_cli.commands.common import split_names

            objects = split_names(objects)
        elif objects is not None and not (isinstance(objects, list)
                                          and all(isinstance(o, str) for o in objects)):
            raise BadInput("objects must be a list of names or a comma-separated string",
                           path=where)
        descriptions = row.get("descriptions")
        if descriptions is not None and not isinstance(descriptions, dict):
            raise BadInput("descriptions must be an object mapping name to text", path=where)
        if outcome is None and not objects:
            continue
        updates.append(Update(str(ep).strip(), outcome, objects or None, descriptions))
    if not updates:
        raise BadInput("no labels in the file", path=path)
    return updates


def from_data(episodes: list[Episode]) -> list[Update]:
    """Take over outcomes already recorded in the data (next.success, MCAP metadata...)."""
    return [Update(e.id, e.recorded_outcome) for e in episodes
            if e.recorded_outcome in (Outcome.success, Outcome.failure)]


def data_source(eset, episodes: list[Episode]) -> str:
    """The label source for outcomes taken from the data: 'data:<where it was recorded>'."""
    default = "next.success" if eset.format.startswith("lerobot") else "episode-metadata"
    wheres = {e.metadata.get("outcome_source") or default for e in episodes
              if e.recorded_outcome in (Outcome.success, Outcome.failure)}
    return "data:" + ",".join(sorted(wheres))


def _inventory(objects: list[str], descriptions: dict[str, str] | None, old: Inventory | None,
               source: str) -> Inventory:
    """A new inventory; poses and descriptions of objects that stay are kept."""
    inv = Inventory.from_names(objects, source=source)
    prev = {o.name: o for o in (old.objects if old else [])}
    for o in inv.objects:
        if o.name in prev:
            o.pose = prev[o.name].pose
            o.description = prev[o.name].description
        if descriptions and o.name in descriptions:
            o.description = descriptions[o.name]
    return inv


def apply_updates(eset, episodes: list[Episode], updates: list[Update], *, source: str,
                  force: bool, where: str | Path | None = None) -> dict[str, int]:
    """Check every update, then write them through the set's label store.

    Returns counts: ``labelled``, ``inventories``, ``unchanged``. An existing different label
    or inventory is refused (BadInput, nothing written) unless ``force``.
    """
    by_id = {e.id: e for e in episodes}
    unknown = [u.episode for u in updates if u.episode not in by_id]
    if unknown:
        shown = ", ".join(unknown[:5]) + (" ..." if len(unknown) > 5 else "")
        known = ", ".join(list(by_id)[:5]) + (" ..." if len(by_id) > 5 else "")
        raise BadInput(f"no such episode(s): {shown} (episodes here: {known})",
                       path=where or eset.path)
    seen: set[str] = set()
    for u in updates:
        if u.episode in seen:
            raise BadInput(f"episode {u.episode} is given more than once", path=where or eset.path)
        seen.add(u.episode)
    records: dict[str, LabelRecord] = {}
    counts = {"labelled": 0, "inventories": 0, "unchanged": 0}
    conflicts: list[str] = []
    for u in updates:
        e = by_id[u.episode]
        rec = LabelRecord(label=e.label, inventory=e.inventory)
        changed = False
        if u.outcome is not None and (e.label is None or e.label.outcome != u.outcome):
            if e.label is not None and e.label.outcome != Outcome.unknown and not force:
                conflicts.append(f"episode {e.id} is already labelled {e.label.outcome.value} "
                                 f"by {e.label.source} at {e.label.set_at.isoformat()}")
            rec.label = Label(outcome=u.outcome, source=source)
            counts["labelled"] += 1
            changed = True
        if u.objects is not None and (e.inventory is None or set(u.objects) != e.inventory.names):
            if e.inventory is not None and not force:
                conflicts.append(f"episode {e.id} already has objects "
                                 f"{','.join(sorted(e.inventory.names))} from {e.inventory.source}")
            rec.inventory = _inventory(u.objects, u.descriptions, e.inventory, source)
            counts["inventories"] += 1
            changed = True
        if changed:
            records[e.id] = rec
        else:
            counts["unchanged"] += 1
    if conflicts:
        more = f" (and {len(conflicts) - 1} more)" if len(conflicts) > 1 else ""
        raise BadInput(f"{conflicts[0]}{more}; pass --force to overwrite", path=eset.path)
    if records:
        eset.label_store().write(records)
    return counts


def review_frames(eset, e: Episode, review_dir: Path) -> list[Path]:
    """Write the first and last frame of each camera for a person to look at; return the paths."""
    from stagecraft_cli.inspect_report import _png
    from stagecraft_cli.util.atomic import write_bytes

    paths = []
    for cam in e.cameras:
        for which, frame in (("first", e.first_frame(cam)), ("last", e.last_frame(cam))):
            p = review_dir / f"{e.id}_{cam}_{which}.png"
            write_bytes(p, _png(frame))
            paths.append(p)
    return paths


def interactive(eset, episodes: list[Episode], *, source: str, force: bool, review_dir: Path,
                ask, say) -> dict[str, int]:
    """Ask a person y/n/skip per unlabelled episode; each answer is saved at once (resumable).

    ``ask(prompt) -> str`` reads one answer; ``say(text)`` shows text. 'q' stops.
    """
    counts = {"labelled": 0, "skipped": 0, "already": 0}
    todo = [e for e in episodes if force or e.label is None or e.label.outcome == Outcome.unknown]
    counts["already"] = len(episodes) - len(todo)
    if counts["already"]:
        say(f"{counts['already']} episode(s) already labelled (resuming; --force to review them)")
    for k, e in enumerate(todo, 1):
        say(f"\n[bold]episode {e.id}[/] ({k}/{len(todo)}): {e.task!r}, {e.length} frames")
        if e.inventory:
            say(f"  objects: {', '.join(sorted(e.inventory.names))}")
        if e.recorded_outcome:
            say(f"  the data records: {e.recorded_outcome.value}")
        if e.cameras:
            paths = review_frames(eset, e, review_dir)
            say("  look at: " + "  ".join(str(p) for p in paths))
        while True:
            answer = ask("  success? [y]es / [n]o / [s]kip / [q]uit: ").strip().lower()
            if answer in ("y", "yes", "n", "no", "s", "skip", "", "q", "quit"):
                break
            say("  please answer y, n, s or q")
        if answer in ("q", "quit"):
            break
        if answer in ("s", "skip", ""):
            counts["skipped"] += 1
            continue
        outcome = Outcome.success if answer.startswith("y") else Outcome.failure
        apply_updates(eset, [e], [Update(e.id, outcome)], source=source, force=True)
        counts["labelled"] += 1
    return counts
