"""The ``execute`` stage: plan.json + targets.json -> safety checks -> primitives on a backend ->
``Result`` (result.json), an MCAP log of the motion and, on request, the planned trajectories.

Order of work: read and cross-check the inputs; plan every removal from the home pose and check
it (workspace, table, reach along every path, task relevance); refuse the run if anything is
unsafe and not skipped; only then start the backend. During the run each removal is planned
again from the arm's actual joints, so a failed pick (the arm is somewhere else) never ends the
run.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from stagecraft_cli import __version__
from stagecraft_cli.errors import BadInput
from stagecraft_cli.execute.backends.base import Attempt, Backend, MotionLog
from stagecraft_cli.execute.config import RobotConfig
from stagecraft_cli.execute.motion import GraspSpec, Planner, RemovalPlan, Unreachable
from stagecraft_cli.execute.result import (
    CheckRecord,
    ObjectResult,
    ObjectStatus,
    Result,
    ResultInputs,
    Summary,
)
from stagecraft_cli.ground.targets import FileRef, Status, Target, Targets
from stagecraft_cli.util.digest import bytes_digest, file_digest

BACKENDS = ("sim", "dry-run", "human")


class Refused(BadInput):
    """The run is refused before any motion; ``problems``: object -> reasons."""

    def __init__(self, problems: dict[str, list[str]], hint: str):
        self.problems = problems
        lines = "; ".join(f"{n}: {', '.join(r)}" for n, r in problems.items())
        super().__init__(f"refused, nothing moved: {lines}. {hint}")


@dataclass
class Inputs:
    plan: dict
    plan_ref: FileRef
    targets: Targets
    targets_ref: FileRef
    remove: list[str]
    descriptions: dict[str, str]
    task_relevant: set[str]


def _read(path: str | Path, what: str) -> bytes:
    import sys

    if str(path) == "-":
        return sys.stdin.buffer.read()
    p = Path(path)
    if not p.is_file():
        raise BadInput(f"{what} not found", path=p)
    return p.read_bytes()


def load_inputs(plan_path: str | Path, targets_path: str | Path, *,
                allow_other_plan: bool = False) -> Inputs:
    """Read plan.json and targets.json and check that the targets were made from this plan."""
    from stagecraft_cli.ground.plan_input import plan_info

    raw_plan = _read(plan_path, "plan")
    try:
        plan = json.loads(raw_plan)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BadInput(f"plan is not JSON ({e})", path=plan_path) from None
    info = plan_info(plan)  # raises BadInput on a non-plan
    raw_t = _read(targets_path, "targets")
    try:
        targets = Targets.model_validate_json(raw_t)
    except ValueError as e:
        raise BadInput(f"not a valid targets.json ({str(e).splitlines()[0]})",
                       path=targets_path) from None
    plan_ref = FileRef(path=str(plan_path), digest=bytes_digest(raw_plan))
    if targets.inputs.plan.digest != plan_ref.digest and not allow_other_plan:
        raise BadInput(f"the targets were grounded for another plan ({targets.inputs.plan.path}, "
                       f"{targets.inputs.plan.digest[:19]}...; this plan is "
                       f"{plan_ref.digest[:19]}...): run `stagecraft ground` on this plan, or "
                       "pass --allow-other-plan", path=targets_path)
    relevant = {k["name"] for k in plan.get("keep", []) if isinstance(k, dict)
                and k.get("task_relevant")}
    descriptions = {q.name: q.description for q in info.queries if q.description}
    return Inputs(plan, plan_ref, targets, FileRef(path=str(targets_path),
                                                   digest=bytes_digest(raw_t)),
                  [q.name for q in info.queries], descriptions, relevant)


def grasp_spec(t: Target) -> GraspSpec:
    assert t.grasp is not None
    height = t.extent.height if t.extent is not None else t.grasp.position[2]
    radius = max(t.extent.length, t.extent.width) / 2 if t.extent is not None else 0.0
    return GraspSpec(t.name, tuple(t.grasp.position),
                     t.grasp.yaw if t.grasp.yaw_defined else None, float(height), float(radius))


def scene_points(targets: Targets, config: RobotConfig, *, step: int = 2) -> np.ndarray | None:
    """The scene the targets were grounded in, as base-frame points (N, 3) above the table
    and inside the workspace (every object, kept ones included), from the snapshot's depth
    images that have a camera pose; every ``step``-th pixel. None when there is no snapshot or
    no posed depth (then round objects' yaw rests on the other targets alone)."""
    from stagecraft_cli.episodes.snapshot import load_snapshot, read_depth_png

    ref = targets.inputs.snapshot
    if ref is None:
        return None
    try:
        snap, folder = load_snapshot(ref.path)
    except BadInput:
        return None
    ws = config.workspace
    out = []
    for cam in snap.cameras.values():
        c = cam.calibration
        if cam.depth is None or c is None or c.transform() is None:
            continue
        try:
            d = read_depth_png(folder / cam.depth, c.depth_scale or 0.001)[::step, ::step]
        except BadInput:
            continue
        v, u = np.nonzero(d > 0)
        z = d[v, u].astype(np.float64)
        pc = np.stack([(u * step - c.cx) / c.fx * z, (v * step - c.cy) / c.fy * z, z], axis=1)
        T = c.transform()
        p = pc @ T[:3, :3].T + T[:3, 3]
        keep = ((p[:, 2] > ws.table_z + 0.004)
                & (p[:, 2] < ws.table_z + ws.max_object_height + 0.05)
                & (p[:, 0] >= ws.x[0] - 0.1) & (p[:, 0] <= ws.x[1] + 0.1)
                & (p[:, 1] >= ws.y[0] - 0.1) & (p[:, 1] <= ws.y[1] + 0.1))
        out.append(p[keep])
    return np.concatenate(out) if out else None


def _obstacles(points: np.ndarray | None, at: tuple[float, float], gone: list[Check]
               ) -> np.ndarray | None:
    """Scene points near ``at``, less those of targets removed before (they are gone now)."""
    if points is None:
        return None
    p = points[np.hypot(points[:, 0] - at[0], points[:, 1] - at[1]) < 0.15]
    for c in gone:
        t = c.target
        if t is None or t.grasp is None:
            continue
        r = (max(t.extent.length, t.extent.width) / 2 if t.extent is not None else 0.03) + 0.01
        gx, gy = t.grasp.position[0], t.grasp.position[1]
        p = p[np.hypot(p[:, 0] - gx, p[:, 1] - gy) > r]
    return p


@dataclass
class Check:
    """Safety verdict of one object before any motion."""

    name: str
    target: Target | None
    problems: list[str] = field(default_factory=list)
    unremovable: str | None = None  # not found / no depth: nothing to pick
    plan: RemovalPlan | None = None


def check_targets(inp: Inputs, planner: Planner, points: np.ndarray | None = None
                  ) -> list[Check]:
    """Every object of the plan's removals, with its safety problems (none = safe). Each safe
    removal is planned in full, in order, from the previous one's end (home first)."""
    cfg = planner.config
    ws = cfg.workspace
    by_name = {t.name: t for t in inp.targets.objects}
    checks: list[Check] = []
    for name in inp.remove:
        checks.append(Check(name, by_name.get(name)))
    for t in inp.targets.objects:
        if t.name not in inp.remove:
            checks.append(Check(t.name, t, ["has a target but the plan does not remove it"]))
    checks = order_checks(checks)
    q = planner.home_q.copy()
    for i, c in enumerate(checks):
        t = c.target
        if c.name in inp.task_relevant:
            c.problems.append("the plan marks it task-relevant")
        if t is None:
            c.unremovable = "no target for it in targets.json"
            continue
        if t.status in (Status.not_found, Status.no_depth) or t.grasp is None:
            c.unremovable = f"ground: {t.status.value}" + (f" ({t.reason})" if t.reason else "")
            continue
        if t.status == Status.ambiguous:
            c.problems.append(f"ambiguous detection ({t.reason or 'several candidates'})")
        x, y, z = t.grasp.position
        if not (all(math.isfinite(v) for v in (x, y, z))):
            c.problems.append("its position is not finite")
            continue
        if z < ws.table_z - 0.005:
            c.problems.append(f"below the table (top at z {z:+.3f} m, table at {ws.table_z:+.3f})")
        out = []
        for axis, v, (lo, hi) in (("x", x, ws.x), ("y", y, ws.y), ("z", z, ws.z)):
            if not lo <= v <= hi:
                out.append(f"{axis} {v:+.3f} m not in [{lo:+.2f}, {hi:+.2f}]")
        if math.hypot(x, y) > ws.max_reach:
            out.append(f"{math.hypot(x, y):.3f} m from the base axis (max {ws.max_reach:.2f})")
        if out:
            c.problems.append("outside the workspace: " + "; ".join(out))
        h = t.extent.height if t.extent else None
        if h is not None and h > ws.max_object_height:
            c.problems.append(f"{h:.2f} m tall, more than the {ws.max_object_height:.2f} m the "
                              "configuration allows")
        if c.problems:
            continue
        try:
            c.plan = planner.removal(q, grasp_spec(t), others_top=_top(checks[i + 1:]),
                                     neighbours=_neighbours(checks[i + 1:]),
                                     obstacles=_obstacles(points, (x, y),
                                                          [d for d in checks[:i] if d.plan]))
            q = c.plan.q_end
        except Unreachable as e:
            c.problems.append(f"unreachable: {e}")
    return checks


def order_checks(checks: list[Check]) -> list[Check]:
    """Tallest first: a tall object is what the arm would strike reaching for its neighbours
    (ties and objects without a target keep the plan's order)."""
    def top(c: Check) -> float:
        t = c.target
        return -(t.grasp.position[2] if t is not None and t.grasp is not None else -1.0)

    return sorted(checks, key=top)


def _top(rest: list[Check]) -> float:
    """Highest top of the targets still on the table after this one (it is carried over them)."""
    return max((c.target.grasp.position[2] for c in rest
                if c.target is not None and c.target.grasp is not None), default=0.0)


def _neighbours(rest: list[Check]) -> list[tuple[float, float, float]]:
    """(x, y, top) of the targets still on the table."""
    return [tuple(c.target.grasp.position[:3]) for c in rest
            if c.target is not None and c.target.grasp is not None]


class McapMotionLog(MotionLog):
    """Joint states, commands and camera frames into one MCAP file (Foxglove schemas), through
    ``episodes.mcap_episode.McapEpisodeWriter``."""

    def __init__(self, path: Path, joint_names, *, fps: float, frames: bool, task: str = "",
                 metadata: dict | None = None, force: bool = False):
        from stagecraft_cli.episodes.mcap_episode import McapEpisodeWriter

        self.path = path
        self._frames = frames
        self._writer = None
        self._args = dict(force=force, episode_id=path.stem.replace(" ", "_") or "execute",
                          task=task, fps=fps, metadata=metadata or {},
                          state_names=[*joint_names, "gripper_width"],
                          action_names=[f"{n}.target" for n in joint_names] +
                          ["gripper_width.target"])
        self._factory = McapEpisodeWriter
        self._t0: float | None = None
        self.samples = 0

    @property
    def wants_frames(self) -> bool:
        return self._frames

    def sample(self, t, q, gripper, target_q, target_gripper, frames=None) -> None:
        if self._writer is None:
            calib = {c: f.calibration for c, f in (frames or {}).items()}
            self._writer = self._factory(self.path, calibration=calib, **self._args)
            self._t0 = t
        images = {c: f.rgb for c, f in (frames or {}).items()}
        depth = {c: f.depth for c, f in (frames or {}).items() if f.depth is not None}
        self._writer.write_frame(max(float(t - self._t0), 0.0), images=images, depth=depth,
                                 state=np.concatenate([q, [gripper]]),
                                 action=np.concatenate([target_q, [target_gripper]]))
        self.samples += 1

    def close(self, metadata: dict | None = None) -> Path | None:
        if self._writer is None:
            return None
        return self._writer.finish(metadata=metadata)

    def abort(self) -> None:
        if self._writer is not None:
            self._writer.abort()


class _Thinned(MotionLog):
    """Pass every ``k``-th sample on (dry-run plans tick at 50 Hz; the log keeps ``fps``)."""

    def __init__(self, inner: MotionLog, k: int):
        self.inner, self.k, self.n = inner, max(k, 1), 0

    @property
    def wants_frames(self) -> bool:
        return self.inner.wants_frames

    def sample(self, *a, **kw) -> None:
        if self.n % self.k == 0:
            self.inner.sample(*a, **kw)
        self.n += 1


@dataclass
class ExecuteOptions:
    skip: set[str] = field(default_factory=set)
    skip_unsafe: bool = False
    allow_other_plan: bool = False
    log_path: Path | None = None
    log_frames: bool = True
    log_fps: float = 10.0
    trajectory_path: Path | None = None
    force: bool = False
    scene_ref: FileRef | None = None


def _ms(t0: float) -> float:
    return round(time.perf_counter() - t0, 4)


def execute(inp: Inputs, config: RobotConfig, backend: Backend, opts: ExecuteOptions,
            *, planner: Planner | None = None, progress=None) -> Result:
    """Check, then run every removal on ``backend``. Raises ``Refused`` before any motion when
    an object is unsafe and not skipped. Never raises for a failed removal."""
    t_start = time.perf_counter()
    planner = planner or Planner(config)
    say = progress or (lambda _m: None)
    points = scene_points(inp.targets, config)
    checks = check_targets(inp, planner, points)
    unsafe = {c.name: c.problems for c in checks
              if c.problems and not (opts.skip_unsafe or c.name in opts.skip)}
    if unsafe:
        raise Refused(unsafe, "Fix the inputs, or skip objects with --skip NAME or "
                      "--skip-unsafe.")
    planning_s = _ms(t_start)
    results: list[ObjectResult] = []
    runnable: list[Check] = []
    for c in checks:  # in execution order (order_checks)
        t = c.target
        base = dict(name=c.name, description=inp.descriptions.get(c.name) or
                    (t.description if t else None),
                    target=tuple(t.grasp.position) if t is not None and t.grasp else None)
        if c.name in opts.skip:
            results.append(ObjectResult(status=ObjectStatus.skipped, reason="skipped on request",
                                        phase="safety", safety=c.problems, **base))
        elif c.problems:
            results.append(ObjectResult(status=ObjectStatus.skipped, phase="safety",
                                        reason="unsafe: " + "; ".join(c.problems),
                                        safety=c.problems, **base))
        elif c.unremovable:
            results.append(ObjectResult(status=ObjectStatus.skipped, phase="ground",
                                        reason=c.unremovable, **base))
        else:
            results.append(ObjectResult(status=ObjectStatus.planned, **base))
            runnable.append(c)
    log: MotionLog = MotionLog()
    mcap_log = None
    if opts.log_path is not None:
        mcap_log = McapMotionLog(Path(opts.log_path), planner.kin.arm_joints, fps=opts.log_fps,
                                 frames=opts.log_frames and backend.moves_robot,
                                 task=str(inp.plan.get("task") or ""), force=opts.force,
                                 metadata={"stage": "execute", "backend": backend.name})
        log = mcap_log
        if not backend.moves_robot:
            log = _Thinned(mcap_log, int(round(1.0 / (opts.log_fps * planner.dt))))
    trajectory: dict[str, Any] = {"joint_names": list(planner.kin.arm_joints),
                                  "dt_s": planner.dt, "objects": [], "home": None}
    by_name = {r.name: r for r in results}
    backend_info: dict[str, Any] = {}
    try:
        backend.start(planner, log)
        n = len(runnable)
        for i, c in enumerate(runnable, 1):
            r = by_name[c.name]
            r.started_at = datetime.now(UTC)
            w0 = time.perf_counter()
            say(f"[{i}/{n}] {c.name}")
            present = backend.present(c.name)
            if present is False:
                r.status, r.reason, r.phase = ObjectStatus.skipped, "already gone: the scene " \
                    "no longer has it on the table", "check"
                r.wall_time_s = _ms(w0)
                continue
            heights = backend.bin_heights(planner.drop_cells, planner.config.bin.drop_margin)
            try:
                plan = planner.removal(backend.joint_positions(), grasp_spec(c.target),
                                       drop_xy=planner.next_drop(heights),
                                       others_top=_top(runnable[i:]),
                                       neighbours=_neighbours(runnable[i:]),
                                       obstacles=_obstacles(
                                           points, c.target.grasp.position[:2],
                                           [d for d in runnable[:i - 1]
                                            if by_name[d.name].status == ObjectStatus.removed]))
            except Unreachable as e:
                r.status, r.reason, r.phase = ObjectStatus.failed, f"unreachable from the " \
                    f"arm's pose now: {e}", "plan"
                r.wall_time_s = _ms(w0)
                continue
            plan.info = {"description": r.description, "pixel": c.target.pixel, "index": i,
                         "count": n}
            trajectory["objects"].append(plan.to_json(planner.dt))
            try:
                a = backend.remove(plan, planner)
            except Unreachable as e:  # a backend that plans on its own
                a = Attempt("failed", f"unreachable: {e}", "plan")
            r.status = ObjectStatus(a.status)
            r.reason, r.phase = a.reason, a.phase
            r.grasp_z, r.drop = round(plan.grasp_z, 4), tuple(round(v, 4) for v in plan.drop)
            r.checks = {k: CheckRecord(ok=v.ok, detail=v.detail, evidence=v.evidence)
                        for k, v in a.checks.items()}
            r.robot_time_s = a.sim_time_s
            r.wall_time_s = _ms(w0)
            say(f"[{i}/{n}] {c.name}: {r.status.value}" + (f" ({r.reason})" if r.reason
                                                           and r.status != "removed" else ""))
        if backend.moves_robot or backend.name == "dry-run":
            q = backend.joint_positions()
            trajectory["home"] = planner.home(q).to_json(planner.dt)
            backend.go_home(planner)
    except BaseException:
        if mcap_log is not None:
            mcap_log.abort()
        backend_info = backend.finish()
        raise
    backend_info = backend.finish()
    log_path = None
    if mcap_log is not None:
        done = mcap_log.close({"objects": {r.name: r.status.value for r in results}})
        log_path = str(done) if done else None
    traj_path = None
    if opts.trajectory_path is not None:
        from stagecraft_cli.util.atomic import write_json

        write_json(opts.trajectory_path, trajectory)
        traj_path = str(opts.trajectory_path)
    counts = {s.value: sum(r.status == s for r in results) for s in ObjectStatus}
    inputs = ResultInputs(plan=inp.plan_ref, targets=inp.targets_ref, scene=opts.scene_ref,
                          robot=FileRef(path=config.path or config.name,
                                        digest=config.digest or ""))
    return Result(tool_version=__version__, backend=backend.name, robot=config.name,
                  inputs=inputs, objects=results, summary=Summary(**counts), log=log_path,
                  trajectory=traj_path, wall_time_s=_ms(t_start), planning_time_s=planning_s,
                  backend_info=backend_info)


def make_backend(kind: str, *, scene: str | Path | None, targets: Targets,
                 log_cameras=("front", "wrist"), log_fps: float = 10.0
                 ) -> tuple[Backend, FileRef | None]:
    """The backend for ``--backend`` and the scene reference it was built from."""
    if kind == "dry-run":
        from stagecraft_cli.execute.backends.dryrun import DryRunBackend

        return DryRunBackend(), None
    if kind == "human":
        from stagecraft_cli.execute.backends.human import HumanBackend

        return HumanBackend(), None
    if kind != "sim":
        raise BadInput(f"unknown backend {kind!r} (use {', '.join(BACKENDS)})")
    from stagecraft_cli.execute.backends.sim import SimBackend

    snap = targets.inputs.snapshot
    if scene is None:
        if snap is None:
            raise BadInput("--backend sim needs the scene's snapshot: targets.json names none; "
                           "pass --scene now.snapshot.json")
        scene = snap.path
    from stagecraft_cli.episodes.snapshot import SUFFIX, sidecar_for

    p = Path(scene)
    js = p if p.name.endswith(SUFFIX) else sidecar_for(p)
    if not js.is_file():
        raise BadInput("snapshot not found", path=js)
    ref = FileRef(path=str(js), digest=file_digest(js))
    if snap is not None and snap.digest != ref.digest:
        raise BadInput(f"the targets were grounded in another scene (targets.json records "
                       f"{snap.path}, {snap.digest[:19]}...; this snapshot is "
                       f"{ref.digest[:19]}...)", path=js)
    return SimBackend.from_snapshot(js, log_cameras=log_cameras, log_fps=log_fps), ref
