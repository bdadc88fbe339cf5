"""Simulator benchmark: one command, ratios against a baseline measured in the same run.

    python tests/bench/bench_sim.py [--quick]

1. physics only (the baseline): the arm follows a joint trajectory in the Three scene, no camera;
2. the same with two 128x96 cameras rendered at 10 Hz: RGB + depth (one render pass per camera),
   RGB only, RGB + depth + segmentation (two passes), and RGB + depth the way the simulator did
   it before (``mujoco.Renderer``: an RGB pass, then a depth pass): real-time factors (goal >= 5x
   on one core) and their ratios to the baseline, in wall-clock time and in this process's CPU
   time (all its threads: llvmpipe rasterises in worker threads);
3. one policy episode (weak, Three) without recording, and with recording at 256x192;
4. ``record --workers 2``: episodes per minute and peak resident memory per worker.

It times one core: run it on a quiet machine (it prints the load average before and after).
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


class _TwoPassRender:
    """The simulator's previous camera path, for comparison: one ``mujoco.Renderer`` per size,
    an RGB pass and then a depth pass (and a segmentation pass) per camera."""

    def __init__(self, ws):
        import mujoco

        self.mj, self.ws, self.renderers = mujoco, ws, {}

    def __call__(self, camera: str, width: int, height: int, depth: bool = True,
                 segmentation: bool = False):
        mj, ws = self.mj, self.ws
        r = self.renderers.get((width, height))
        if r is None:
            r = self.renderers[(width, height)] = mj.Renderer(ws.model, height=height,
                                                              width=width)
            for f in (mj.mjtRndFlag.mjRND_SHADOW, mj.mjtRndFlag.mjRND_REFLECTION,
                      mj.mjtRndFlag.mjRND_SKYBOX):
                r.scene.flags[f] = 0
        r.update_scene(ws.data, camera=camera)
        rgb = r.render().copy()
        dep = seg = None
        if segmentation:
            r.enable_segmentation_rendering()
            raw = r.render()
            r.disable_segmentation_rendering()
            hit = (raw[:, :, 0] >= 0) & (raw[:, :, 1] == int(mj.mjtObj.mjOBJ_GEOM))
            seg = np.zeros((height, width), dtype=np.uint16)
            seg[hit] = ws._geom_seg[raw[:, :, 0][hit]]
        if depth:
            r.enable_depth_rendering()
            dep = r.render().astype(np.float32)
            r.disable_depth_rendering()
            far = float(ws.model.vis.map.zfar * ws.model.stat.extent)
            dep[dep >= 0.999 * far] = 0.0
        return rgb, dep, seg

    def close(self) -> None:
        for r in self.renderers.values():
            r.close()


def _arm_motion(ws, seconds: float, cameras: tuple[str, ...], size=(128, 96), hz: float = 10.0,
                depth: bool = True, segmentation: bool = False, render=None):
    """Seconds (wall clock, process CPU time) of the arm following a trajectory for
    ``seconds`` of simulated time."""
    from stagecraft_cli.sim.scene import HOME_Q

    render = render or (lambda c, w, h, **kw: ws.render(c, w, h, **kw))
    home = np.asarray(HOME_Q)
    ticks = int(seconds / 0.02)
    every = int(round(1 / (hz * 0.02)))
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(ticks):
        q = home + 0.3 * np.sin(2 * np.pi * 0.25 * k * 0.02) * np.array([1, 0.5, 0, 0.5, 0, 0.5, 1])
        ws.set_arm_targets(q)
        ws.step()
        if cameras and k % every == 0:
            for c in cameras:
                render(c, *size, depth=depth, segmentation=segmentation)
    return time.perf_counter() - t0, time.process_time() - c0


def _load() -> str:
    return "/".join(f"{v:.1f}" for v in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    a = ap.parse_args()
    from stagecraft_cli.sim.rollout import run_episode
    from stagecraft_cli.sim.workspace import Workspace

    sim_s = 5.0 if a.quick else 20.0
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}, "
          f"LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', 'unset')}; "
          f"load average (1/5/15 min) {_load()}")
    t0 = time.perf_counter()
    ws = Workspace.from_preset("red_cup", "Three", seed=0)
    build = time.perf_counter() - t0
    old = _TwoPassRender(ws)
    for c in ("front", "wrist"):  # renderer creation and shader compilation outside the timing
        ws.render(c, 128, 96, segmentation=True)
        old(c, 128, 96, segmentation=True)
    cams2 = ("front", "wrist")
    configs = {"base": {"cameras": ()},
               "rgbd": {"cameras": cams2},
               "old": {"cameras": cams2, "render": old},
               "rgb": {"cameras": cams2, "depth": False},
               "seg": {"cameras": cams2, "segmentation": True},
               "old_seg": {"cameras": cams2, "segmentation": True, "render": old}}
    spent = {k: np.zeros(2) for k in configs}
    rounds = 4  # interleaved, so that changes in the machine's load touch every one alike
    for _ in range(rounds):
        for name, kw in configs.items():
            ws.reset()
            spent[name] += _arm_motion(ws, sim_s / rounds, **kw)
    runs = {k: (sim_s / v[0], sim_s / v[1]) for k, v in spent.items()}
    old.close()
    ws.close()
    base = runs["base"]

    def line(label: str, key: str, goal: str = "") -> str:
        w, c = runs[key]
        return (f"{label}{w:5.1f}x real time ({w / base[0]:.2f} of the baseline{goal}); "
                f"CPU time {c:5.1f}x ({c / base[1]:.2f})")

    print(f"scene build (Three, 5 objects): {build * 1000:.0f} ms")
    print(f"[baseline] physics only, 500 Hz, control 50 Hz:      {base[0]:5.1f}x real time; "
          f"CPU time {base[1]:5.1f}x")
    print(line("two 128x96 cameras RGB+depth at 10 Hz (1 pass):   ", "rgbd", "; goal >= 5x"))
    print(line("  the same, previous renderer (2 passes):         ", "old"))
    print(line("two 128x96 cameras RGB only at 10 Hz (1 pass):    ", "rgb"))
    print(line("two 128x96 cameras RGB+depth+seg (2 passes):      ", "seg"))
    print(line("  the same, previous renderer (3 passes):         ", "old_seg"))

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
    print(f"load average (1/5/15 min) at the end: {_load()}")


if __name__ == "__main__":
    main()
