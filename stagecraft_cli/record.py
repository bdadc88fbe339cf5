"""`stagecraft record`: run a scripted policy in the simulator over scene configurations and
write the episodes as one LeRobot v3 dataset or a folder of MCAP episodes.

Resumable by construction: every finished episode is kept, atomically, in a staging folder
beside the output (``.<output name>.record/``), keyed by (configuration, seed); a rerun of the
same command skips what is there, and the dataset is assembled from the staging folder only
when every episode is in. Workers are spawned processes; one that dies has its episode redone
by a fresh worker while the others go on.
"""

from __future__ import annotations

import hashlib
import io
import json
import multiprocessing as mp
import os
import queue
import re
import shutil
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from stagecraft_cli import __version__
from stagecraft_cli.episodes.model import CameraCalibration, Inventory, Outcome
from stagecraft_cli.episodes.recording import EpisodeRecording
from stagecraft_cli.errors import BadInput, StageCraftError
from stagecraft_cli.util.atomic import write_bytes, write_json

FORMATS = ("lerobot", "mcap")
MAX_ATTEMPTS = 3  # per episode, counting worker crashes
CRASH_ENV = "STAGECRAFT_RECORD_CRASH_ONCE"  # tests only: "<config>:<seed>:<marker file>"
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


@dataclass(frozen=True)
class SceneConfig:
    """One scene configuration: a name, its distractors, how many episodes and the first seed."""

    name: str
    distractors: tuple[str, ...]
    episodes: int
    seed: int

    def episode_keys(self) -> list[tuple[str, int]]:
        return [(self.name, self.seed + j) for j in range(self.episodes)]


@dataclass(frozen=True)
class RecordSettings:
    task: str = "red_cup"
    policy: str = "weak"
    fps: int = 10
    width: int = 256
    height: int = 192
    cameras: tuple[str, ...] = ("front", "wrist")
    depth: bool = True
    grasp_mode: str = "weld"
    max_time: float = 16.0

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------- configurations
def config_from_objects(objects: list[str], episodes: int, seed: int,
                        name: str | None = None) -> SceneConfig:
    """A configuration named after its objects (``orange_cup-tall_bottle``) unless named."""
    objs = tuple(o.strip() for o in objects if o.strip())
    if name is None:
        name = "-".join(objs) if objs else "none"
        if len(name) > 64:
            h = hashlib.sha256(name.encode()).hexdigest()[:8]
            name = f"{objs[0][:40]}-and-{len(objs) - 1}-more-{h}"
    return SceneConfig(name, objs, episodes, seed)


def config_from_preset(task: str, preset: str, episodes: int, seed: int) -> SceneConfig:
    from stagecraft_cli.sim.catalog import get_task, resolve_preset

    t = get_task(task)
    objs = resolve_preset(t, preset)
    canonical = next(k for k in t.presets if k.lower() == preset.lower())
    return SceneConfig(canonical, tuple(objs), episodes, seed)


