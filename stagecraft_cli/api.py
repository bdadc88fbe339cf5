"""StageCraft from Python: the stages the CLI runs, and a wrapper that stages a scene before a
policy's rollout (the paper's "decorator for VLA execution").

Every function here calls the very code its CLI command calls (``reason.run.reason``,
``ground.run.ground``, ``execute.run.execute``) and returns the object that command writes as
JSON: a ``Plan`` (plan.json), ``Targets`` (targets.json), a ``Result`` (result.json). Errors are
the CLI's: a ``StageCraftError`` (``BadInput`` for bad input) whose ``message`` is the line the
CLI prints and whose ``exit_code`` is the code it exits with.

The stages hand each other files, as on the command line, so a staged run can be audited and any
stage re-run alone: ``ground`` and ``execute`` write ``plan.json``, ``targets.json`` and
``result.json`` into a working folder, and the digests that tie them together are checked as the
CLI checks them.

    from stagecraft_cli import api

    sc = api.StageCraft(api.load_buffer("episodes/"), api.StageConfig(skip_unsafe=True))
    run = sc.prepare_and_run(capture_scene, rollout, backend=my_backend)
    run.result, run.plan.remove, run.removal.summary

See docs/api.md.
"""

from __future__ import annotations

import functools
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from stagecraft_cli.episodes.model import (
    Episode,
    Inventory,
    InventoryObject,
    Label,
    LabelRecord,
    Outcome,
)
from stagecraft_cli.errors import BadInput, StageCraftError
from stagecraft_cli.execute.result import ObjectStatus, Result
from stagecraft_cli.ground.targets import Targets
from stagecraft_cli.reason.plan import Plan, PlanInput

if TYPE_CHECKING:
    from stagecraft_cli.reason.run import ReasonOptions, SceneInput

__all__ = [
    "BadInput", "Buffer", "Plan", "Result", "StageConfig", "StageCraft", "StageCraftError",
    "StagedRun", "Targets", "execute", "ground", "load_buffer", "reason",
]

R = TypeVar("R")
SceneSpec = str | Path | Sequence[str]
"""A scene: ``now.png`` (with ``now.snapshot.json`` beside it), a snapshot JSON, or the names of
the objects in it (``reason`` only)."""
LABEL_SOURCE = "stagecraft.api"


@dataclass
class StageConfig:
    """The stages' options, named as the CLI's (``stagecraft reason|ground|execute --help``)."""

    # reason
    mode: str = "solver"  # solver | vlm | naive
    model: str | None = None  # reason --model, e.g. gemini:gemini-2.5-pro
    ranking: str = "rate"  # rate | wilson-lower
    min_episodes: int = 1
    tolerance: float = 0.0
    fallback: str = "most-shared"  # most-shared | refuse
    task_objects: list[str] | None = None  # never removed; None: inferred
    scene_source: str = "auto"  # auto | snapshot | model
    cameras: list[str] | None = None
    cache_dir: Path | None = Path(".cache/stagecraft/inventory")
    seed: int = 0
    max_buffer: int | None = None
    max_side: int | None = None
    timeout: float = 180.0
    # ground
    detector: str = "sim"  # sim | vlm | sam3
    detector_model: str | None = None  # ground --model
    min_score: float = 0.5
    box_format: str | None = None
    camera_file: Path | None = None
    depth_file: Path | None = None
    view: str | None = None
    allow_other_scene: bool = False
    # execute
    backend: str = "sim"  # sim | dry-run | human (or pass a Backend to execute)
    robot: str | None = None  # packaged name or TOML file; None: panda
    skip: tuple[str, ...] = ()
    skip_unsafe: bool = False
    log: bool = False  # write execute.mcap (the motion) into the working folder
    log_frames: bool = True
    log_fps: float = 10.0

    def reason_options(self) -> ReasonOptions:
        """The ``ReasonOptions`` ``stagecraft reason`` builds from the same options."""
        from stagecraft_cli.reason import sets
        from stagecraft_cli.reason.run import MODES, ReasonOptions

        try:
            rule = sets.Rule(ranking=sets.Ranking(self.ranking), min_episodes=self.min_episodes,
                             tolerance=self.tolerance, fallback=sets.Fallback(self.fallback))
        except ValueError as e:
            raise BadInput(f"bad option: {e}") from None
        if self.mode not in MODES:
            raise BadInput(f"--mode {self.mode!r}: use solver, vlm or naive")
        if self.scene_source not in ("auto", "snapshot", "model"):
            raise BadInput(f"--scene-source {self.scene_source!r}: use auto, snapshot or model")
        return ReasonOptions(mode=self.mode, rule=rule, scene_source=self.scene_source,
                             cameras=self.cameras, seed=self.seed,
                             task_relevant=self.task_objects, cache_dir=self.cache_dir,
                             max_buffer=self.max_buffer, max_side=self.max_side)


