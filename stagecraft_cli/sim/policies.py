"""Scripted visuomotor policies: they see the front camera's RGB and depth (with its
calibration, as a calibrated robot would) and the arm's joint angles, never the simulator's
object poses or names, and they act through joint targets and the gripper.

What a policy knows is its task, as a trained policy would: the target's colour and height and
the container's colour (``TASK_LOOKS``). How it fails comes from how it perceives and moves:

- ``weak``: a loose hue threshold and the largest blob wins, so a lookalike (orange cup, red
  block, lemon) can steal the target; the target's centre is the mean of all its visible
  points; a fixed grasp yaw, so fingers may strike an object tight beside the target; a fixed,
  low carry height along straight lines, so a tall object on the way is hit.
- ``strong``: a tight hue threshold plus a height check, the centre from the rim points, the
  grasp yaw that leaves the finger footprints free in a height map built from depth, and a
  carry height above the tallest thing it sees.

Neither variant has any rule about which objects are in the scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from stagecraft_cli.errors import BadInput
from stagecraft_cli.sim.camera import deproject
from stagecraft_cli.sim.kinematics import PandaIK, top_down
from stagecraft_cli.sim.scene import HOME_Q, MAX_FINGER
from stagecraft_cli.sim.workspace import CONTROL_DT, Observation

PERCEPTION_SIZE = (256, 192)  # the policies' own view of the front camera (W, H)
OPEN = 2 * MAX_FINGER


@dataclass(frozen=True)
class Look:
    """What a policy trained on a task knows: hues in degrees (0..360), height in metres."""

    target_hue: float
    target_height: float
    container_hue: float
    grasp_depth: float  # how far below the target's top the TCP goes, m


TASK_LOOKS = {
    "red_cup": Look(target_hue=0.0, target_height=0.095, container_hue=228.0, grasp_depth=0.035),
    "block_in_bowl": Look(target_hue=50.0, target_height=0.05, container_hue=228.0,
                          grasp_depth=0.025),
}


@dataclass(frozen=True)
class PolicyParams:
    name: str
    hue_tol: float  # degrees either side of the target hue
    min_sat: float  # 0..1
    height_tol: float | None  # relative; None = no height check
    rim_centre: bool  # centre from the top rim points (True) or from all mask points
    choose_yaw: bool  # pick a free grasp yaw from the height map (True) or yaw 0
    carry: str  # "fixed" (low) or "clear" (above the tallest seen)
    carry_height: float = 0.20  # TCP z for "fixed", m
    speed: float = 0.30  # m/s along straight Cartesian segments


POLICIES = {
    "weak": PolicyParams("weak", hue_tol=30.0, min_sat=0.55, height_tol=None, rim_centre=False,
                         choose_yaw=False, carry="fixed"),
    "strong": PolicyParams("strong", hue_tol=9.0, min_sat=0.60, height_tol=0.13, rim_centre=True,
                           choose_yaw=True, carry="clear"),
}


def make_policy(name: str, task: str) -> ScriptedPolicy:
    if name not in POLICIES:
        raise BadInput(f"unknown policy {name!r} (known: {', '.join(POLICIES)})")
    if task not in TASK_LOOKS:
        raise BadInput(f"no scripted policy for task {task!r}")
    return ScriptedPolicy(POLICIES[name], TASK_LOOKS[task])


# ---------------------------------------------------------------------------- perception
def hsv(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hue in degrees (0..360), saturation and value in 0..1."""
    import cv2

    h = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL)
    return h[..., 0] * (360.0 / 256.0), h[..., 1] / 255.0, h[..., 2] / 255.0


def hue_mask(rgb: np.ndarray, hue: float, tol: float, min_sat: float) -> np.ndarray:
    h, s, v = hsv(rgb)
    dh = np.abs((h - hue + 180.0) % 360.0 - 180.0)
    return (dh <= tol) & (s >= min_sat) & (v >= 0.15)


@dataclass
class Blob:
    mask: np.ndarray
    area: int
    points: np.ndarray  # (N, 3) base frame
    top: float  # highest point, m above the table


