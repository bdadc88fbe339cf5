"""Measure the scripted policies' success rates per preset (no recording, physics + the
policies' own camera view only).

    python -m stagecraft_cli.sim.measure --task red_cup --episodes 50 --workers 2

Prints a Markdown table (policy x preset: successes / episodes, rate, 95% Wilson interval) and,
with ``--json``, the per-episode outcomes.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import platform
import time


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def _one(args) -> tuple[str, str, int, bool]:
    task, preset, policy, seed = args
    from stagecraft_cli.sim.catalog import get_task, resolve_preset
    from stagecraft_cli.sim.rollout import run_episode

    objs = resolve_preset(get_task(task), preset)
    r = run_episode(task, objs, seed, policy, record=False)
    return preset, policy, seed, r.success


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="red_cup")
    ap.add_argument("--presets", default="Zero,One,Two,Three,Harmless,Lookalike,Obstruction,"
                    "Neighbour")
    ap.add_argument("--policies", default="weak,strong")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--json", default=None, help="write per-episode outcomes here")
    a = ap.parse_args(argv)
    presets, policies = a.presets.split(","), a.policies.split(",")
    jobs = [(a.task, pr, po, a.seed + j) for pr in presets for po in policies
            for j in range(a.episodes)]
    t0 = time.perf_counter()
    if a.workers > 1:
        with mp.get_context("spawn").Pool(a.workers) as pool:
            res = pool.map(_one, jobs, chunksize=4)
    else:
        res = [_one(j) for j in jobs]
    wall = time.perf_counter() - t0
    tab: dict[tuple[str, str], list[bool]] = {}
    for pr, po, _, ok in res:
        tab.setdefault((pr, po), []).append(ok)
    last = a.seed + a.episodes - 1
    print(f"task {a.task}, {a.episodes} episodes per cell (seeds {a.seed}..{last}),"
          f" {len(jobs)} episodes in {wall:.0f} s with {a.workers} worker(s) on "
          f"{platform.machine()} ({os.cpu_count()} CPUs)\n")
    print("| preset | " + " | ".join(policies) + " |")
    print("|---|" + "---|" * len(policies))
    for pr in presets:
        cells = []
        for po in policies:
            v = tab[(pr, po)]
            k, n = sum(v), len(v)
            lo, hi = wilson(k, n)
            cells.append(f"{k}/{n} = {k / n:.0%} [{lo:.0%}, {hi:.0%}]")
        print(f"| {pr} | " + " | ".join(cells) + " |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump([{"preset": pr, "policy": po, "seed": s, "success": ok}
                       for pr, po, s, ok in res], f)


if __name__ == "__main__":
    main()
