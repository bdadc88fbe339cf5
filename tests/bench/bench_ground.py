"""Grounding accuracy in the simulator: our grasp points against the reference method.

    python tests/bench/bench_ground.py [--scenes 50] [--width 640 --height 480] [--json out.json]

Over seeded scenes of the MuJoCo tabletop (``stagecraft_cli.sim``: a task's two objects plus three
distractors drawn from the catalog), every visible object is grounded from the front camera's
rendered RGB-D with the ``sim`` detector (exact masks) and compared with its true body position
(bottom centre; the table top is z = 0):

- ``ours``: ``ground.run.locate`` (all valid mask pixels, outliers rejected, footprint centre,
  top surface);
- ``reference``: the authors' method: the centre of the detection box, one depth pixel there,
  deprojected (skipped when that pixel has no depth);
- ``box only``: the same, given only the box (as from a VLM): the mask is rebuilt from depth;
- ``mask mean``: the plain mean of the deprojected mask points (for context).

Horizontal error is the XY distance in mm. Vertical error compares the grasp height with the
object's true top (z = its height). Prints a table and the ratio reference / ours.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MUJOCO_GL", "egl")

MIN_PIXELS = 20


def scene_objects(seed: int) -> tuple[str, tuple[str, ...]]:
    """A seeded task and three distractors from the catalog."""
    from stagecraft_cli.sim.catalog import CATALOG, TASKS

    rng = np.random.default_rng(10_000 + seed)
    task = sorted(TASKS)[int(rng.integers(len(TASKS)))]
    pool = sorted(set(CATALOG) - set(TASKS[task].task_objects))
    picks = rng.choice(len(pool), size=3, replace=False)
    return task, tuple(pool[i] for i in sorted(picks))


def reference_point(depth: np.ndarray, box, calib) -> np.ndarray | None:
    """Box centre -> the one pixel under it -> its depth -> base frame (None if no depth)."""
    from stagecraft_cli.ground import geometry as geo

    u = int(math.floor((box[0] + box[2]) / 2))
    v = int(math.floor((box[1] + box[3]) / 2))
    z = float(depth[v, u])
    if not (math.isfinite(z) and z > 0):
        return None
    p_camera = geo.deproject(calib.K(), np.array([[u, v]], float), np.array([z]))
    return geo.transform_points(calib.transform(), p_camera)[0]


def measure(seeds, width: int = 640, height: int = 480) -> list[dict]:
    """One row per (scene, object): true position and each method's estimate."""
    from stagecraft_cli.ground import geometry as geo
    from stagecraft_cli.ground.detectors import Candidate, Query, SimDetector
    from stagecraft_cli.ground.run import locate
    from stagecraft_cli.sim.workspace import Workspace

    rows: list[dict] = []
    for seed in seeds:
        task, distractors = scene_objects(seed)
        with Workspace(task, distractors, seed=seed) as ws:
            frame = ws.render("front", width, height, depth=True, segmentation=True)
            calib = frame.calibration
            # what a snapshot stores: depth rounded to whole millimetres
            depth = np.round(frame.depth * 1000.0).astype(np.float32) / 1000.0
            det = SimDetector(frame.segmentation,
                              {str(k): v for k, v in ws.segmentation_names.items()})
            queries = [Query(n, ws.specs[n].description) for n in ws.object_names]
            cands = {c.name: c for c in det.detect(frame.rgb, queries)}
            for n in ws.object_names:
                spec = ws.specs[n]
                true = np.array(ws.object_pose(n).position)
                row = {"seed": seed, "object": n, "shape": spec.shape,
                       "true": true.tolist(), "top": spec.height}
                c = cands.get(n)
                if c is None or int(c.mask.sum()) < MIN_PIXELS:
                    row["visible"] = False
                    rows.append(row)
                    continue
                row["visible"] = True
                row["pixels"] = int(c.mask.sum())
                loc = locate(depth, calib, c)
                if loc.grasp is not None:
                    row["ours"] = list(loc.grasp.position)
                boxed = locate(depth, calib, Candidate(n, 1.0, c.box_xyxy, mask=None))
                if boxed.grasp is not None:
                    row["box_only"] = list(boxed.grasp.position)
                ref = reference_point(depth, c.box_xyxy, calib)
                row["reference"] = None if ref is None else ref.tolist()
                p_cam, _ = geo.mask_points_camera(calib.K(), depth, c.mask)
                row["mask_mean"] = geo.transform_points(calib.transform(), p_cam).mean(0).tolist()
                rows.append(row)
    return rows