def load_config_file(path: Path, *, task: str, episodes: int, seed: int
                     ) -> tuple[dict[str, Any], list[SceneConfig]]:
    """A YAML or JSON file: top-level defaults (task, policy, episodes, seed, fps...) and
    ``configurations``: a list of ``{preset: Two}`` or ``{name: x, objects: [a, b]}``, each with
    optional ``episodes`` and ``seed``. Returns (top-level settings, configurations)."""
    if not path.is_file():
        raise BadInput("config file not found", path=path)
    text = path.read_text()
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            doc = yaml.safe_load(text)
        else:
            doc = json.loads(text)
    except Exception as e:
        raise BadInput(f"cannot parse ({str(e).splitlines()[0]})", path=path) from None
    if isinstance(doc, list):
        doc = {"configurations": doc}
    if not isinstance(doc, dict) or not isinstance(doc.get("configurations"), list):
        raise BadInput("expected a mapping with a 'configurations' list", path=path)
    known = {"task", "policy", "episodes", "seed", "fps", "size", "cameras", "depth", "grasp",
             "configurations"}
    extra = sorted(set(doc) - known)
    if extra:
        raise BadInput(f"unknown key(s) {', '.join(extra)} (known: {', '.join(sorted(known))})",
                       path=path)
    task = doc.get("task", task)
    episodes = int(doc.get("episodes", episodes))
    seed = int(doc.get("seed", seed))
    out = []
    for i, c in enumerate(doc["configurations"]):
        if isinstance(c, str):
            c = {"preset": c}
        if not isinstance(c, dict):
            raise BadInput(f"configuration {i + 1} must be a mapping or a preset name", path=path)
        bad = sorted(set(c) - {"preset", "objects", "name", "episodes", "seed"})
        if bad:
            raise BadInput(f"configuration {i + 1}: unknown key(s) {', '.join(bad)}", path=path)
        n, s = int(c.get("episodes", episodes)), int(c.get("seed", seed))
        if "preset" in c:
            cfg = config_from_preset(task, str(c["preset"]), n, s)
            if c.get("name"):
                cfg = SceneConfig(str(c["name"]), cfg.distractors, n, s)
        elif "objects" in c:
            objs = c["objects"]
            if isinstance(objs, str):
                objs = objs.split(",")
            cfg = config_from_objects([str(o) for o in objs], n, s, c.get("name"))
        else:
            raise BadInput(f"configuration {i + 1} needs 'preset' or 'objects'", path=path)
        out.append(cfg)
    return {k: v for k, v in doc.items() if k != "configurations"}, out


def validate(settings: RecordSettings, configs: list[SceneConfig]) -> None:
    """Everything that can be checked before running: names, counts, and that every (config,
    seed) scene can be placed without collision."""
    from stagecraft_cli.sim.catalog import get_task, scene_objects
    from stagecraft_cli.sim.placement import place
    from stagecraft_cli.sim.policies import POLICIES, TASK_LOOKS
    from stagecraft_cli.sim.scene import CAMERAS

    task = get_task(settings.task)
    if settings.policy.startswith("lerobot:"):  # a LeRobot checkpoint (sim/lerobot_policy.py)
        from stagecraft_cli.sim.lerobot_policy import check_spec

        check_spec(settings.policy)
    elif settings.policy not in POLICIES:
        raise BadInput(f"unknown policy {settings.policy!r} (known: {', '.join(POLICIES)}, "
                       "or lerobot:PATH)")
    elif task.name not in TASK_LOOKS:
        raise BadInput(f"no scripted policy for task {task.name!r}")
    for c in settings.cameras:
        if c not in CAMERAS:
            raise BadInput(f"unknown camera {c!r} (known: {', '.join(CAMERAS)})")
    if not settings.cameras:
        raise BadInput("no cameras to record")
    if not (16 <= settings.width <= 640 and 16 <= settings.height <= 480):
        raise BadInput(f"image size {settings.width}x{settings.height} is outside 16x16..640x480")
    if settings.fps <= 0 or 50 % settings.fps:
        raise BadInput(f"--fps must divide the 50 Hz control rate (1, 2, 5, 10, 25, 50), "
                       f"not {settings.fps}")
    if not configs:
        raise BadInput("no scene configurations (give --preset, --objects or --config)")
    names = [c.name for c in configs]
    for c in configs:
        scene_objects(task, c.distractors)  # unknown or repeated names first
        if not _NAME_RE.match(c.name):
            raise BadInput(f"configuration name {c.name!r} must be letters, digits, '_', '.', "
                           "'-' (at most 64)")
        if names.count(c.name) > 1:
            raise BadInput(f"configuration {c.name!r} is given twice")
        if c.episodes < 1:
            raise BadInput(f"configuration {c.name}: episodes must be at least 1")
        objs = scene_objects(task, c.distractors)
        for _, seed in c.episode_keys():
            place(task, objs, seed)


# ---------------------------------------------------------------------------- staging
def episode_id(config: str, seed: int) -> str:
    return f"{config}-seed{seed:05d}"


def _stage_name(config: str, seed: int) -> str:
    return episode_id(config, seed) + ".npz"


