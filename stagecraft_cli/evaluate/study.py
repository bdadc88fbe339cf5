"""The paper's simulation study on our simulator (``stagecraft eval``).

For a policy and a task: an in-context buffer over the presets ``Zero``, ``One``, ``Two`` (M
episodes each, measured outcomes, ground-truth inventories), then N evaluation scenes of
``Three``, each run under every condition from the same seeded initial state:

- ``none``: the policy on the scene as it is;
- ``stagecraft``: ``reason`` (the solver on the buffer's inventories and the snapshot's),
  ``ground`` (``sim`` detector on the snapshot), ``execute`` (``sim`` backend on the live scene),
  then the policy; with several in-context sizes, one such condition per size;
- ``all``: the same pipeline with a plan that removes every distractor;
- ``vlm`` / ``naive`` (only with a model): ``reason --mode vlm|naive`` instead of the solver;
- the ``oracle``: the policy after removing each subset of the distractors by hand (teleported
  into the bin; the scene is deterministic, so one rollout per subset decides it), giving the
  truly minimal sufficient removal sets of that scene.

Every stage is the library function its CLI command calls (``reason.run.reason``,
``ground.run.ground``, ``execute.run.execute``); files of every intervention are kept under
``<out>/scenes/`` for audit.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stagecraft_cli import __version__
from stagecraft_cli.errors import BadInput

BUFFER_PRESETS = ("Zero", "One", "Two")
POLICY_MAX_TIME = 16.0


@dataclass
class StudyConfig:
    task: str = "red_cup"
    policy: str = "weak"
    episodes: int = 10  # M per buffer preset
    scenes: int = 30  # N evaluation scenes
    buffer_presets: tuple[str, ...] = BUFFER_PRESETS
    eval_preset: str = "Three"
    buffer_seed: int = 0
    eval_seed: int = 100_000
    ic_sizes: tuple[int, ...] = ()  # in-context sizes to compare (episodes per preset)
    tolerances: tuple[float, ...] = ()  # also the solver with Rule(tolerance=t), M episodes
    oracle: bool = True
    oracle_max_distractors: int = 4
    all_condition: bool = True
    model: str | None = None  # enables vlm and naive
    robot: str | None = None
    grasp_mode: str = "weld"
    workers: int = 1


# ---------------------------------------------------------------------------- policy rollouts
def run_policy(ws, policy: str, max_time: float = POLICY_MAX_TIME) -> bool:
    """Run a scripted policy on a live workspace (as ``sim.rollout.run_episode`` does on a
    fresh one, without recording) and return the measured success."""
    from stagecraft_cli.sim.policies import PERCEPTION_SIZE, make_policy
    from stagecraft_cli.sim.workspace import CONTROL_DT

    pol = make_policy(policy, ws.task.name)
    first = ws.observe(cameras=("front",), width=PERCEPTION_SIZE[0], height=PERCEPTION_SIZE[1])
    pol.reset(first)
    t_end = ws.time + max_time
    end_tick = None
    tick = 0
    while ws.time < t_end:
        if end_tick is None:
            a = pol.act(ws.observe(cameras=()))
            if a is None:
                end_tick = tick
            else:
                ws.set_arm_targets(a[0])
                ws.set_gripper(a[1])
        if end_tick is not None and tick - end_tick >= int(0.5 / CONTROL_DT):
            break
        ws.step()
        tick += 1
    return bool(ws.success())


# ---------------------------------------------------------------------------- buffer
@dataclass
class BufferEpisode:
    id: str
    preset: str
    objects: list[str]
    seed: int
    success: bool
    index: int  # position within its preset


def _buffer_job(args) -> dict:
    task, preset, distractors, seed, policy, grasp_mode, j = args
    from stagecraft_cli.sim.rollout import run_episode

    r = run_episode(task, list(distractors), seed, policy, record=False, grasp_mode=grasp_mode,
                    max_time=POLICY_MAX_TIME)
    return asdict(BufferEpisode(f"{preset}-seed{seed:05d}", preset, list(r.info["objects"]),
                                seed, bool(r.success), j))


def record_buffer(cfg: StudyConfig, episodes: int, pool=None) -> list[BufferEpisode]:
    from stagecraft_cli.sim.catalog import get_task, resolve_preset

    t = get_task(cfg.task)
    jobs = []
    for k, p in enumerate(cfg.buffer_presets):
        objs = resolve_preset(t, p)
        for j in range(episodes):
            jobs.append((cfg.task, p, objs, cfg.buffer_seed + 1000 * k + j, cfg.policy,
                         cfg.grasp_mode, j))
    rows = pool.map(_buffer_job, jobs) if pool else [_buffer_job(j) for j in jobs]
    return [BufferEpisode(**r) for r in rows]


class _FirstFrames:
    """In-memory frame access for buffer episodes (only their first frame exists)."""

    def __init__(self, frames: dict[str, np.ndarray]):
        self.frames = frames

    def frame(self, camera: str, index: int) -> np.ndarray:
        return self.frames[camera]

    def depth(self, camera: str, index: int):
        return None


def as_episodes(buffer: list[BufferEpisode], task: str, *, with_frames: bool = False,
                grasp_mode: str = "weld") -> list:
    """Buffer episodes as the episode model ``reason`` reads (labels = measured outcomes,
    inventories = ground truth)."""
    from stagecraft_cli.episodes.model import Episode, Inventory, Label, Outcome, SourceRef
    from stagecraft_cli.sim.catalog import get_object, get_task

    t = get_task(task)
    out = []
    for b in buffer:
        access, cams = None, []
        if with_frames:
            from stagecraft_cli.sim.workspace import Workspace

            distractors = [o for o in b.objects if o not in t.task_objects]
            with Workspace(t, distractors, b.seed, grasp_mode=grasp_mode) as ws:
                cams = ["front", "wrist"]
                access = _FirstFrames({c: ws.render(c, 256, 192, depth=False).rgb
                                       for c in cams})
        inv = Inventory.from_names(b.objects, "sim")
        for o in inv.objects:
            o.description = get_object(o.name).description
        out.append(Episode(id=b.id, task=t.instruction, fps=10.0, length=1, cameras=cams,
                           label=Label(outcome=Outcome.success if b.success else
                                       Outcome.failure, source="sim"),
                           inventory=inv, source=SourceRef(format="sim", path="eval-buffer"),
                           access=access))
    return out


# ---------------------------------------------------------------------------- one scene
def _plan_for(episodes, snapshot_png: Path, mode: str, model, *, tolerance: float = 0.0
              ) -> Any:
    from stagecraft_cli.reason.run import ReasonOptions, load_scene, reason
    from stagecraft_cli.reason.sets import Rule

    scene = load_scene(str(snapshot_png), None)
    return reason(episodes, scene, ReasonOptions(mode=mode, rule=Rule(tolerance=tolerance)),
                  model=model)


def intervene(ws, plan, scene_png: Path, workdir: Path, robot_cfg, *, log: bool = False
              ) -> dict:
    """plan (a ``Plan``) -> plan.json -> ground (in ``scene_png``, the snapshot of ``ws``) ->
    targets.json -> execute on ``ws``.
    Returns what happened, with the stage times."""
    from stagecraft_cli.execute.backends.sim import SimBackend
    from stagecraft_cli.execute.run import ExecuteOptions, execute, load_inputs
    from stagecraft_cli.ground.run import ground
    from stagecraft_cli.util.atomic import write_json, write_text

    workdir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    write_json(workdir / "plan.json", plan.to_json())
    g = ground(workdir / "plan.json", scene_png, detector="sim")
    write_text(workdir / "targets.json", g.targets.dump_json())
    t1 = time.perf_counter()
    inp = load_inputs(workdir / "plan.json", workdir / "targets.json")
    res = execute(inp, robot_cfg, SimBackend(ws), ExecuteOptions(
        skip_unsafe=True, log_path=(workdir / "execute.mcap") if log else None, force=True))
    write_text(workdir / "result.json", res.dump_json())
    t2 = time.perf_counter()
    return {"remove": [r.name for r in plan.remove],
            "removed": [o.name for o in res.objects if o.status == "removed"],
            "failed": [o.name for o in res.objects if o.status == "failed"],
            "skipped": [o.name for o in res.objects if o.status == "skipped"],
            "ground_found": g.targets.summary.found,
            "ground_s": round(t1 - t0, 3), "execute_s": round(t2 - t1, 3),
            "robot_s": res.backend_info.get("sim_time_s")}


def _scene_job(args) -> dict:
    (cfg_d, seed, index, buffers, out_dir) = args
    cfg = StudyConfig(**cfg_d)
    from stagecraft_cli.execute.config import load_robot_config
    from stagecraft_cli.sim.catalog import get_task, resolve_preset
    from stagecraft_cli.sim.workspace import Workspace

    task = get_task(cfg.task)
    distractors = list(resolve_preset(task, cfg.eval_preset))
    robot = load_robot_config(cfg.robot)
    sdir = Path(out_dir) / "scenes" / f"{cfg.policy}-{index:03d}"
    sdir.mkdir(parents=True, exist_ok=True)

    def fresh():
        return Workspace(task, distractors, seed, grasp_mode=cfg.grasp_mode)

    row: dict[str, Any] = {"seed": seed, "index": index, "distractors": distractors,
                           "conditions": {}}
    with fresh() as ws:
        ws.snapshot(sdir / "now.png", width=640, height=480, force=True,
                    metadata={"config": cfg.eval_preset, "source": "sim"})
        row["conditions"]["none"] = {"success": run_policy(ws, cfg.policy), "remove": [],
                                     "removed": [], "intervention_s": 0.0}
    model = None
    if cfg.model:
        from stagecraft_cli.models import make_provider

        model = make_provider(cfg.model)
    cache: dict[tuple[str, ...], dict] = {}

    def run_plan(name: str, plan, reason_s: float) -> None:
        key = tuple(sorted(r.name for r in plan.remove))
        if key in cache:  # the same removals on the same scene: the same deterministic run
            res = dict(cache[key])
            res["reused"] = True
        else:
            with fresh() as ws:
                res = intervene(ws, plan, sdir / "now.png",
                                sdir / name.replace(" ", "_").replace("=", ""), robot)
                res["success"] = run_policy(ws, cfg.policy)
            cache[key] = res
        res = dict(res)
        res["reason_s"] = round(reason_s, 3)
        res["intervention_s"] = round(reason_s + res["ground_s"] + res["execute_s"], 3)
        res["task_relevant_removed"] = sorted(set(res["remove"]) & set(task.task_objects))
        row["conditions"][name] = res

    stagecraft_plan = None
    for label, buf in buffers.items():
        eps = as_episodes([BufferEpisode(**b) for b in buf], cfg.task)
        t0 = time.perf_counter()
        plan = _plan_for(eps, sdir / "now.png", "solver", None)
        run_plan(label, plan, time.perf_counter() - t0)
        stagecraft_plan = stagecraft_plan or plan
    for tol in cfg.tolerances:
        eps = as_episodes([BufferEpisode(**b) for b in buffers["stagecraft"]], cfg.task)
        t0 = time.perf_counter()
        plan = _plan_for(eps, sdir / "now.png", "solver", None, tolerance=tol)
        run_plan(tolerance_label(tol), plan, time.perf_counter() - t0)
    if cfg.all_condition and stagecraft_plan is not None:
        from stagecraft_cli.reason.plan import KeepObject, RemoveObject
        from stagecraft_cli.sim.catalog import get_object

        t0 = time.perf_counter()
        allp = stagecraft_plan.model_copy(update={
            "remove": [RemoveObject(name=n, description=get_object(n).description,
                                    reason="baseline: every distractor") for n in distractors],
            "keep": [KeepObject(name=n, task_relevant=True, reason="task object")
                     for n in task.task_objects],
            "warnings": ["baseline plan: remove every distractor"]})
        run_plan("all", allp, time.perf_counter() - t0)
    if model is not None:
        first = next(iter(buffers.values()))
        eps = as_episodes([BufferEpisode(**b) for b in first], cfg.task, with_frames=True)
        for mode in ("vlm", "naive"):
            t0 = time.perf_counter()
            try:
                plan = _plan_for(eps, sdir / "now.png", mode, model)
            except Exception as e:  # a model error is this condition's failure, not the run's
                row["conditions"][mode] = {"success": False, "error": str(e)[:300],
                                           "remove": [], "removed": [], "intervention_s":
                                           round(time.perf_counter() - t0, 3)}
                continue
            run_plan(mode, plan, time.perf_counter() - t0)
    if cfg.oracle and len(distractors) <= cfg.oracle_max_distractors:
        outcomes = {}
        for k in range(len(distractors) + 1):
            for sub in itertools.combinations(distractors, k):
                with fresh() as ws:
                    for n in sub:
                        ws.teleport_to_bin(n, settle=0.3)
                    outcomes[sub] = run_policy(ws, cfg.policy)
        sizes = [len(s) for s, ok in outcomes.items() if ok]
        best = min(sizes) if sizes else None
        row["oracle"] = {"outcomes": {subset_key(s): ok for s, ok in outcomes.items()},
                         "minimal_size": best,
                         "minimal_sets": [list(s) for s, ok in outcomes.items()
                                          if ok and len(s) == best]}
    return row


# ---------------------------------------------------------------------------- the study
def wilson(k: int, n: int) -> tuple[float, float]:
    from stagecraft_cli.reason.sets import wilson_interval

    return wilson_interval(k, n)


def summarise(rows: list[dict], conditions: list[str]) -> dict[str, dict]:
    out = {}
    for c in conditions:
        rs = [r["conditions"][c] for r in rows if c in r["conditions"]]
        if not rs:
            continue
        n = len(rs)
        k = sum(bool(r.get("success")) for r in rs)
        rem = np.array([len(r.get("remove", [])) for r in rs], float)
        mean = float(rem.mean()) if n else 0.0
        cov = float(rem.std() / mean) if mean > 0 else 0.0
        times = [r.get("intervention_s", 0.0) for r in rs]
        lo, hi = wilson(k, n)
        s = {"n": n, "successes": k, "success_rate": k / n, "ci95": [lo, hi],
             "mean_removals": mean, "removals_cov": cov,
             "task_relevant_removed": sum(len(r.get("task_relevant_removed", [])) for r in rs),
             "failed_removals": sum(len(r.get("failed", [])) for r in rs),
             "mean_intervention_s": float(np.mean(times)),
             "median_intervention_s": float(np.median(times))}
        pairs = [(r["conditions"][c], r["oracle"]) for r in rows
                 if "oracle" in r and c in r["conditions"]]
        if pairs:
            # by the oracle: would these removals (done perfectly) make the policy succeed, and
            # is there no smaller set that would?
            suff = [bool(o["outcomes"].get(subset_key(x.get("remove", [])))) for x, o in pairs]
            minimal = [sv and len(x.get("remove", [])) == o["minimal_size"]
                       for (x, o), sv in zip(pairs, suff, strict=True)]
            s["oracle_sufficient"] = sum(suff) / len(pairs)
            s["oracle_minimal_and_sufficient"] = sum(minimal) / len(pairs)
        out[c] = s
    return out


def subset_key(names) -> str:
    return ",".join(sorted(names)) or "-"


def oracle_summary(rows: list[dict]) -> dict | None:
    rs = [r["oracle"] for r in rows if "oracle" in r]
    if not rs:
        return None
    sizes = [o["minimal_size"] for o in rs]
    ok = [s for s in sizes if s is not None]
    return {"scenes": len(rs), "solvable": len(ok),
            "mean_minimal_removals": float(np.mean(ok)) if ok else None,
            "minimal_size_histogram": {str(k): sizes.count(k) for k in sorted(set(ok))},
            "unsolvable": sizes.count(None)}


def tolerance_label(tol: float) -> str:
    return f"stagecraft tol={tol:g}"


def run_study(cfg: StudyConfig, out_dir: Path, progress=None) -> dict:
    """Run the whole study for one policy; returns the report section (JSON-ready)."""
    say = progress or (lambda _m: None)
    from stagecraft_cli.sim.catalog import get_task, resolve_preset
    from stagecraft_cli.sim.policies import POLICIES

    t = get_task(cfg.task)
    if cfg.policy not in POLICIES:
        raise BadInput(f"unknown policy {cfg.policy!r} (known: {', '.join(POLICIES)})")
    for p in (*cfg.buffer_presets, cfg.eval_preset):
        resolve_preset(t, p)
    if cfg.episodes < 1 or cfg.scenes < 1:
        raise BadInput("--episodes and --scenes must be at least 1")
    sizes = sorted(set(cfg.ic_sizes) | {cfg.episodes})
    t0 = time.perf_counter()
    ctx = mp.get_context("spawn")
    pool = ctx.Pool(cfg.workers) if cfg.workers > 1 else None
    try:
        say(f"{cfg.policy}: recording the in-context buffer ({max(sizes)} episodes x "
            f"{len(cfg.buffer_presets)} presets)")
        buffer = record_buffer(cfg, max(sizes), pool)
        buf_s = time.perf_counter() - t0
        buffers = {}
        for m in sizes:
            label = "stagecraft" if m == cfg.episodes else f"stagecraft M={m}"
            buffers[label] = [asdict(b) for b in buffer if b.index < m]
        say(f"{cfg.policy}: {cfg.scenes} evaluation scenes of {cfg.eval_preset}")
        jobs = [(asdict(cfg), cfg.eval_seed + i, i, buffers, str(out_dir))
                for i in range(cfg.scenes)]
        rows = []
        it = pool.imap(_scene_job, jobs) if pool else map(_scene_job, jobs)
        for i, r in enumerate(it, 1):
            rows.append(r)
            sc = r["conditions"].get("stagecraft", {})
            none_ok = r["conditions"]["none"]["success"]
            say(f"  scene {i}/{cfg.scenes}: none {'ok' if none_ok else 'x'}, stagecraft "
                f"removes {sc.get('remove')} -> {'ok' if sc.get('success') else 'x'}")
    finally:
        if pool:
            pool.close()
            pool.join()
    conds = ["none", *buffers.keys(), *map(tolerance_label, cfg.tolerances)] + \
        (["all"] if cfg.all_condition else []) + \
        (["vlm", "naive"] if cfg.model else [])
    buffer_rates = {}
    for p in cfg.buffer_presets:
        for m in sizes:
            bs = [b for b in buffer if b.preset == p and b.index < m]
            buffer_rates.setdefault(p, {})[str(m)] = {
                "episodes": len(bs), "successes": sum(b.success for b in bs)}
    return {"policy": cfg.policy, "task": cfg.task, "config": asdict(cfg),
            "buffer": buffer_rates, "buffer_s": round(buf_s, 2),
            "conditions": summarise(rows, conds), "oracle": oracle_summary(rows),
            "scenes": rows, "wall_s": round(time.perf_counter() - t0, 2),
            "cpu": os.cpu_count()}


def write_report(sections: list[dict], out_dir: Path) -> dict:
    from stagecraft_cli.util.atomic import write_json

    report = {"schema": {"name": "stagecraft.eval-report", "version": 1},
              "tool_version": __version__, "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                       time.gmtime()),
              "studies": sections}
    write_json(out_dir / "report.json", report)
    return report


def fmt_rate(s: dict) -> str:
    lo, hi = s["ci95"]
    return f"{s['success_rate']:.0%} [{lo:.0%}, {hi:.0%}]"


__all__ = ["StudyConfig", "as_episodes", "intervene", "record_buffer", "run_policy",
           "run_study", "summarise", "write_report"]