# ---------------------------------------------------------------------------- the buffer
class _Frames:
    """Frame access for an episode known by its first frame only."""

    def __init__(self, rgb: dict[str, Any]):
        self.rgb = rgb

    def frame(self, camera: str, index: int) -> Any:
        return self.rgb[camera]

    def depth(self, camera: str, index: int) -> None:
        return None


class Buffer:
    """The in-context episodes ``reason`` learns from: episodes read from ``path`` (any format
    ``open_episodes`` reads), and those added since. With ``grow_into`` (a folder), added
    episodes are also written there as MCAP episodes with their labels, and read back from it
    next time: a LeRobot dataset on disk is never rewritten."""

    def __init__(self, episodes: Sequence[Episode] = (), *, path: str | Path | None = None,
                 grow_into: str | Path | None = None, warnings: Sequence[str] = ()):
        self.episodes: list[Episode] = list(episodes)
        self.path = Path(path) if path is not None else None
        self.grow_into = Path(grow_into) if grow_into is not None else None
        self.warnings: list[str] = list(warnings)

    def __len__(self) -> int:
        return len(self.episodes)

    def inputs(self) -> list[PlanInput]:
        """What a plan records of its episodes (paths and content digests, as the CLI)."""
        from stagecraft_cli.util.digest import file_digest, files_digest

        out = []
        for root in (self.path, self.grow_into):
            if root is None or not root.exists():
                continue
            files: list[str | Path] = sorted(
                (x for x in root.rglob("*") if x.is_file()), key=str) if root.is_dir() else [root]
            out.append(PlanInput(role="episodes", path=str(root), digest=(
                files_digest(files) if root.is_dir() else file_digest(root))))
        if not out and self.episodes:
            out.append(PlanInput(role="episodes", path=None, digest=None))
        return out

    def add(self, episode: Episode) -> Episode:
        """Add one labelled episode (in memory; in ``grow_into`` too when set)."""
        if episode.outcome not in (Outcome.success, Outcome.failure):
            raise BadInput(f"episode {episode.id}: only episodes with a success or failure label "
                           "can join the buffer")
        if any(e.id == episode.id for e in self.episodes):
            raise BadInput(f"episode {episode.id!r} is already in the buffer")
        if self.grow_into is not None:
            episode = _persist(episode, self.grow_into)
        self.episodes.append(episode)
        return episode


def load_buffer(path: str | Path, *, grow_into: str | Path | None = None,
                strict: bool = False) -> Buffer:
    """Open the episodes at ``path`` (and those already in ``grow_into``) as a ``Buffer``."""
    from stagecraft_cli.episodes import open_episodes

    roots = [Path(path)]
    if grow_into is not None and Path(grow_into).is_dir() and any(Path(grow_into).glob("*.mcap")):
        roots.append(Path(grow_into))  # an empty or missing growth folder is fine
    eps: list[Episode] = []
    warnings: list[str] = []
    for root in roots:
        es = open_episodes(root, strict=strict)
        got = es.episodes()
        warnings += list(getattr(es, "warnings", []) or [])
        skipped = list(getattr(es, "skipped", []) or [])
        warnings += [bad.message for bad in skipped]
        if not got:
            raise BadInput("no readable episodes" + (f" ({len(skipped)} skipped)"
                                                      if skipped else ""), path=root)
        eps += got
    return Buffer(eps, path=path, grow_into=grow_into, warnings=warnings)


def _as_buffer(buffer: Buffer | str | Path | Sequence[Episode]) -> Buffer:
    if isinstance(buffer, Buffer):
        return buffer
    if isinstance(buffer, str | Path):
        return load_buffer(buffer)
    return Buffer(buffer)