def horizontal_errors_mm(rows: list[dict], key: str) -> np.ndarray:
    """XY error in mm of one method over the visible rows (NaN where the method gave nothing)."""
    out = []
    for r in rows:
        if not r.get("visible"):
            continue
        est = r.get(key)
        out.append(float("nan") if est is None else
                   1000.0 * math.dist(est[:2], r["true"][:2]))
    return np.asarray(out, dtype=float)


def summary(rows: list[dict]) -> dict:
    vis = [r for r in rows if r.get("visible")]
    out = {"scenes": len({r["seed"] for r in rows}), "objects": len(rows), "visible": len(vis)}
    for key in ("ours", "box_only", "reference", "mask_mean"):
        e = horizontal_errors_mm(rows, key)
        ok = e[np.isfinite(e)]
        out[key] = {"median_mm": float(np.median(ok)) if ok.size else None,
                    "mean_mm": float(np.mean(ok)) if ok.size else None,
                    "p90_mm": float(np.percentile(ok, 90)) if ok.size else None,
                    "no_estimate": int((~np.isfinite(e)).sum())}
    dz = [1000.0 * abs(r["ours"][2] - (r["true"][2] + r["top"])) for r in vis if "ours" in r]
    out["ours"]["median_top_error_mm"] = float(np.median(dz)) if dz else None
    shapes: dict[str, dict] = {}
    for shape in sorted({r["shape"] for r in vis}):
        sub = [r for r in vis if r["shape"] == shape]
        shapes[shape] = {"n": len(sub)}
        for key in ("ours", "reference"):
            e = horizontal_errors_mm(sub, key)
            e = e[np.isfinite(e)]
            shapes[shape][key] = float(np.median(e)) if e.size else None
    out["by_shape"] = shapes
    o, r = out["ours"]["median_mm"], out["reference"]["median_mm"]
    out["ratio_reference_over_ours"] = (r / o) if o and r else None
    return out


def print_summary(s: dict, seconds: float) -> None:
    print(f"{s['scenes']} scenes, {s['objects']} objects, {s['visible']} visible "
          f"({seconds:.1f} s)")
    print(f"{'method':<12}{'median':>9}{'mean':>9}{'p90':>9}{'no est.':>9}   horizontal, mm")
    for key, label in (("ours", "ours"), ("box_only", "box only"), ("reference", "reference"),
                       ("mask_mean", "mask mean")):
        m = s[key]
        print(f"{label:<12}{m['median_mm']:>9.1f}{m['mean_mm']:>9.1f}{m['p90_mm']:>9.1f}"
              f"{m['no_estimate']:>9}")
    print(f"ratio reference / ours (median): {s['ratio_reference_over_ours']:.2f}")
    print(f"ours, grasp height vs true top: median {s['ours']['median_top_error_mm']:.1f} mm")
    print("by shape (median horizontal, mm):")
    for shape, d in s["by_shape"].items():
        print(f"  {shape:<10} n={d['n']:<4} ours {d['ours']:6.1f}   "
              f"reference {d['reference']:6.1f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--json", type=Path, help="also write rows and summary here")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = measure(range(a.first_seed, a.first_seed + a.scenes), a.width, a.height)
    s = summary(rows)
    print_summary(s, time.perf_counter() - t0)
    if a.json:
        a.json.write_text(json.dumps({"summary": s, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
