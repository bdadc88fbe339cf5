"""``sim``: the MuJoCo tabletop (``stagecraft_cli.sim.workspace.Workspace``) as an arm backend.

The scene is rebuilt from a snapshot's metadata (task, objects, seed, grasp mode: what
``stagecraft record --snapshot`` stores) and checked against the snapshot's inventory, so the
simulator holds the very scene the targets were grounded in. A removal counts only when the object
lies in the bin and the front camera, re-rendered, no longer shows it anywhere else.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stagecraft_cli.errors import BadInput
from stagecraft_cli.execute.backends.base import ArmBackend, Check, MotionLog
from stagecraft_cli.execute.motion import Blocked, Planner, Segment

VERIFY_SIZE = (320, 240)
POSE_TOLERANCE = 0.002  # m: rebuilt scene vs the snapshot's inventory


def workspace_from_snapshot(path: str | Path):
    """Rebuild the simulated scene a snapshot was taken of. Raises BadInput when the snapshot
    is not from the simulator or the rebuilt scene differs from its inventory."""
    from stagecraft_cli.episodes.snapshot import load_snapshot
    from stagecraft_cli.sim.catalog import get_task
    from stagecraft_cli.sim.workspace import Workspace

    snap, _ = load_snapshot(path)
    md = snap.metadata or {}
    missing = [k for k in ("task", "seed", "objects") if k not in md]
    if missing:
        raise BadInput("the snapshot does not say how to rebuild its scene (no "
                       f"{', '.join(missing)} in its metadata): --backend sim needs a "
                       "snapshot written by `stagecraft record --snapshot`", path=path)
    task = get_task(str(md["task"]))
    distractors = [o for o in md["objects"] if o not in task.task_objects]
    ws = Workspace(task, distractors, int(md["seed"]),
                   grasp_mode=str(md.get("grasp_mode", "weld")))
    if snap.inventory is not None:
        for o in snap.inventory.objects:
            if o.name not in ws.object_names or o.pose is None:
                continue
            now = np.array(ws.object_pose(o.name).position)
            if float(np.linalg.norm(now - np.array(o.pose.position))) > POSE_TOLERANCE:
                ws.close()
                raise BadInput(f"the rebuilt scene differs from the snapshot ({o.name} is "
                               f"{np.linalg.norm(now - np.array(o.pose.position)) * 1000:.0f} mm "
                               "away from where the snapshot has it)", path=path)
    return ws


class SimBackend(ArmBackend):
    """Drive a ``Workspace``: joint targets to its position servos, one row per 20 ms tick."""

    name = "sim"

    def __init__(self, ws, *, log_fps: float = 10.0, log_cameras=("front", "wrist"),
                 log_size: tuple[int, int] = (256, 192), owns_workspace: bool = False):
        from stagecraft_cli.sim.workspace import CONTROL_DT

        self.ws = ws
        self.dt = CONTROL_DT
        self.log_fps = log_fps
        self.log_cameras = tuple(log_cameras)
        self.log_size = log_size
        self._every = max(int(round(1.0 / (log_fps * CONTROL_DT))), 1)
        self._tick = 0
        self._owns = owns_workspace
        self._target_g = 0.08
        self.blocked_tolerance = 0.05  # rad of tracking error that means a collision

    @classmethod
    def from_snapshot(cls, path: str | Path, **kw) -> SimBackend:
        return cls(workspace_from_snapshot(path), owns_workspace=True, **kw)

    # ------------------------------------------------------------------ lifecycle
    def start(self, planner: Planner, log: MotionLog) -> None:
        super().start(planner, log)
        if abs(planner.dt - self.dt) > 1e-9:
            raise BadInput(f"motion.control_dt is {planner.dt} s but the simulator ticks every "
                           f"{self.dt} s")
        if planner.kin.dof != 7:
            raise BadInput("the simulated arm is a Panda (7 joints); the robot configuration "
                           f"has {planner.kin.dof}")
        self._target_g = self.ws.gripper_width
        self._sample(force=True)

    def finish(self) -> dict:
        out = {"sim_time_s": round(self.ws.time, 3)}
        if self._owns:
            self.ws.close()
        return out

    def sim_time(self) -> float:
        return self.ws.time

    # ------------------------------------------------------------------ logging
    def _sample(self, force: bool = False) -> None:
        if not force and self._tick % self._every:
            return
        frames = None
        if self.log.wants_frames and self.log_cameras:
            W, H = self.log_size
            frames = {c: self.ws.render(c, W, H, depth=True) for c in self.log_cameras}
        ws = self.ws
        self.log.sample(ws.time, ws.q, ws.gripper_width, ws.data.ctrl[:7].copy(),
                        self._target_g, frames)

    def _step(self) -> None:
        self.ws.step()
        self._tick += 1
        self._sample()

    # ------------------------------------------------------------------ ArmBackend
    def joint_positions(self) -> np.ndarray:
        return self.ws.q

    def follow(self, segment: Segment) -> None:
        ws = self.ws
        self._set_g(segment.gripper)
        for q in segment.q:
            ws.set_arm_targets(q)
            self._step()
        # let the servos catch up with the end pose (at most 0.4 s)
        for _ in range(20):
            if float(np.max(np.abs(ws.q - segment.q_end))) < 0.01:
                break
            self._step()
        err = float(np.max(np.abs(ws.q - segment.q_end)))
        if err > self.blocked_tolerance:
            hit = ", ".join(ws.touching_robot()) or "something"
            raise Blocked(f"{segment.label}: the arm stopped {err:.2f} rad short of its "
                          f"target, against {hit}")

    def _set_g(self, width: float) -> None:
        self._target_g = float(width)
        self.ws.set_gripper(width)

    def set_gripper(self, width: float, duration: float) -> None:
        self._set_g(width)
        for _ in range(max(int(round(duration / self.dt)), 1)):
            self._step()

    def close_and_hold(self, name: str, duration: float) -> Check:
        ws = self.ws
        self._set_g(0.0)
        held = None
        for _ in range(max(int(round(duration / self.dt)), 1)):
            self._step()
            held = self._held()
            if held == name:
                break
        # a few more ticks so the fingers squeeze
        for _ in range(5):
            self._step()
        held = self._held()
        ev = {"held": held, "gripper_width_m": round(float(ws.gripper_width), 4)}
        if held == name:
            return Check(True, f"holding {name}", ev)
        if held is not None:
            return Check(False, f"closed on {held}, not on {name}", ev)
        if ws.gripper_width < self.planner.config.robot.gripper_min_held:
            return Check(False, "the gripper closed on nothing", ev)
        return Check(False, f"{name} is not between the fingers", ev)

    def _held(self) -> str | None:
        ws = self.ws
        if ws.grasp_mode == "weld":
            return ws.attached
        both = ws.touching_both_fingers()
        return both[0] if both else None

    def holding(self, name: str) -> Check:
        held = self._held()
        ev = {"held": held, "gripper_width_m": round(float(self.ws.gripper_width), 4)}
        if held == name:
            return Check(True, f"holding {name}", ev)
        return Check(False, f"{name} is no longer held", ev)

    def present(self, name: str) -> bool | None:
        if name not in self.ws.object_names:
            return False
        z = self.ws.object_pose(name).position[2]
        return bool(not self.ws.in_bin(name) and z > -0.05)

    def bin_heights(self, cells, radius):
        """Front and wrist depth (the robot's own pixels left out): per cell the 95th
        percentile height of the points over the bin's inside within ``radius``; the higher
        of the two cameras."""
        from stagecraft_cli.sim.camera import deproject

        ws = self.ws
        b = self.planner.config.bin
        robot = [k for k, v in ws.segmentation_names.items() if v == "robot"]
        W, H = VERIFY_SIZE
        out: list[float | None] = [None] * len(cells)
        for cam in ("front", "wrist"):
            if cam not in ws.cameras:
                continue
            f = ws.render(cam, W, H, depth=True, segmentation=True)
            mask = (f.depth > 0) & ~np.isin(f.segmentation, robot)
            if not mask.any():
                continue
            p = deproject(f.depth, f.calibration, mask)
            p = p[(np.abs(p[:, 0] - b.center[0]) < b.inner_half[0])
                  & (np.abs(p[:, 1] - b.center[1]) < b.inner_half[1])]
            for i, (x, y) in enumerate(cells):
                q = p[np.hypot(p[:, 0] - x, p[:, 1] - y) < radius]
                if len(q) >= 20:
                    h = float(np.percentile(q[:, 2], 95)) - self.planner.config.workspace.table_z
                    out[i] = h if out[i] is None else max(out[i], h)
        return out

    def visible_in_workspace(self, name: str) -> int:
        """Pixels of ``name`` in a fresh front-camera segmentation whose 3D points lie in the
        configured workspace (the table area the policy works in), not in or over the bin."""
        from stagecraft_cli.sim.camera import deproject

        ws = self.ws
        ids = [k for k, v in ws.segmentation_names.items() if v == name]
        W, H = VERIFY_SIZE
        f = ws.render("front", W, H, depth=True, segmentation=True)
        mask = np.isin(f.segmentation, ids) & (f.depth > 0)
        if not mask.any():
            return 0
        pts = deproject(f.depth, f.calibration, mask)
        w, b = self.planner.config.workspace, self.planner.config.bin
        over_bin = ((np.abs(pts[:, 0] - b.center[0]) <= b.inner_half[0] + 0.03)
                    & (np.abs(pts[:, 1] - b.center[1]) <= b.inner_half[1] + 0.03))
        in_ws = ((pts[:, 0] >= w.x[0]) & (pts[:, 0] <= w.x[1]) & (pts[:, 1] >= w.y[0])
                 & (pts[:, 1] <= w.y[1]))
        return int((in_ws & ~over_bin).sum())

    def verify_removed(self, name: str) -> Check:
        ws = self.ws
        for _ in range(10):  # 0.2 s more to come to rest
            self._step()
        in_bin = bool(ws.in_bin(name))
        seen = self.visible_in_workspace(name)
        pos = [round(float(v), 4) for v in ws.object_pose(name).position]
        ev = {"in_bin": in_bin, "visible_in_workspace_px": seen, "position": pos}
        if in_bin and seen == 0:
            return Check(True, "in the bin; the front camera no longer shows it in the "
                         "workspace", ev)
        if not in_bin:
            return Check(False, f"not in the bin (it lies at {pos})", ev)
        return Check(False, f"in the bin, but {seen} px of it still show in the workspace", ev)