def _persist(ep: Episode, root: Path) -> Episode:
    """Write a one-frame MCAP episode (the first frame of every camera) with its label and
    inventory into ``root``; return it as read back."""
    import numpy as np

    from stagecraft_cli.episodes import open_episodes
    from stagecraft_cli.episodes.mcap_episode import write_episode
    from stagecraft_cli.episodes.recording import EpisodeRecording

    if not ep.cameras:
        raise BadInput(f"episode {ep.id}: an episode without a camera image cannot be stored")
    rec = EpisodeRecording(
        id=ep.id, task=ep.task, fps=ep.fps, images={c: [ep.first_frame(c)] for c in ep.cameras},
        state=np.zeros((1, 0), np.float32), action=np.zeros((1, 0), np.float32),
        state_names=[], action_names=[], calibration=dict(ep.calibration),
        inventory=ep.inventory, metadata=dict(ep.metadata))
    write_episode(root / f"{ep.id}.mcap", rec)
    es = open_episodes(root)
    es.label_store().write({ep.id: LabelRecord(label=ep.label, inventory=ep.inventory)})
    back = [e for e in open_episodes(root).episodes() if e.id == ep.id]
    if not back:  # pragma: no cover - write_episode raised already
        raise BadInput(f"episode {ep.id} was written but cannot be read back", path=root)
    return back[0]


# ---------------------------------------------------------------------------- the stages
def _scene_input(scene: SceneSpec, cameras: Sequence[str] | None) -> SceneInput:
    from stagecraft_cli.reason.run import load_scene

    if isinstance(scene, str | Path):
        return load_scene(str(scene), None, cameras)
    names = list(scene)
    return load_scene(None, ",".join(names), cameras)


def reason(buffer: Buffer | str | Path | Sequence[Episode], scene: SceneSpec,
           config: StageConfig | None = None) -> Plan:
    """``stagecraft reason EPISODES --scene SCENE``: which objects to remove (a ``Plan``)."""
    from stagecraft_cli.reason.run import reason as reason_stage

    cfg = config or StageConfig()
    buf = _as_buffer(buffer)
    opts = cfg.reason_options()
    provider = None
    if cfg.model:
        from stagecraft_cli.models import make_provider

        provider = make_provider(cfg.model, timeout_s=cfg.timeout)
    scene_in = _scene_input(scene, cfg.cameras)
    return reason_stage(buf.episodes, scene_in, opts, model=provider, inputs=buf.inputs())


def _plan_file(plan: Plan | str | Path, workdir: Path) -> Path:
    if isinstance(plan, Plan):
        from stagecraft_cli.util.atomic import write_json

        p = workdir / "plan.json"
        write_json(p, plan.to_json())
        return p
    return Path(plan)


def _targets_file(targets: Targets | str | Path, workdir: Path) -> Path:
    if isinstance(targets, Targets):
        from stagecraft_cli.util.atomic import write_text

        p = workdir / "targets.json"
        write_text(p, targets.dump_json())
        return p
    return Path(targets)


def ground(plan: Plan | str | Path, scene: str | Path, config: StageConfig | None = None, *,
           workdir: str | Path = ".") -> Targets:
    """``stagecraft ground PLAN --scene SCENE``: where each object of the plan is, in the base
    frame (``Targets``). A ``Plan`` object is written to ``workdir/plan.json`` first, and the
    targets to ``workdir/targets.json``, as ``execute`` reads them."""
    from stagecraft_cli.ground.run import ground as ground_stage
    from stagecraft_cli.util.atomic import write_text

    cfg = config or StageConfig()
    wd = Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    plan_path = _plan_file(plan, wd)
    res = ground_stage(plan_path, scene, detector=cfg.detector, model=cfg.detector_model,
                       camera_file=cfg.camera_file, depth_file=cfg.depth_file, view=cfg.view,
                       min_score=cfg.min_score, allow_other_scene=cfg.allow_other_scene,
                       box_format=cfg.box_format)
    write_text(wd / "targets.json", res.targets.dump_json())
    return res.targets