def blobs(mask: np.ndarray, depth: np.ndarray, calib, min_area: int = 12) -> list[Blob]:
    import cv2

    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    out = []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < min_area:
            continue
        m = lab == i
        pts = deproject(depth, calib, m)
        if len(pts) < min_area:
            continue
        top = float(np.percentile(pts[:, 2], 97))
        out.append(Blob(m, int(stats[i, cv2.CC_STAT_AREA]), pts, top))
    return sorted(out, key=lambda b: -b.area)


@dataclass
class Percept:
    target: np.ndarray | None  # (x, y, top z) base frame
    container: np.ndarray | None  # (x, y, top z)
    yaw: float
    carry_z: float
    notes: dict = field(default_factory=dict)


def perceive(p: PolicyParams, look: Look, frame) -> Percept:
    """Find the target and the container in one RGB-D frame (a ``CameraFrame``)."""
    rgb, depth, calib = frame.rgb, frame.depth, frame.calibration
    cands = blobs(hue_mask(rgb, look.target_hue, p.hue_tol, p.min_sat), depth, calib)
    notes: dict = {"target_candidates": len(cands)}
    if p.height_tol is not None:
        cands = [b for b in cands if abs(b.top / look.target_height - 1.0) <= p.height_tol]
    tgt = cands[0] if cands else None
    cont = blobs(hue_mask(rgb, look.container_hue, 20.0, 0.45), depth, calib, min_area=40)
    cont_b = cont[0] if cont else None
    target = container = None
    if tgt is not None:
        pts = tgt.points
        if p.rim_centre:
            rim = pts[pts[:, 2] > tgt.top - 0.015]
            pts = rim if len(rim) >= 5 else pts
        target = np.array([pts[:, 0].mean(), pts[:, 1].mean(), tgt.top])
        notes["target_pixels"] = tgt.area
    if cont_b is not None:
        pts = cont_b.points
        rim = pts[pts[:, 2] > cont_b.top - 0.015]
        pts = rim if len(rim) >= 5 else pts
        container = np.array([pts[:, 0].mean(), pts[:, 1].mean(), cont_b.top])
    # everything seen on the table (not the robot: it stands behind x = 0.25 or above 0.42 m)
    allp = deproject(depth, calib)
    scene = allp[(allp[:, 2] > 0.012) & (allp[:, 2] < 0.42) & (allp[:, 0] > 0.22)]
    yaw = 0.0
    if p.choose_yaw and target is not None:
        yaw = _free_yaw(scene, tgt.points, target)
    carry = p.carry_height
    if p.carry == "clear" and len(scene):
        tallest = float(np.percentile(scene[:, 2], 99.5))
        # a held object hangs as far below the TCP as the TCP was above the table at the grasp
        held_below = 0.1 if target is None else max(target[2] - look.grasp_depth, 0.012)
        carry = max(carry, tallest + held_below + 0.06)
        notes["tallest_seen"] = tallest
    return Percept(target, container, yaw, carry, notes)


def _free_yaw(scene: np.ndarray, target_pts: np.ndarray, centre: np.ndarray) -> float:
    """Grasp yaw in [0, pi) whose two finger footprints hold the fewest foreign points."""
    # points of other things: farther than 1.2 cm from every target point (approximated by
    # the distance from the target's centre beyond its radius)
    tr = np.percentile(np.hypot(target_pts[:, 0] - centre[0], target_pts[:, 1] - centre[1]), 90)
    d = np.hypot(scene[:, 0] - centre[0], scene[:, 1] - centre[1])
    other = scene[(d > tr + 0.008) & (d < 0.12)]
    best, best_cost = 0.0, math.inf
    for yaw in np.linspace(0, math.pi, 12, endpoint=False):
        ax = np.array([-math.sin(yaw), math.cos(yaw)])  # closing axis (TCP y)
        along = np.array([math.cos(yaw), math.sin(yaw)])
        rel = other[:, :2] - centre[:2]
        a = rel @ ax
        b = rel @ along
        inside = (np.abs(a) > 0.02) & (np.abs(a) < 0.075) & (np.abs(b) < 0.02)
        cost = float(inside.sum()) + 0.01 * abs(yaw - 0.0)
        if cost < best_cost:
            best, best_cost = float(yaw), cost
    return best