def _png(img: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:  # pragma: no cover
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _pack(blobs: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    sizes = np.array([len(b) for b in blobs], dtype=np.int64)
    return np.frombuffer(b"".join(blobs), dtype=np.uint8), sizes


def _unpack(data: np.ndarray, sizes: np.ndarray, flags: int) -> list[np.ndarray]:
    import cv2

    out, pos = [], 0
    for n in sizes:
        out.append(cv2.imdecode(data[pos:pos + n], flags))
        pos += int(n)
    return out


def save_staged(path: Path, rec: EpisodeRecording) -> None:
    """One recording as an .npz of PNG-encoded frames (depth as 16-bit millimetres, what every
    writer stores) plus its metadata as JSON; written atomically."""
    import cv2

    arrays: dict[str, np.ndarray] = {"state": rec.state, "action": rec.action}
    for c, frames in rec.images.items():
        arrays[f"images/{c}"], arrays[f"images/{c}.sizes"] = _pack(
            [_png(cv2.cvtColor(f, cv2.COLOR_RGB2BGR)) for f in frames])
    for c, frames in rec.depth.items():
        arrays[f"depth/{c}"], arrays[f"depth/{c}.sizes"] = _pack(
            [_png(np.clip(np.round(np.nan_to_num(f) * 1000.0), 0, 65535).astype(np.uint16))
             for f in frames])
    meta = {"id": rec.id, "task": rec.task, "fps": rec.fps, "state_names": rec.state_names,
            "action_names": rec.action_names, "cameras": list(rec.images),
            "depth_cameras": list(rec.depth),
            "calibration": {k: v.model_dump(mode="json") for k, v in rec.calibration.items()},
            "outcome": rec.outcome.value if rec.outcome else None,
            "outcome_source": rec.outcome_source,
            "inventory": rec.inventory.model_dump(mode="json") if rec.inventory else None,
            "metadata": rec.metadata}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_bytes(path, buf.getvalue())


def load_staged(path: Path) -> EpisodeRecording:
    import cv2

    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(z["meta"].tobytes().decode())
        images = {c: [cv2.cvtColor(f, cv2.COLOR_BGR2RGB) for f in
                      _unpack(z[f"images/{c}"], z[f"images/{c}.sizes"], cv2.IMREAD_COLOR)]
                  for c in meta["cameras"]}
        depth = {c: [f.astype(np.float32) * np.float32(0.001) for f in
                     _unpack(z[f"depth/{c}"], z[f"depth/{c}.sizes"], cv2.IMREAD_UNCHANGED)]
                 for c in meta["depth_cameras"]}
        state, action = z["state"], z["action"]
    return EpisodeRecording(
        id=meta["id"], task=meta["task"], fps=meta["fps"], images=images, state=state,
        action=action, state_names=meta["state_names"], action_names=meta["action_names"],
        depth=depth,
        calibration={k: CameraCalibration.model_validate(v)
                     for k, v in meta["calibration"].items()},
        outcome=Outcome(meta["outcome"]) if meta["outcome"] else None,
        outcome_source=meta["outcome_source"],
        inventory=Inventory.model_validate(meta["inventory"]) if meta["inventory"] else None,
        metadata=meta["metadata"])


def staging_dir(out: Path) -> Path:
    return out.parent / f".{out.name}.record"


def _open_staging(out: Path, settings: RecordSettings, configs: list[SceneConfig],
                  force: bool) -> Path:
    st = staging_dir(out)
    run = {"schema": {"name": "stagecraft.record-staging", "version": 1},
           "tool_version": __version__, "settings": asdict(settings),
           "settings_digest": settings.digest()}
    runfile = st / "run.json"
    if runfile.is_file():
        try:
            old = json.loads(runfile.read_text())
        except ValueError:
            old = {}
        if old.get("settings_digest") != run["settings_digest"]:
            if not force:
                raise BadInput("holds episodes recorded with other settings (task, policy, fps, "
                               "size, cameras...); rerun with those settings to resume, or use "
                               "--force to discard them", path=st)
            shutil.rmtree(st)
    st.mkdir(parents=True, exist_ok=True)
    if not runfile.is_file():
        write_json(runfile, run)
    for p in st.glob(".*.tmp"):
        p.unlink()
    return st


# ---------------------------------------------------------------------------- workers
def _worker(wid: int, settings: dict, staging: str, tasks, results) -> None:
    """Runs episodes sent on its own ``tasks`` queue until it gets None."""
    from stagecraft_cli.sim.rollout import run_episode

    s = RecordSettings(**{**settings, "cameras": tuple(settings["cameras"])})
    if s.policy.startswith("lerobot:"):
        from stagecraft_cli.sim.lerobot_policy import run_episode  # noqa: F811
    while True:
        item = tasks.get()
        if item is None:
            return
        config, distractors, seed = item
        try:
            _maybe_crash(config, seed)
            r = run_episode(s.task, distractors, seed, s.policy, fps=s.fps,
                            cameras=s.cameras, size=(s.width, s.height), depth=s.depth,
                            max_time=s.max_time, grasp_mode=s.grasp_mode,
                            episode_id=episode_id(config, seed),
                            metadata={"config": config, "recorder": f"stagecraft {__version__}"})
            save_staged(Path(staging) / _stage_name(config, seed), r.recording)
            results.put(("done", wid, (config, seed), (r.success, r.wall_time)))
        except Exception as e:  # an episode that raises: reported, the run stops cleanly
            msg = e.message if isinstance(e, StageCraftError) else (
                f"{type(e).__name__}: {e} | " + traceback.format_exc().splitlines()[-3].strip())
            results.put(("error", wid, (config, seed), msg))


def _maybe_crash(config: str, seed: int) -> None:
    spec = os.environ.get(CRASH_ENV)
    if not spec:
        return
    c, s, marker = spec.split(":", 2)
    if c == config and int(s) == seed and not Path(marker).exists():
        Path(marker).write_text("crashed once\n")
        os._exit(3)


@dataclass
class RecordReport:
    output: str
    format: str
    episodes: int
    recorded_now: int
    resumed: int
    redone_after_crash: int
    per_config: dict[str, dict[str, int]] = field(default_factory=dict)
    wall_s: float = 0.0


def run_record(out: Path, settings: RecordSettings, configs: list[SceneConfig], *,
               fmt: str = "lerobot", workers: int = 1, force: bool = False,
               progress: bool = True) -> RecordReport:
    t0 = time.perf_counter()
    out = Path(out)
    if fmt not in FORMATS:
        raise BadInput(f"unknown format {fmt!r} (choose from {', '.join(FORMATS)})")
    if workers < 1:
        raise BadInput("--workers must be at least 1")
    _check_output(out, fmt, force)
    validate(settings, configs)
    st = _open_staging(out, settings, configs, force)
    keys = [(c, k) for c in configs for k in c.episode_keys()]
    todo = [(c, s) for c, (_, s) in keys if not (st / _stage_name(c.name, s)).is_file()]
    resumed = len(keys) - len(todo)
    crashes = 0
    if todo:
        crashes = _run_pool(st, settings, todo, workers, len(keys), resumed, progress)
    report = _assemble(out, st, settings, configs, fmt, force)
    report.recorded_now = len(todo)
    report.resumed = resumed
    report.redone_after_crash = crashes
    shutil.rmtree(st, ignore_errors=True)
    report.wall_s = round(time.perf_counter() - t0, 2)
    return report


def _check_output(out: Path, fmt: str, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise BadInput("exists and is not a folder", path=out)
    if out.is_dir() and any(out.iterdir()) and not force:
        raise BadInput("already holds data (use --force to replace it)", path=out)


def _run_pool(st: Path, settings: RecordSettings, todo, workers: int, total: int,
              resumed: int, progress: bool) -> int:
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from stagecraft_cli.util.console import err_console

    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    sdict = asdict(settings)
    attempts: dict[tuple[str, int], int] = {}
    by_key = {(c.name, s): c for c, s in todo}
    pending: list[tuple[str, int]] = [(c.name, s) for c, s in todo]
    n = min(workers, len(todo))
    procs: dict[int, tuple[Any, Any]] = {}  # worker id -> (process, its task queue)
    in_flight: dict[int, tuple[str, int]] = {}  # known to the parent: it sends each task
    next_id = 0

    def spawn() -> None:
        nonlocal next_id
        q = ctx.Queue()
        p = ctx.Process(target=_worker, args=(next_id, sdict, str(st), q, results), daemon=True)
        p.start()
        procs[next_id] = (p, q)
        next_id += 1

    def feed() -> None:
        for wid, (_, q) in procs.items():
            if wid not in in_flight and pending:
                key = pending.pop(0)
                in_flight[wid] = key
                q.put((key[0], list(by_key[key].distractors), key[1]))

    for _ in range(n):
        spawn()
    done = ok = crashes = 0
    prog = Progress(TextColumn("[bold]record[/] {task.description}"), BarColumn(),
                    MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                    console=err_console, disable=not progress, transient=False)
    try:
        with prog:
            bar = prog.add_task(f"{settings.policy} on {settings.task}", total=total,
                                completed=resumed)
            while done < len(todo):
                feed()
                try:
                    kind, wid, key, payload = results.get(timeout=0.5)
                except queue.Empty:
                    kind = None
                if kind == "done":
                    in_flight.pop(wid, None)
                    done += 1
                    ok += bool(payload[0])
                    prog.update(bar, advance=1, description=f"{settings.policy} on "
                                f"{settings.task}: {ok} of {done} succeeded")
                elif kind == "error":
                    raise StageCraftError(f"episode {episode_id(*key)} failed: {payload}; "
                                          f"finished episodes are kept in {st}", exit_code=1)
                for wid, (p, _) in list(procs.items()):
                    if p.is_alive():
                        continue
                    p.join()
                    del procs[wid]
                    key = in_flight.pop(wid, None)
                    if key is not None:
                        crashes += 1
                        attempts[key] = attempts.get(key, 0) + 1
                        if attempts[key] >= MAX_ATTEMPTS:
                            raise StageCraftError(
                                f"episode {episode_id(*key)} crashed its worker "
                                f"{attempts[key]} times; finished episodes are kept in {st} "
                                "(rerun to resume)", exit_code=1)
                        pending.insert(0, key)
                        err_console.print(f"[yellow]a worker died (exit code {p.exitcode}) "
                                          f"during {episode_id(*key)}; redoing it[/]")
                    spawn()
    finally:
        for _p, q in procs.values():
            q.put(None)
        deadline = time.time() + 5
        for p, _ in procs.values():
            p.join(timeout=max(deadline - time.time(), 0.1))
            if p.is_alive():
                p.terminate()
                p.join(1)
    return crashes


def _assemble(out: Path, st: Path, settings: RecordSettings, configs: list[SceneConfig],
              fmt: str, force: bool) -> RecordReport:
    per: dict[str, dict[str, int]] = {}
    n = 0
    if fmt == "lerobot":
        from stagecraft_cli.episodes.lerobot_write import LeRobotV3Writer

        writer = LeRobotV3Writer(out, fps=settings.fps, robot_type="panda", force=force)
        tmp = None
    else:
        from stagecraft_cli.episodes.mcap_episode import McapFolderWriter

        tmp = out.parent / f".{out.name}.assembling"
        shutil.rmtree(tmp, ignore_errors=True)
        writer = McapFolderWriter(tmp)
    try:
        for c in configs:
            row = per.setdefault(c.name, {"episodes": 0, "successes": 0})
            for name, seed in c.episode_keys():
                rec = load_staged(st / _stage_name(name, seed))
                writer.add(rec)
                row["episodes"] += 1
                row["successes"] += rec.outcome == Outcome.success
                n += 1
        writer.close()
    except BaseException:
        if hasattr(writer, "abort"):
            writer.abort()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    if tmp is not None:
        old = None
        if out.exists():
            old = out.parent / f".{out.name}.replaced"
            shutil.rmtree(old, ignore_errors=True)
            os.replace(out, old)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    return RecordReport(str(out), fmt, n, 0, 0, 0, per)


# ---------------------------------------------------------------------------- snapshots
def record_snapshot(png: Path, task: str, distractors: tuple[str, ...], seed: int, *,
                    width: int = 640, height: int = 480, force: bool = False,
                    config: str | None = None):
    """Capture a configuration's initial scene (no policy) as snapshot files."""
    from stagecraft_cli.sim.workspace import Workspace

    if not (16 <= width <= 640 and 16 <= height <= 480):
        raise BadInput(f"image size {width}x{height} is outside 16x16..640x480")
    with Workspace(task, distractors, seed) as ws:
        return ws.snapshot(png, width=width, height=height, force=force,
                           metadata={"config": config, "source": "sim"})
