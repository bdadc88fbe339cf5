"""Read LeRobot datasets in format v2.x (v2.0, v2.1), which lerobot 0.4.4 refuses to load.

Layout (paths come from the templates in ``meta/info.json``)::

    meta/info.json          codebase_version v2.x, features, fps, data_path, video_path, chunks_size
    meta/episodes.jsonl     {"episode_index": 0, "tasks": ["..."], "length": 266} per line
    meta/tasks.jsonl        {"task_index": 0, "task": "..."} per line
    data/chunk-000/episode_000000.parquet               one parquet per episode
    videos/chunk-000/<video key>/episode_000000.mp4     one mp4 per episode and camera

Each episode's mp4 starts at 0 s, so its first frame is the first frame of the file. Everything
else (labels, sidecar, the episode model, bad-episode handling) is shared with the v3.0 reader
in ``lerobot_v3.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from stagecraft_cli.episodes.lerobot_v3 import EpisodeEntry, LeRobotBase
from stagecraft_cli.errors import BadInput, EpisodeError
from stagecraft_cli.util.jsonl import read_jsonl as _read_jsonl

DEFAULT_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
DEFAULT_VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Rows of a JSON-lines meta file; a bad line is a one-line error naming the file and line."""
    return [row for _, row in _read_jsonl(path, missing="missing meta file")]


class LeRobotV21Dataset(LeRobotBase):
    """A LeRobot v2.x dataset folder (the ``EpisodeSet`` shape; see ``model.py``)."""

    format = "lerobot-v2.1"
    one_episode_per_video = True

    def __init__(self, path: str | Path, strict: bool = False):
        super().__init__(path, strict)
        version = str(self.info["codebase_version"])
        if not version.startswith("v2"):
            raise BadInput(f"codebase_version is {version!r}, not v2.x", path=self.path)

    def _load_entries(self) -> list[EpisodeEntry]:
        root, info = self.path, self.info
        meta = root / "meta"
        tasks_rows = read_jsonl(meta / "tasks.jsonl")
        try:
            tasks = {int(r["task_index"]): str(r["task"]) for r in tasks_rows}
        except (KeyError, TypeError, ValueError) as e:
            raise BadInput(f"a line has no valid {e}", path=meta / "tasks.jsonl") from None
        rows = read_jsonl(meta / "episodes.jsonl")
        if not rows:
            raise BadInput("no episodes: meta/episodes.jsonl is empty", path=root)
        data_tpl = info.get("data_path") or DEFAULT_DATA_PATH
        video_tpl = info.get("video_path") or DEFAULT_VIDEO_PATH
        chunks = int(info.get("chunks_size") or 1000)

        entries: list[EpisodeEntry] = []
        bad: dict[int, EpisodeError] = {}
        for n, r in enumerate(rows, start=1):
            try:
                i = int(r["episode_index"])
                length = int(r["length"])
            except (KeyError, TypeError, ValueError) as e:
                raise BadInput(f"line {n} has no valid {e}", path=meta / "episodes.jsonl") from None
            fields = {"episode_chunk": i // chunks, "episode_index": i}
            ep_tasks = r.get("tasks") or []
            if isinstance(ep_tasks, str):
                ep_tasks = [ep_tasks]
            if not ep_tasks and "task_index" in r:
                ep_tasks = [tasks.get(int(r["task_index"]), "")]
            try:
                data_file = root / data_tpl.format(**fields)
                videos = {cam: (root / video_tpl.format(video_key=key, **fields), 0.0)
                          for cam, key in self.video_keys.items()}
            except (KeyError, IndexError, ValueError) as e:
                raise BadInput(f"cannot fill the path templates ({e})",
                               path=meta / "info.json") from None
            entries.append(EpisodeEntry(
                index=i, tasks=[str(t) for t in ep_tasks], length=length, data_file=data_file,
                videos=videos, image_columns=dict(self.image_keys)))
        entries.sort(key=lambda e: e.index)

        listed = {e.index for e in entries}
        total = info.get("total_episodes")
        if isinstance(total, int):
            for i in range(total):
                if i not in listed:
                    bad[i] = EpisodeError(
                        f"meta/info.json promises {total} episodes but meta/episodes.jsonl has "
                        "no line for this one", path=root, episode=str(i))
        for e in entries:
            if not e.data_file.is_file():
                bad[e.index] = EpisodeError("missing parquet file", path=e.data_file,
                                            episode=e.id)
                continue
            for path, _ in e.videos.values():
                if not path.is_file():
                    bad[e.index] = EpisodeError("missing video file", path=path, episode=e.id)
                    break
        return self._checked(entries, bad)

    def _frame_success(self, entries: list[EpisodeEntry]) -> dict[int, bool]:
        """any(next.success) per episode, from each parquet's column statistics where present."""
        if "next.success" not in self.info["features"]:
            return {}
        import pyarrow.parquet as pq

        from stagecraft_cli.episodes.lerobot_v3 import _any_by_episode, read_parquet

        out: dict[int, bool] = {}
        for e in entries:
            try:
                md = pq.read_metadata(e.data_file)
                stats = []
                for g in range(md.num_row_groups):
                    rg = md.row_group(g)
                    for j in range(rg.num_columns):
                        if rg.column(j).path_in_schema == "next.success":
                            stats.append(rg.column(j).statistics)
                if stats and all(s is not None and s.has_min_max for s in stats):
                    out[e.index] = any(bool(s.max) for s in stats)
                    continue
            except Exception:  # noqa: BLE001 - fall back to reading the column
                pass
            try:
                table = read_parquet(e.data_file, ["episode_index", "next.success"],
                                     episode=e.id)
            except EpisodeError:
                continue
            out.update(_any_by_episode(table))
        return out
