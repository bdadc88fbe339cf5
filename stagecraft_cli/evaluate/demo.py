"""``stagecraft demo``: the whole loop, small and fast, through the same functions as the CLI.

1. ``record``: a small in-context buffer (weak policy, presets Zero/One/Two) as a LeRobot
   dataset (or the sample in ``datasets/`` when it is there);
2. for a few evaluation scenes of ``Three``: a snapshot, the policy on it untouched (before),
   then ``reason`` (solver) -> ``ground`` (sim) -> ``execute`` (sim, MCAP log) -> the policy
   (after);
3. a before/after table. Everything lands in the output folder.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

SAMPLE = Path(__file__).resolve().parents[2] / "datasets" / "red_cup_weak"


@dataclass
class DemoRow:
    scene: str
    seed: int
    before: bool
    remove: list[str]
    removed: list[str]
    after: bool
    intervention_s: float


@dataclass
class DemoResult:
    episodes: str
    buffer: dict[str, tuple[int, int]]
    rows: list[DemoRow] = field(default_factory=list)
    wall_s: float = 0.0


def run_demo(out: Path, *, task: str = "red_cup", policy: str = "weak", episodes: int = 3,
             scenes: int = 3, seed: int = 500, use_sample: bool = True, progress=None
             ) -> DemoResult:
    from stagecraft_cli import record as R
    from stagecraft_cli.episodes import open_episodes
    from stagecraft_cli.evaluate.study import intervene, run_policy
    from stagecraft_cli.execute.config import load_robot_config
    from stagecraft_cli.reason.run import ReasonOptions, load_scene, reason
    from stagecraft_cli.sim.catalog import get_task, resolve_preset
    from stagecraft_cli.sim.workspace import Workspace
    from stagecraft_cli.util.atomic import write_json

    say = progress or (lambda _m: None)
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    if use_sample and SAMPLE.is_dir() and task == "red_cup" and policy == "weak":
        ep_path = SAMPLE
        say(f"using the shipped buffer {SAMPLE}")
    else:
        ep_path = out / "episodes"
        say(f"1/3 record: {episodes} episodes x Zero, One, Two ({policy} policy) -> {ep_path}")
        settings = R.RecordSettings(task=task, policy=policy, width=128, height=96, fps=5)
        configs = [R.config_from_preset(task, p, episodes, 0) for p in ("Zero", "One", "Two")]
        R.run_record(ep_path, settings, configs, fmt="lerobot", workers=1, force=True)
    eps = open_episodes(ep_path).episodes()
    buffer: dict[str, tuple[int, int]] = {}
    for e in eps:
        key = ",".join(sorted(e.inventory.names - set(get_task(task).task_objects))) or "-" \
            if e.inventory else "?"
        k, n = buffer.get(key, (0, 0))
        buffer[key] = (k + (e.recorded_outcome is not None and e.recorded_outcome.value ==
                            "success"), n + 1)
    res = DemoResult(str(ep_path), buffer)
    t = get_task(task)
    distractors = list(resolve_preset(t, "Three"))
    robot = load_robot_config()
    for i in range(scenes):
        s = seed + i
        sdir = out / f"scene-{i + 1}"
        say(f"{2 if i == 0 else ' '}/3 scene {i + 1}/{scenes} (seed {s}): before, then reason "
            "-> ground -> execute -> after")
        with Workspace(t, distractors, s) as ws:
            ws.snapshot(sdir / "now.png", force=True, metadata={"config": "Three",
                                                                 "source": "sim"})
            before = run_policy(ws, policy)
        with Workspace(t, distractors, s) as ws:
            t1 = time.perf_counter()
            plan = reason(eps, load_scene(str(sdir / "now.png"), None), ReasonOptions())
            r = intervene(ws, plan, sdir / "now.png", sdir, robot, log=(i == 0))
            dt = time.perf_counter() - t1
            after = run_policy(ws, policy)
        res.rows.append(DemoRow(f"scene-{i + 1}", s, before, r["remove"], r["removed"], after,
                                round(dt, 2)))
    res.wall_s = round(time.perf_counter() - t0, 1)
    write_json(out / "demo.json", {
        "episodes": res.episodes, "buffer": {k: list(v) for k, v in buffer.items()},
        "rows": [r.__dict__ for r in res.rows], "wall_s": res.wall_s})
    return res