def execute(plan: Plan | str | Path, targets: Targets | str | Path,
            config: StageConfig | None = None, *, workdir: str | Path = ".",
            backend: Any = None, scene: str | Path | None = None,
            progress: Callable[[str], None] | None = None) -> Result:
    """``stagecraft execute PLAN TARGETS``: remove the targets (``Result``, also written to
    ``workdir/result.json``). ``backend``: a ``Backend`` (for example
    ``execute.backends.sim.SimBackend(workspace)`` to act on a live simulation), a function that
    makes one, or None for ``config.backend`` built as the CLI builds it. Raises ``Refused``
    (a ``BadInput``) before any motion when a target is unsafe and not skipped."""
    from stagecraft_cli.execute.config import load_robot_config
    from stagecraft_cli.execute.motion import Planner
    from stagecraft_cli.execute.run import (
        BACKENDS,
        ExecuteOptions,
        load_inputs,
        make_backend,
    )
    from stagecraft_cli.execute.run import execute as execute_stage
    from stagecraft_cli.util.atomic import write_text

    cfg = config or StageConfig()
    wd = Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    plan_path = _plan_file(plan, wd)
    targets_path = _targets_file(targets, wd)
    robot = load_robot_config(cfg.robot)
    inp = load_inputs(plan_path, targets_path)
    skip = set(cfg.skip)
    unknown = sorted(skip - set(inp.remove) - {t.name for t in inp.targets.objects})
    if unknown:
        raise BadInput(f"--skip names objects the plan does not remove: {', '.join(unknown)}")
    scene_ref = None
    if backend is None:
        if cfg.backend not in BACKENDS:
            raise BadInput(f"--backend {cfg.backend!r}: use {', '.join(BACKENDS)}")
        be, scene_ref = make_backend(cfg.backend, scene=scene, targets=inp.targets,
                                     log_fps=cfg.log_fps)
    elif callable(backend) and not hasattr(backend, "remove"):
        be = backend()
    else:
        be = backend
    opts = ExecuteOptions(skip=skip, skip_unsafe=cfg.skip_unsafe,
                          log_path=(wd / "execute.mcap") if cfg.log else None,
                          log_frames=cfg.log_frames, log_fps=cfg.log_fps, force=True,
                          scene_ref=scene_ref)
    result = execute_stage(inp, robot, be, opts, planner=Planner(robot), progress=progress)
    write_text(wd / "result.json", result.dump_json())
    return result


# ---------------------------------------------------------------------------- the wrapper
@dataclass
class StagedRun(Generic[R]):
    """What ``prepare_and_run`` hands back: the rollout's own result, and how the scene was
    staged for it."""

    result: R
    plan: Plan
    targets: Targets
    removal: Result
    scene: Path
    workdir: Path
    success: bool | None = None  # the rollout's outcome, when known
    episode: Episode | None = None  # the episode added to the buffer, if any
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def removed(self) -> list[str]:
        """Objects actually taken away (status ``removed``)."""
        return [o.name for o in self.removal.objects if o.status == ObjectStatus.removed]


def default_outcome(result: Any) -> bool | None:
    """A rollout's success: the result itself when it is a bool, else its ``success``
    attribute or key, else unknown (None)."""
    if isinstance(result, bool):
        return result
    v = result.get("success") if isinstance(result, dict) else getattr(result, "success", None)
    return v if isinstance(v, bool) else None


Capture = Callable[[Path], Any]
"""``capture_scene(path)``: capture the scene now as ``path`` (``now.png`` with its
``now.snapshot.json``) and return None, or return where it wrote instead."""


