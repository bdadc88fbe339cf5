"""Episodes in MCAP files: one ``.mcap`` file, a folder of them (StageCraft's own layout and/or
ROS 2 bags, told apart per file), or a rosbag2 folder.

- own layout (``mcap_episode.py``): one episode per file, id from its ``stagecraft.episode``
  record (else the file stem); labels are amended into the file (``mcap_amend.py``);
- ROS 2 bags (``rosbag.py``): a folder holding ``metadata.yaml`` is one bag, any other ``.mcap``
  with profile ``ros2`` is a bag of its own; id = folder name or file stem; labels go to a
  ``stagecraft_labels.json`` inside the bag folder (or beside a bare bag file): a user's recorded
  bag is never rewritten.

A file that is not finished (truncated, or its writer was killed) is reported with how much of it
is recoverable; with ``recover=True`` it is read from its complete chunks and a warning says so.
With several episodes, one bad file goes to ``skipped`` unless ``strict``; a single bad file
raises. Warnings (undecodable channels, bags without cameras, recoveries) collect in
``warnings`` for the CLI to print.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stagecraft_cli.episodes.labels import SIDECAR_NAME, JsonLabelStore
from stagecraft_cli.episodes.mcap_episode import (
    EPISODE_METADATA,
    PARTIAL_SUFFIX,
    McapEpisodeAccess,
    is_own_layout,
    read_episode_index,
)
from stagecraft_cli.episodes.mcap_index import (
    McapFileError,
    McapIndex,
    McapTruncated,
    human_bytes,
)
from stagecraft_cli.episodes.model import Episode, LabelRecord
from stagecraft_cli.episodes.rosbag import RosBag, bag_id
from stagecraft_cli.errors import BadInput, EpisodeError


@dataclass
class _Source:
    """One episode's files: an own-layout file, a bare ROS 2 file, or a rosbag2 folder."""

    path: Path  # the file, or the bag folder
    files: list[Path]
    bag_folder: bool = False
    kind: str | None = None  # 'own' | 'ros2', once opened
    index: McapIndex | None = None
    bag: RosBag | None = None
    id: str | None = None
    episode: Episode | None = None
    error: EpisodeError | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def sidecar(self) -> Path:
        return (self.path if self.bag_folder else self.path.parent) / SIDECAR_NAME


def _discover(root: Path) -> tuple[list[_Source], list[Path]]:
    """Sources under ``root``, and unfinished recordings (``*.mcap.partial``) seen there."""
    if root.is_file():
        if root.suffix == ".mcap" and (root.parent / "metadata.yaml").is_file():
            # a file of a rosbag2 folder: the bag is the folder (all its files, its labels)
            return [_Source(root.parent, sorted(root.parent.glob("*.mcap")), bag_folder=True)], []
        return [_Source(root, [root])], []
    if (root / "metadata.yaml").is_file():
        files = sorted(root.glob("*.mcap"))
        return ([_Source(root, files, bag_folder=True)] if files else []), []
    sources: list[_Source] = []
    partial: list[Path] = []
    bag_dirs: set[Path] = set()
    for p in sorted(root.rglob("*")):
        if any(part.startswith(".") for part in p.relative_to(root).parts):
            continue
        if p.is_dir() and (p / "metadata.yaml").is_file():
            files = sorted(p.glob("*.mcap"))
            if files:
                bag_dirs.add(p)
                sources.append(_Source(p, files, bag_folder=True))
        elif p.is_file() and p.name.endswith(".mcap" + PARTIAL_SUFFIX):
            partial.append(p)
    for p in sorted(root.rglob("*.mcap")):
        if not p.is_file() or p.parent in bag_dirs:
            continue
        if any(part.startswith(".") for part in p.relative_to(root).parts):
            continue
        sources.append(_Source(p, [p]))
    sources.sort(key=lambda s: str(s.path))
    return sources, partial


