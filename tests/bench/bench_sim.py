"""Simulator benchmark: one command, ratios against a baseline measured in the same run.

    python tests/bench/bench_sim.py [--quick]

1. physics only (the baseline): the arm follows a joint trajectory in the Three scene, no camera;
2. the same with two 128x96 cameras (RGB + depth) rendered at 10 Hz: real-time factor (goal >= 5x
   on one core) and its ratio to 1;
3. one policy episode (weak, Three) without recording, and with recording at 256x192;
4. ``record --workers 2``: episodes per minute and peak resident memory per worker.

It times one core: run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import stagecraft_cli.sim  # noqa: E402,F401  (MUJOCO_GL before mujoco)


def _arm_motion(ws, seconds: float, cameras: tuple[str, ...], size=(128, 96), hz: float = 10.0,
                depth: bool = True):
    from stagecraft_cli.sim.scene import HOME_Q

    home = np.asarray(HOME_Q)
    ticks = int(seconds / 0.02)
    every = int(round(1 / (hz * 0.02)))
    t0 = time.perf_counter()
    for k in range(ticks):
        q = home + 0.3 * np.sin(2 * np.pi * 0.25 * k * 0.02) * np.array([1, 0.5, 0, 0.5, 0, 0.5, 1])
        ws.set_arm_targets(q)
        ws.step()
        if cameras and k % every == 0:
            for c in cameras:
                ws.render(c, *size, depth=depth)
    return seconds / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    a = ap.parse_args()
    from stagecraft_cli.sim.rollout import run_episode
    from stagecraft_cli.sim.workspace import Workspace

    sim_s = 5.0 if a.quick else 20.0
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}")
    t0 = time.perf_counter()
    ws = Workspace.from_preset("red_cup", "Three", seed=0)
    build = time.perf_counter() - t0
    ws.render("front", 128, 96)
    ws.render("wrist", 128, 96)  # renderer creation outside the timing
    base = _arm_motion(ws, sim_s, ())
    ws.reset()
    cams = _arm_motion(ws, sim_s, ("front", "wrist"))
    ws.reset()
    rgb = _arm_motion(ws, sim_s, ("front", "wrist"), depth=False)
    ws.close()
    print(f"scene build (Three, 5 objects): {build * 1000:.0f} ms")
    print(f"[baseline] physics only, 500 Hz, control 50 Hz: {base:.1f}x real time")
    print(f"two 128x96 cameras RGB+depth at 10 Hz:       {cams:.1f}x real time "
          f"(goal >= 5x; {cams / base:.2f} of the baseline)")
    print(f"two 128x96 cameras RGB only at 10 Hz:         {rgb:.1f}x real time "
          f"({rgb / base:.2f} of the baseline)")

    n = 3 if a.quick else 6
    norec = [run_episode("red_cup", ("orange_cup", "tall_bottle", "brown_box"), s, "weak",
                         record=False) for s in range(n)]
    rec = [run_episode("red_cup", ("orange_cup", "tall_bottle", "brown_box"), s, "weak")
           for s in range(n)]
    sim_t = np.mean([r.sim_time for r in norec])
    w_norec = np.mean([r.wall_time for r in norec])
    w_rec = np.mean([r.wall_time for r in rec])
    print(f"policy episode (weak, Three, {sim_t:.1f} s simulated, mean of {n}): "
          f"{w_norec:.2f} s without recording ({sim_t / w_norec:.1f}x real time), "
          f"{w_rec:.2f} s recording 2 cameras 256x192 RGB+depth at 10 fps "
          f"({w_rec / w_norec:.1f}x the unrecorded episode)")

    from stagecraft_cli import record as R

    tmp = Path(tempfile.mkdtemp(prefix="bench_sim."))
    try:
        eps = 4 if a.quick else 8
        configs = [R.config_from_preset("red_cup", "Zero", eps // 2, 0),
                   R.config_from_preset("red_cup", "Two", eps // 2, 0)]
        t0 = time.perf_counter()
        rep = R.run_record(tmp / "ds", R.RecordSettings(), configs, workers=2, progress=False)
        wall = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"record --workers 2, {rep.episodes} episodes at 256x192, LeRobot v3: "
              f"{wall:.1f} s = {rep.episodes / wall * 60:.1f} episodes/min "
              f"(worker start-up and assembly included); peak RSS per worker "
              f"{peak:.0f} MiB (parent {own:.0f} MiB)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
