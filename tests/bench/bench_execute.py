"""Benchmark of the execute stage, one command:

    python tests/bench/bench_execute.py [--scenes 14] [--json out.json]

- IK per target: our ``Kinematics.solve_pose`` on top-down grasp poses over the table, warm-
  started at home, against the sim's ``PandaIK.solve`` (the baseline, same run, same poses);
  goal: median under 1 ms.
- planning every primitive of 5 removals (pick + place, then home), checked along every path;
  goal: under 100 ms.
- pick success in the simulator from `ground` targets (sim detector on the rendered snapshot,
  not true poses): every distractor of seeded scenes, removed by `execute`; goal: >= 95% over
  >= 40 picks.
- wall time of one full intervention (snapshot -> reason -> ground -> execute) in the sim.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MUJOCO_GL", "egl")


def bench_ik(n: int = 300) -> dict:
    from stagecraft_cli.execute.config import load_robot_config
    from stagecraft_cli.execute.kinematics import top_down
    from stagecraft_cli.execute.motion import Planner
    from stagecraft_cli.sim.kinematics import PandaIK

    cfg = load_robot_config()
    pl = Planner(cfg)
    ref = PandaIK()
    rng = np.random.default_rng(0)
    poses = []
    for _ in range(n):
        x, y = rng.uniform(0.34, 0.68), rng.uniform(-0.26, 0.26)
        z = rng.uniform(0.02, 0.35)
        poses.append(((x, y, z), top_down(pl.choose_yaw(rng.uniform(-1.5, 1.5),
                                                        pl.natural_yaw(x, y)))))
    ours, base, ok, ok_ref = [], [], 0, 0
    for p, R in poses:
        t = time.perf_counter()
        r = pl.kin.solve_pose(p, R, pl.home_q)
        ours.append(time.perf_counter() - t)
        ok += r.converged
        t = time.perf_counter()
        _, err = ref.solve(p, R, pl.home_q)
        base.append(time.perf_counter() - t)
        ok_ref += err < 1e-3
    return {"n": n, "median_ms": statistics.median(ours) * 1e3,
            "p90_ms": float(np.percentile(ours, 90)) * 1e3, "converged": ok,
            "baseline_median_ms": statistics.median(base) * 1e3, "baseline_reached": ok_ref}


def bench_planning(reps: int = 20) -> dict:
    from stagecraft_cli.execute.config import load_robot_config
    from stagecraft_cli.execute.motion import GraspSpec, Planner

    cfg = load_robot_config()
    rng = np.random.default_rng(1)
    times = []
    for _ in range(reps):
        pl = Planner(cfg)
        specs = [GraspSpec(f"o{i}", (rng.uniform(0.34, 0.68), rng.uniform(-0.26, 0.26),
                                     rng.uniform(0.03, 0.28)), rng.uniform(-1.5, 1.5), 0.1)
                 for i in range(5)]
        t = time.perf_counter()
        q = pl.home_q
        for g in specs:
            q = pl.removal(q, g).q_end
        pl.home(q)
        times.append(time.perf_counter() - t)
    return {"reps": reps, "median_ms": statistics.median(times) * 1e3,
            "max_ms": max(times) * 1e3}


def bench_picks(scenes: int) -> dict:
    """Every distractor of seeded scenes (4 per scene, from the catalog) removed by execute
    from ground targets; plus the wall time of each full intervention."""
    from stagecraft_cli.evaluate.study import intervene
    from stagecraft_cli.execute.config import load_robot_config
    from stagecraft_cli.reason.plan import KeepObject, Plan, RemoveObject, Scene
    from stagecraft_cli.sim.catalog import CATALOG, TASKS
    from stagecraft_cli.sim.workspace import Workspace

    robot = load_robot_config()
    picks, removed, failures, walls = 0, 0, [], []
    tmp = Path(tempfile.mkdtemp(prefix="bench-execute-"))
    for s in range(scenes):
        rng = np.random.default_rng(20_000 + s)
        task = sorted(TASKS)[s % len(TASKS)]
        pool = sorted(set(CATALOG) - set(TASKS[task].task_objects))
        objs = [pool[i] for i in sorted(rng.choice(len(pool), size=4, replace=False))]
        with Workspace(task, objs, seed=s) as ws:
            d = tmp / f"s{s}"
            ws.snapshot(d / "now.png", force=True)
            plan = Plan(tool_version="bench", mode="solver", inputs=[],
                        scene=Scene(objects=list(ws.object_names), source="snapshot"),
                        keep=[KeepObject(name=n, task_relevant=True)
                              for n in TASKS[task].task_objects],
                        remove=[RemoveObject(name=n, description=CATALOG[n].description)
                                for n in objs])
            t = time.perf_counter()
            r = intervene(ws, plan, d / "now.png", d, robot)
            walls.append(time.perf_counter() - t)
        picks += len(objs)
        removed += len(r["removed"])
        res = json.loads((d / "result.json").read_text())
        failures += [f"{task} seed {s}: {o['name']}: {o['status']} {o['reason']}"
                     for o in res["objects"] if o["status"] != "removed"]
    return {"scenes": scenes, "picks": picks, "removed": removed,
            "success": removed / max(picks, 1), "failures": failures,
            "intervention_median_s": statistics.median(walls),
            "per_object_s": sum(walls) / max(picks, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=12, help="scenes of 4 picks (default 12)")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    ik = bench_ik()
    plan = bench_planning()
    picks = bench_picks(a.scenes)
    out = {"ik": ik, "planning": plan, "picks": picks, "cpu_count": os.cpu_count()}
    print(f"IK per target: median {ik['median_ms']:.3f} ms (p90 {ik['p90_ms']:.3f}), "
          f"{ik['converged']}/{ik['n']} converged; baseline PandaIK median "
          f"{ik['baseline_median_ms']:.3f} ms ({ik['baseline_reached']}/{ik['n']} within 1 mm); "
          f"ratio ours/baseline {ik['median_ms'] / ik['baseline_median_ms']:.2f}; goal < 1 ms: "
          f"{'met' if ik['median_ms'] < 1 else 'MISSED'}")
    print(f"planning 5 removals + home: median {plan['median_ms']:.1f} ms (max "
          f"{plan['max_ms']:.1f}); goal < 100 ms: {'met' if plan['median_ms'] < 100 else 'MISSED'}"
          f"; ratio to goal {plan['median_ms'] / 100:.2f}")
    print(f"picks from ground targets: {picks['removed']}/{picks['picks']} = "
          f"{picks['success']:.1%}; goal >= 95%: {'met' if picks['success'] >= 0.95 else 'MISSED'}")
    for f in picks["failures"]:
        print(f"  {f}")
    print(f"one full intervention (4 removals; reason-free plan, ground, execute): median "
          f"{picks['intervention_median_s']:.2f} s wall, {picks['per_object_s']:.2f} s per object")
    if a.json:
        a.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