# ---------------------------------------------------------------------------- motion
class ScriptedPolicy:
    """``reset(obs)`` perceives and plans; ``act(obs)`` returns (joint targets (7,), gripper
    width m) per 20 ms control tick, or None when done."""

    def __init__(self, params: PolicyParams, look: Look):
        self.params = params
        self.look = look
        self.name = params.name
        self.ik = PandaIK()
        self._plan: list = []
        self.percept: Percept | None = None

    def reset(self, obs: Observation) -> None:
        frame = obs.frames["front"]
        self.percept = pc = perceive(self.params, self.look, frame)
        self._q = np.asarray(obs.q, float).copy()
        self._grip = OPEN
        self._plan = []
        self._tcp, _ = self.ik.fk(self._q)
        if pc.target is None or pc.container is None:
            self._segments = [("wait", 0.5)]
        else:
            tx, ty, tz = pc.target
            cx, cy, cz = pc.container
            gz = max(tz - self.look.grasp_depth, 0.012)  # TCP height at the grasp
            cz_tcp = cz + gz + 0.025  # release with the held object's bottom 2.5 cm above the rim
            carry = max(pc.carry_z, cz_tcp + 0.05, gz + 0.10)
            y = pc.yaw
            self._segments = [
                ("move", np.array([tx, ty, carry]), y),
                ("move", np.array([tx, ty, gz]), y),
                ("grip", 0.0, 0.6),
                ("move", np.array([tx, ty, carry]), y),
                ("move", np.array([cx, cy, carry]), y),
                ("move", np.array([cx, cy, cz_tcp]), y),
                ("grip", OPEN, 0.5),
                ("move", np.array([cx, cy, carry]), y),
                ("home",),
            ]
        self._seg = 0
        self._k = 0
        self._start_segment()

    def _start_segment(self) -> None:
        self._path = None
        if self._seg >= len(self._segments):
            return
        s = self._segments[self._seg]
        if s[0] == "move":
            p0 = self._tcp.copy()
            dist = float(np.linalg.norm(s[1] - p0))
            n = max(int(math.ceil(max(dist / self.params.speed, 0.4) / CONTROL_DT)), 1)
            self._path = (p0, s[1], top_down(s[2]), n)
        elif s[0] == "grip":
            self._grip = s[1]
            self._path = int(s[2] / CONTROL_DT)
        elif s[0] == "wait":
            self._path = int(s[1] / CONTROL_DT)
        elif s[0] == "home":
            q0 = self._q.copy()
            self._path = ("joint", q0, np.asarray(HOME_Q), int(1.5 / CONTROL_DT))
        self._k = 0

    def act(self, obs: Observation):
        while self._seg < len(self._segments):
            s = self._segments[self._seg]
            self._k += 1
            if s[0] == "move":
                p0, p1, R, n = self._path
                if self._k <= n:
                    u = self._k / n
                    u = u * u * (3 - 2 * u)
                    target = p0 + (p1 - p0) * u
                    self._q, _ = self.ik.solve(target, R, self._q)
                    if self._k == n:
                        self._tcp = p1.copy()
                    return self._q.copy(), self._grip
            elif s[0] == "home":
                _, q0, q1, n = self._path
                if self._k <= n:
                    u = self._k / n
                    u = u * u * (3 - 2 * u)
                    self._q = q0 + (q1 - q0) * u
                    return self._q.copy(), self._grip
            else:
                if self._k <= self._path:
                    return self._q.copy(), self._grip
            self._seg += 1
            self._start_segment()
            if self._seg < len(self._segments) and self._segments[self._seg][0] == "home":
                self._tcp, _ = self.ik.fk(self._q)
        return None