class McapEpisodes:
    """An ``EpisodeSet`` over MCAP files (see the module docstring)."""

    format = "mcap"

    def __init__(self, path: str | Path, strict: bool = False,
                 camera_topics: list[str] | None = None, *, recover: bool = False):
        self.path = Path(path)
        self.strict = strict
        self.camera_topics = list(camera_topics) if camera_topics else None
        self.recover = recover
        self.skipped: list[EpisodeError] = []
        self.warnings: list[str] = []
        if not self.path.exists():
            raise BadInput("no such file or folder", path=self.path)
        self._sources, partial = _discover(self.path)
        for p in partial:
            self.warnings.append(f"{p}: an unfinished recording (its writer stopped before "
                                 "finishing); open that file itself with --recover to read it")
        if not self._sources:
            raise BadInput("no .mcap files" + (" (only unfinished recordings)" if partial else ""),
                           path=self.path)
        self._opened = False
        self._episodes: list[Episode] | None = None

    @property
    def single(self) -> bool:
        return len(self._sources) == 1

    # ---- opening ------------------------------------------------------------------------------

    def _fail(self, src: _Source, err: EpisodeError) -> None:
        src.error = err
        if self.single or self.strict:
            raise err
        self.skipped.append(err)

    def _open(self, src: _Source) -> None:
        """Read the index(es) of a source and decide its kind and id."""
        if src.kind is not None or src.error is not None:
            return
        try:
            if src.bag_folder:
                src.kind = "ros2"
                src.id = bag_id(src.path)
                return
            idx = McapIndex.open(src.path, recover=self.recover)
            src.index = idx
            if idx.recovery is not None:
                src.warnings.append(f"{src.path}: {idx.recovery.describe()}; reading the "
                                    "recovered part (the rest is lost)")
            if is_own_layout(idx):
                src.kind = "own"
                md = idx.last_metadata(EPISODE_METADATA) or {}
                src.id = md.get("id") or src.path.stem
            else:
                src.kind = "ros2"
                src.id = bag_id(src.path)
        except McapTruncated as e:
            self._fail(src, EpisodeError(_truncated_message(e), path=src.path))
        except McapFileError as e:
            self._fail(src, EpisodeError(str(e), path=src.path))
        except (OSError, ValueError, KeyError) as e:
            self._fail(src, EpisodeError(f"unreadable MCAP file ({e})", path=src.path))
        except Exception as e:  # mcap raises McapError, struct.error...
            self._fail(src, EpisodeError(f"unreadable MCAP file ({type(e).__name__}: {e})",
                                         path=src.path))

    def _open_all(self) -> list[_Source]:
        if not self._opened:
            for src in self._sources:
                self._open(src)
            # unique ids: a clash keeps the first and names the others by their relative path
            seen: dict[str, _Source] = {}
            base = self.path if self.path.is_dir() else self.path.parent
            for src in self._sources:
                if src.error is not None or src.id is None:
                    continue
                if src.id in seen:
                    rel = src.path.relative_to(base).with_suffix("").as_posix()
                    self.warnings.append(f"{src.path}: episode id {src.id!r} is taken by "
                                         f"{seen[src.id].path}; calling it {rel!r}")
                    src.id = rel
                seen[src.id] = src
            self._opened = True
        return [s for s in self._sources if s.error is None]

    def _build(self, src: _Source) -> Episode | None:
        if src.episode is not None or src.error is not None:
            return src.episode
        try:
            if src.kind == "own":
                ep, warns = read_episode_index(src.index, default_id=src.id)
                ep.id = src.id
                src.warnings.extend(f"{src.path}: {w}" for w in warns)
            else:
                bag = RosBag(src.path, src.files, src.id, camera_topics=self.camera_topics,
                             recover=self.recover,
                             indexes=[src.index] if src.index is not None else None)
                src.bag = bag
                label = JsonLabelStore(src.sidecar).read().get(src.id)
                ep = bag.episode(label=label)
                src.warnings.extend(f"{src.path}: {w}" for w in bag.warnings)
            src.episode = ep
        except McapTruncated as e:
            self._fail(src, EpisodeError(_truncated_message(e), path=src.path))
        except McapFileError as e:
            self._fail(src, EpisodeError(str(e), path=src.path))
        except EpisodeError as e:
            self._fail(src, e)
        except BadInput:
            raise
        except Exception as e:
            self._fail(src, EpisodeError(f"unreadable ({type(e).__name__}: {e})", path=src.path,
                                         episode=src.id))
        for w in src.warnings:
            if w not in self.warnings:
                self.warnings.append(w)
        return src.episode

    # ---- EpisodeSet ---------------------------------------------------------------------------

    def episodes(self) -> list[Episode]:
        if self._episodes is None:
            out = []
            for src in self._open_all():
                ep = self._build(src)
                if ep is not None:
                    out.append(ep)
            self._episodes = out
        return list(self._episodes)

    def first_frames(self, cameras: list[str] | None = None
                     ) -> Iterator[tuple[str, str, np.ndarray]]:
        """(episode id, camera, RGB) of each episode's first frame per camera, reading one chunk
        per own-layout file (the index says which)."""
        for src in self._open_all():
            try:
                if src.kind == "own" and src.episode is None:
                    access, cams = _light_access(src.index)
                else:
                    ep = self._build(src)
                    if ep is None:
                        continue
                    access, cams = ep.access, ep.cameras
                want = [c for c in cams if cameras is None or c in cameras]
                frames = access.first_frames(want) if want else {}
            except Exception as e:
                self._fail(src, EpisodeError(f"first frame unreadable ({type(e).__name__}: {e})",
                                             path=src.path, episode=src.id))
                continue
            for cam in want:
                if cam in frames:
                    yield src.id, cam, frames[cam]
            for w in src.warnings:
                if w not in self.warnings:
                    self.warnings.append(w)

    def label_store(self) -> McapLabelStore:
        return McapLabelStore(self)

    def _source_of(self, episode_id: str) -> _Source | None:
        for src in self._open_all():
            if src.id == episode_id:
                return src
        return None

    def _reset(self, src: _Source) -> None:
        src.episode = None
        src.kind = None
        src.index = None
        src.bag = None
        self._episodes = None
        keep_id = src.id
        self._open(src)
        src.id = keep_id


