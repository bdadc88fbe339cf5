"""Seeded, collision-free placement of a scene's objects on the table, within reach.

Positions are metres in the robot base frame, yaw radians about z. Top-down grasps fail beyond
about 0.72 m from the base, so object centres stay within ``REACH``.
"""

from __future__ import annotations

import math

import numpy as np

from stagecraft_cli.errors import BadInput
from stagecraft_cli.sim.catalog import ObjectSpec, TaskSpec, get_object

REGION_X = (0.34, 0.68)
REGION_Y = (-0.26, 0.26)
REACH = 0.69
CLEARANCE = 0.015  # m between footprints of objects placed freely


def place(task: TaskSpec, objects, seed: int) -> dict[str, tuple[float, float, float]]:
    """Seeded, collision-free (x, y, yaw) for every object (base frame, m, rad), all within
    reach; raises BadInput when the objects cannot be placed."""
    rng = np.random.default_rng(int(seed))
    specs = {n: get_object(n) for n in objects}
    distractors = [n for n in objects if n not in task.task_objects]
    target, container = task.task_objects
    order = [target, container]
    order += [n for n in distractors if specs[n].placement == "between"]
    order += [n for n in distractors if specs[n].placement == "beside"]
    order += [n for n in distractors if specs[n].placement == "free"]
    for _attempt in range(60):
        placed: dict[str, tuple[float, float, float]] = {}
        ok = True
        for n in order:
            pose = _sample(task, specs, n, placed, rng)
            if pose is None:
                ok = False
                break
            placed[n] = pose
        if ok:
            return placed
    raise BadInput("cannot place objects " + ", ".join(objects)
                   + " on the table without collision; use fewer or smaller objects")

def _sample(task, specs, name: str, placed, rng) -> tuple[float, float, float] | None:
    spec = specs[name]
    target, container = task.task_objects
    r = spec.radius
    for _ in range(300):
        yaw = float(rng.uniform(-math.pi, math.pi))
        if name == container and target in placed:
            tx, ty, _ = placed[target]
            ang = rng.uniform(-math.pi, math.pi)
            d = rng.uniform(0.27, 0.40)
            x, y = tx + d * math.cos(ang), ty + d * math.sin(ang)
        elif spec.placement == "between" and target in placed and container in placed:
            (tx, ty, _), (cx, cy, _) = placed[target], placed[container]
            s = rng.uniform(0.42, 0.58)
            dx, dy = cx - tx, cy - ty
            L = math.hypot(dx, dy)
            off = rng.uniform(-0.02, 0.02)
            x, y = tx + s * dx - off * dy / L, ty + s * dy + off * dx / L
            yaw = math.atan2(dy, dx) + math.pi / 2 + rng.uniform(-0.3, 0.3)
        elif spec.placement == "beside" and target in placed:
            tx, ty, _ = placed[target]
            ang = rng.uniform(-math.pi, math.pi)
            d = specs[target].radius + r * 0.8 + rng.uniform(0.004, 0.012)
            x, y = tx + d * math.cos(ang), ty + d * math.sin(ang)
            yaw = ang
        else:
            x, y = rng.uniform(*REGION_X), rng.uniform(*REGION_Y)
        if not _fits(task, specs, name, x, y, yaw, placed):
            continue
        return (float(x), float(y), float(yaw))
    return None

def _fits(task, specs, name, x, y, yaw, placed) -> bool:
    spec = specs[name]
    r = spec.radius
    lim = 0.0 if spec.placement in ("between", "beside") else r * 0.5
    if not (REGION_X[0] - 0.04 + lim <= x <= REGION_X[1] + 0.04 - lim
            and REGION_Y[0] - 0.08 + lim <= y <= REGION_Y[1] + 0.08 - lim):
        return False
    if math.hypot(x, y) > REACH:
        return False
    for other, (ox, oy, _) in placed.items():
        need = r + specs[other].radius + CLEARANCE
        if spec.placement == "beside" and other == task.target:
            # tight beside the target: only the footprints (box corners included) must not
            # overlap at the sampled yaw
            need = _beside_gap(spec, yaw, x, y, ox, oy) + specs[other].radius
        if math.hypot(x - ox, y - oy) < need:
            return False
    return True

def _beside_gap(spec: ObjectSpec, yaw, x, y, ox, oy) -> float:
    """Extent of ``spec`` towards (ox, oy) at this yaw, plus 3 mm."""
    if spec.shape != "box":
        return spec.radius + 0.003
    ang = math.atan2(oy - y, ox - x) - yaw
    hx, hy = spec.size[0], spec.size[1]
    ext = min(hx / max(abs(math.cos(ang)), 1e-6), hy / max(abs(math.sin(ang)), 1e-6))
    return ext + 0.003