class StageCraft:
    """Stage the scene before each rollout of a policy.

    ``StageCraft(buffer, config).prepare_and_run(capture_scene, rollout)``: capture the scene,
    reason about it with the buffer, ground the objects to remove, remove them, then call
    ``rollout()`` and hand back its result with the plan and the removal results
    (``StagedRun``). With ``grow=True`` each rollout whose outcome is known joins the buffer as
    an episode (the scene as the policy found it, after the removals), so the next plan learns
    from it.
    """

    def __init__(self, buffer: Buffer | str | Path | Sequence[Episode],
                 config: StageConfig | None = None, *, workdir: str | Path = "stagecraft-runs",
                 grow: bool = False):
        self.buffer = _as_buffer(buffer)
        self.config = config or StageConfig()
        self.workdir = Path(workdir)
        self.grow = grow
        self.runs = 0

    def _run_dir(self) -> Path:
        self.workdir.mkdir(parents=True, exist_ok=True)
        while True:
            self.runs += 1
            d = self.workdir / f"run-{self.runs:04d}"
            if not d.exists():
                d.mkdir()
                return d

    def prepare(self, capture_scene: Capture, *, backend: Any = None
                ) -> tuple[Plan, Targets, Result, Path, Path, dict[str, float]]:
        """Capture, reason, ground and remove; (plan, targets, removal, scene, workdir,
        seconds per stage)."""
        wd = self._run_dir()
        t0 = time.perf_counter()
        scene = _captured(capture_scene, wd / "now.png")
        t1 = time.perf_counter()
        plan = reason(self.buffer, scene, self.config)
        t2 = time.perf_counter()
        targets = ground(plan, scene, self.config, workdir=wd)
        t3 = time.perf_counter()
        removal = execute(plan, targets, self.config, workdir=wd, backend=backend, scene=scene)
        t4 = time.perf_counter()
        times = {"capture_s": t1 - t0, "reason_s": t2 - t1, "ground_s": t3 - t2,
                 "execute_s": t4 - t3}
        return plan, targets, removal, scene, wd, {k: round(v, 3) for k, v in times.items()}

    def prepare_and_run(self, capture_scene: Capture, rollout: Callable[..., R], *args: Any,
                        backend: Any = None,
                        outcome: Callable[[R], bool | None] = default_outcome,
                        **kwargs: Any) -> StagedRun[R]:
        """Stage the scene, then ``rollout(*args, **kwargs)``. ``backend`` removes the objects
        (see ``execute``); ``outcome`` reads the rollout's success from its result."""
        plan, targets, removal, scene, wd, times = self.prepare(capture_scene, backend=backend)
        first = None
        if self.grow:  # the scene as the policy finds it, before it moves
            first = _captured(capture_scene, wd / "staged.png")
        t0 = time.perf_counter()
        result = rollout(*args, **kwargs)
        times["rollout_s"] = round(time.perf_counter() - t0, 3)
        run = StagedRun(result=result, plan=plan, targets=targets, removal=removal, scene=scene,
                        workdir=wd, success=outcome(result), timings=times)
        if self.grow and run.success is not None and first is not None:
            run.episode = self.buffer.add(staged_episode(run, first, f"staged-{wd.name}"))
        return run

    def staged(self, capture_scene: Capture, *, backend: Any = None,
               outcome: Callable[[Any], bool | None] = default_outcome
               ) -> Callable[[Callable[..., R]], Callable[..., StagedRun[R]]]:
        """Decorator: ``@sc.staged(capture)`` on a rollout function makes each call stage the
        scene first and return a ``StagedRun``."""
        def wrap(fn: Callable[..., R]) -> Callable[..., StagedRun[R]]:
            @functools.wraps(fn)
            def run(*args: Any, **kwargs: Any) -> StagedRun[R]:
                return self.prepare_and_run(capture_scene, fn, *args, backend=backend,
                                            outcome=outcome, **kwargs)
            return run
        return wrap


def _captured(capture: Capture, path: Path) -> Path:
    got = capture(path)
    p = Path(got) if isinstance(got, str | Path) else path
    if not p.exists():
        raise BadInput("capture_scene wrote no scene here", path=p)
    return p


_ID_BAD = re.compile(r"[^A-Za-z0-9._-]")


def staged_episode(run: StagedRun[Any], first_frame: Path, episode_id: str) -> Episode:
    """The episode a staged rollout adds to the buffer: the scene after the removals (its first
    frame: ``first_frame``, a capture), the objects left in it (the plan's scene minus what was
    removed), and the rollout's outcome as its label."""
    from stagecraft_cli.episodes.model import SourceRef
    from stagecraft_cli.episodes.snapshot import SUFFIX, load_snapshot, read_rgb, sidecar_for

    if run.success is None:
        raise BadInput("the rollout's outcome is unknown: it cannot join the buffer")
    removed = set(run.removed)
    left = [n for n in run.plan.scene.objects if n not in removed]
    desc = {r.name: r.description for r in run.plan.remove}
    inv = Inventory(objects=[InventoryObject(name=n, description=desc.get(n)) for n in left],
                    source=f"{LABEL_SOURCE}:plan-minus-removed")
    frames: dict[str, Any] = {}
    calib = {}
    side = first_frame if first_frame.name.endswith(SUFFIX) else sidecar_for(first_frame)
    if side.is_file():
        snap, base = load_snapshot(side)
        for c, cam in snap.cameras.items():
            frames[c] = read_rgb(base / cam.rgb)
            if cam.calibration is not None:
                calib[c] = cam.calibration
    else:
        frames["main"] = read_rgb(first_frame)
    outcome = Outcome.success if run.success else Outcome.failure
    return Episode(id=_ID_BAD.sub("_", episode_id), task=run.plan.task or "", fps=1.0,
                   length=1, cameras=list(frames), calibration=calib,
                   label=Label(outcome=outcome, source=LABEL_SOURCE), inventory=inv,
                   source=SourceRef(format="stagecraft-api", path=str(run.workdir)),
                   metadata={"removed": sorted(removed), "plan": str(run.workdir / "plan.json")},
                   access=_Frames(frames))