def _light_access(index: McapIndex) -> tuple[McapEpisodeAccess, list[str]]:
    """Camera image channels of an own-layout file, without reading calibration or labels."""
    md = index.last_metadata(EPISODE_METADATA) or {}
    images = {}
    for topic, ch in index.channels_by_topic().items():
        m = re.match(r"^/camera/([^/]+)/image$", topic)
        s = index.schema_for(ch)
        if m and s is not None and s.name in ("foxglove.CompressedImage", "foxglove.RawImage"):
            images[m.group(1)] = ch.id
    try:
        listed = json.loads(md.get("cameras", "[]"))
    except ValueError:
        listed = []
    cams = [c for c in listed if c in images] + sorted(c for c in images if c not in listed)
    if not md:  # not ours: fall back to the full reader's naming
        ep, _w = read_episode_index(index)
        return ep.access, ep.cameras
    return McapEpisodeAccess(index, images, {}), cams


def _truncated_message(e: McapTruncated) -> str:
    r = e.recovery
    if r.chunks == 0 or r.messages == 0:
        return (f"MCAP file is not finished ({r.reason}) and holds no complete chunk of "
                "messages: nothing is recoverable")
    frames = {t.split("/")[2]: n for t, n in r.message_counts.items()
              if t.startswith("/camera/") and t.endswith("/image")}
    what = f"{min(frames.values())} frames" if frames else f"{r.messages} messages"
    span = f" ({(r.end_ns - r.start_ns) / 1e9:.1f} s)" if r.start_ns is not None and \
        r.end_ns is not None else ""
    lost = f"; the last {human_bytes(r.lost_bytes)} are unreadable" if r.lost_bytes else ""
    return (f"MCAP file is not finished ({r.reason}): {what}{span} in {r.chunks} complete "
            f"chunks are recoverable{lost}; read it with --recover")


class McapLabelStore:
    """Labels of an ``McapEpisodes`` set: inside each own-layout file (a ``stagecraft.label``
    metadata record, amended atomically), in a sidecar JSON for ROS 2 bags."""

    def __init__(self, episodes: McapEpisodes):
        self.episodes = episodes

    def read(self) -> dict[str, LabelRecord]:
        from stagecraft_cli.episodes.mcap_episode import read_label

        out: dict[str, LabelRecord] = {}
        sidecars: dict[Path, dict[str, LabelRecord]] = {}
        for src in self.episodes._open_all():
            if src.kind == "own":
                rec = read_label(src.index)
                if rec is not None:
                    out[src.id] = rec
            else:
                if src.sidecar not in sidecars:
                    sidecars[src.sidecar] = JsonLabelStore(src.sidecar).read()
                rec = sidecars[src.sidecar].get(src.id)
                if rec is None and src.index is not None:
                    rec = read_label(src.index)
                if rec is not None:
                    out[src.id] = rec
        return out

    def write(self, records: dict[str, LabelRecord]) -> None:
        from stagecraft_cli.episodes.mcap_amend import write_label

        targets = []
        for eid, rec in records.items():
            src = self.episodes._source_of(eid)
            if src is None:
                known = [s.id for s in self.episodes._open_all()]
                raise BadInput(f"no episode {eid!r} here (episodes: "
                               f"{', '.join(known[:10])}{', ...' if len(known) > 10 else ''})",
                               path=self.episodes.path)
            if src.kind == "own" and src.index is not None and src.index.recovery is not None:
                raise BadInput("cannot label an unfinished MCAP file; write a finished copy "
                               "first (mcap_amend.recover_file)", path=src.path)
            targets.append((src, eid, rec))
        by_sidecar: dict[Path, dict[str, LabelRecord]] = {}
        for src, eid, rec in targets:
            if src.kind == "own":
                write_label(src.path, rec, episode_id=eid)
                self.episodes._reset(src)
            else:
                by_sidecar.setdefault(src.sidecar, {})[eid] = rec
        for sidecar, recs in by_sidecar.items():
            JsonLabelStore(sidecar).write(recs)
        for src, _eid, _rec in targets:
            if src.kind != "own":
                src.episode = None  # rebuilt with its new label when next asked
                src.bag = None
        self.episodes._episodes = None
