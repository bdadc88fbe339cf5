"""The simulated tabletop: a Panda, a table, a gray bin, task objects and distractors.

Frames and units: every position is metres in the robot base frame (= MuJoCo world frame:
``panda_link0`` at the origin, x forward, y left, z up, the table top at z = 0); quaternions are
``[w, x, y, z]``; joint angles radians; time seconds. Images are RGB ``uint8`` (H, W, 3), depth
``float32`` metres along the optical axis (0 = nothing there), segmentation ``uint16`` ids (see
``segmentation_names``). Camera calibrations use the OpenCV optical convention.

Timing: physics at 500 Hz; one ``step()`` is one control tick of 20 ms (50 Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stagecraft_cli.episodes.model import CameraCalibration, Inventory, InventoryObject, Pose
from stagecraft_cli.errors import BadInput
from stagecraft_cli.sim import ensure_gl
from stagecraft_cli.sim import scene as S
from stagecraft_cli.sim.camera import calibration
from stagecraft_cli.sim.catalog import (
    ObjectSpec,
    TaskSpec,
    get_object,
    get_task,
    resolve_preset,
    scene_objects,
)
from stagecraft_cli.sim.placement import place

CONTROL_DT = 0.02
SUBSTEPS = int(round(CONTROL_DT / S.PHYSICS_DT))



@dataclass
class CameraFrame:
    """One camera's images at one instant, with its exact calibration."""

    rgb: np.ndarray
    depth: np.ndarray | None
    segmentation: np.ndarray | None
    calibration: CameraCalibration


@dataclass
class Observation:
    """What a policy may see: time, proprioception and camera frames (no object poses)."""

    time: float
    q: np.ndarray  # (7,) arm joint angles, rad
    gripper: float  # finger opening, m (0 closed .. 0.08 open)
    frames: dict[str, CameraFrame] = field(default_factory=dict)

    @property
    def state(self) -> np.ndarray:
        return np.concatenate([self.q, [self.gripper]]).astype(np.float32)


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


class Workspace:
    """A seeded scene of one task with distractors, and the primitives that act on it.

    ``Workspace("red_cup", ["orange_cup"], seed=3)`` or ``Workspace.from_preset("red_cup",
    "Two", seed=3)``. The same (task, objects, seed) gives the same initial scene and, driven by
    the same actions, the same episode bit for bit.

    ``grasp_mode="weld"`` (default) attaches an object with a weld equality when the closing
    fingers touch it on both sides, as RLBench does; ``"physical"`` leaves grasps to friction.
    """

    def __init__(self, task: str | TaskSpec = "red_cup", objects: list[str] | tuple[str, ...] = (),
                 seed: int = 0, *, grasp_mode: str = "weld",
                 max_render: tuple[int, int] = (640, 480)):
        ensure_gl()
        import mujoco

        self._mj = mujoco
        self.task = task if isinstance(task, TaskSpec) else get_task(task)
        if grasp_mode not in ("weld", "physical"):
            raise BadInput(f"grasp mode must be 'weld' or 'physical', not {grasp_mode!r}")
        self.grasp_mode = grasp_mode
        self.seed = int(seed)
        self.object_names: tuple[str, ...] = scene_objects(self.task, tuple(objects))
        self.distractors: tuple[str, ...] = self.object_names[2:]
        self.specs: dict[str, ObjectSpec] = {n: get_object(n) for n in self.object_names}
        self.model = S.build_model(list(self.specs.values()),
                                   physical_grasp=grasp_mode == "physical", max_render=max_render)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._arm_qadr = np.array([m.joint(j).qposadr[0] for j in S.ARM_JOINTS])
        self._arm_dadr = np.array([m.joint(j).dofadr[0] for j in S.ARM_JOINTS])
        self._finger_qadr = np.array([m.joint(j).qposadr[0] for j in S.FINGER_JOINTS])
        self._obj_body = {n: m.body(n).id for n in self.object_names}
        self._obj_qadr = {n: m.joint(f"{n}/joint").qposadr[0] for n in self.object_names}
        self._obj_dadr = {n: m.joint(f"{n}/joint").dofadr[0] for n in self.object_names}
        self._weld = {n: m.equality(f"{n}/grasp").id for n in self.object_names}
        self._hand = m.body(S.HAND_BODY).id
        self._tcp = m.body(S.TCP_FRAME).id
        self._fingers = (m.body("panda_leftfinger").id, m.body("panda_rightfinger").id)
        self._body_obj = {b: n for n, b in self._obj_body.items()}
        # segmentation ids per geom
        seg = np.zeros(m.ngeom, dtype=np.uint16)
        self.segmentation_names: dict[int, str] = {S.SEG_TABLE: "table", S.SEG_ROBOT: "robot",
                                                   S.SEG_BIN: "bin"}
        obj_seg = {n: S.OBJECT_SEG_BASE + i for i, n in enumerate(self.object_names)}
        self.segmentation_names.update({v: k for k, v in obj_seg.items()})
        for g in range(m.ngeom):
            b = int(m.geom_bodyid[g])
            name = m.geom(g).name
            if b in self._body_obj:
                seg[g] = obj_seg[self._body_obj[b]]
            elif m.body(b).name.startswith("panda_"):
                seg[g] = S.SEG_ROBOT
            elif name.startswith("bin/"):
                seg[g] = S.SEG_BIN
            elif name == "table":
                seg[g] = S.SEG_TABLE
        self._geom_seg = seg
        self._renderer = None  # a render.CameraRenderer, made on first use
        self._camera_ids = {c: m.camera(c).id for c in S.CAMERAS}
        self._far_depth = 0.999 * float(m.vis.map.zfar * m.stat.extent)
        self.attached: str | None = None
        self._gripper_cmd = S.MAX_FINGER
        self._bin_drops = 0
        self.placements = place(self.task, self.object_names, self.seed)
        self.reset()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_preset(cls, task: str, preset: str, seed: int = 0, **kw) -> Workspace:
        t = get_task(task)
        return cls(t, resolve_preset(t, preset), seed, **kw)

    def reset(self) -> Observation:
        """Back to the seeded initial scene (arm at home, gripper open), settled for 0.2 s."""
        mj = self._mj
        m, d = self.model, self.data
        mj.mj_resetData(m, d)
        d.eq_active[:] = m.eq_active0
        for n, (x, y, yaw) in self.placements.items():
            a = self._obj_qadr[n]
            d.qpos[a:a + 3] = [x, y, 0.0005]
            d.qpos[a + 3:a + 7] = _yaw_quat(yaw)
        d.qpos[self._arm_qadr] = S.HOME_Q
        d.qpos[self._finger_qadr] = S.MAX_FINGER
        d.ctrl[:7] = S.HOME_Q
        d.ctrl[7] = S.MAX_FINGER
        self._gripper_cmd = S.MAX_FINGER
        self.attached = None
        self._bin_drops = 0
        mj.mj_forward(m, d)
        mj.mj_step(m, d, 100)
        d.time = 0.0
        mj.mj_forward(m, d)
        return self.observe(cameras=())

    # ------------------------------------------------------------------ acting
    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def q(self) -> np.ndarray:
        """Arm joint angles (7,), rad."""
        return self.data.qpos[self._arm_qadr].copy()

    @property
    def gripper_width(self) -> float:
        """Distance between the fingers, m."""
        return float(self.data.qpos[self._finger_qadr].sum())

    def set_arm_targets(self, q) -> None:
        """Joint position targets (7,) for the arm servos, rad (clipped to the joint limits)."""
        q = np.asarray(q, dtype=float).reshape(7)
        lo, hi = self.model.jnt_range[:7, 0], self.model.jnt_range[:7, 1]
        self.data.ctrl[:7] = np.clip(q, lo, hi)

    def set_gripper(self, width: float) -> None:
        """Gripper opening target, m (0 = closed, 0.08 = open). Opening releases a weld grasp."""
        w = float(np.clip(width, 0.0, 2 * S.MAX_FINGER))
        if w > self._gripper_cmd + 1e-6 and self.attached is not None:
            self.release()
        self._gripper_cmd = w / 2
        self.data.ctrl[7] = w / 2

    def open_gripper(self) -> None:
        self.set_gripper(2 * S.MAX_FINGER)

    def close_gripper(self) -> None:
        self.set_gripper(0.0)

    @property
    def action(self) -> np.ndarray:
        """The current command: 7 joint targets (rad) + gripper width target (m), float32."""
        return np.concatenate([self.data.ctrl[:7], [2 * self.data.ctrl[7]]]).astype(np.float32)

    def step(self, ticks: int = 1) -> None:
        """Advance ``ticks`` control ticks of 20 ms each (10 physics steps of 2 ms)."""
        mj = self._mj
        for _ in range(ticks):
            mj.mj_step(self.model, self.data, SUBSTEPS)
            if (self.grasp_mode == "weld" and self.attached is None
                    and self._gripper_cmd < S.MAX_FINGER - 1e-6):
                touched = self.touching_both_fingers()
                if touched:
                    self._attach(touched[0])

    def touching_both_fingers(self) -> list[str]:
        """Objects in contact with both fingers right now."""
        d = self.data
        left: set[str] = set()
        right: set[str] = set()
        bid = self.model.geom_bodyid
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = int(bid[c.geom1]), int(bid[c.geom2])
            for fb, ob in ((b1, b2), (b2, b1)):
                if ob in self._body_obj:
                    if fb == self._fingers[0]:
                        left.add(self._body_obj[ob])
                    elif fb == self._fingers[1]:
                        right.add(self._body_obj[ob])
        return sorted(left & right)

    def touching_robot(self) -> list[str]:
        """Objects in contact with any robot link right now."""
        d = self.data
        out: set[str] = set()
        bid = self.model.geom_bodyid
        for i in range(d.ncon):
            c = d.contact[i]
            for a, b in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                ob = int(bid[b])
                if ob in self._body_obj and self._geom_seg[a] == S.SEG_ROBOT:
                    out.add(self._body_obj[ob])
        return sorted(out)

    def _attach(self, name: str) -> None:
        mj = self._mj
        m, d = self.model, self.data
        eq = self._weld[name]
        hand_p, hand_q = d.xpos[self._hand], d.xquat[self._hand]
        ob = self._obj_body[name]
        inv = np.zeros(4)
        mj.mju_negQuat(inv, hand_q)
        rel_p = np.zeros(3)
        mj.mju_rotVecQuat(rel_p, d.xpos[ob] - hand_p, inv)
        rel_q = np.zeros(4)
        mj.mju_mulQuat(rel_q, inv, d.xquat[ob])
        m.eq_data[eq, 0:3] = 0.0  # anchor at body2's origin
        m.eq_data[eq, 3:6] = rel_p
        m.eq_data[eq, 6:10] = rel_q
        m.eq_data[eq, 10] = 1.0
        d.eq_active[eq] = 1
        self.attached = name

    def grasp(self, name: str | None = None, timeout: float = 0.8) -> str | None:
        """Close the gripper and wait until an object is held (``name``, or any when None).

        Returns the held object's name, or None (then the gripper is left closed on nothing
        or on the wrong object; ``release()`` to open)."""
        self.close_gripper()
        for _ in range(int(timeout / CONTROL_DT)):
            self.step()
            held = self.attached if self.grasp_mode == "weld" else self._physically_held()
            if held is not None and (name is None or held == name):
                return held
        return None

    def _physically_held(self) -> str | None:
        both = self.touching_both_fingers()
        return both[0] if both else None

    def release(self) -> None:
        """Drop whatever a weld holds (the gripper command is left to ``set_gripper``)."""
        if self.attached is not None:
            self.data.eq_active[self._weld[self.attached]] = 0
            self.attached = None

    # ------------------------------------------------------------------ ground truth
    def object_pose(self, name: str) -> Pose:
        """Pose of an object's body origin (bottom centre) in the base frame."""
        b = self._body(name)
        return Pose(position=tuple(float(v) for v in self.data.xpos[b]),
                    quaternion=tuple(float(v) for v in self.data.xquat[b]))

    def object_velocity(self, name: str) -> float:
        """Linear speed of an object, m/s."""
        a = self._obj_dadr[self._check(name)]
        return float(np.linalg.norm(self.data.qvel[a:a + 3]))

    def _check(self, name: str) -> str:
        if name not in self._obj_body:
            raise BadInput(f"no object {name!r} in this scene (has {', '.join(self.object_names)})")
        return name

    def _body(self, name: str) -> int:
        return self._obj_body[self._check(name)]

    def inventory(self) -> Inventory:
        """Every object in the scene now (fixtures excluded) with its pose, source 'sim'."""
        return Inventory(objects=[InventoryObject(name=n, description=self.specs[n].description,
                                                  pose=self.object_pose(n))
                                  for n in self.object_names], source="sim")

    def in_bin(self, name: str) -> bool:
        """Whether the object's origin lies inside the bin (walls' inner faces, below the rim)."""
        x, y, z = self.data.xpos[self._body(name)]
        return (abs(x - S.BIN_CENTER[0]) < S.BIN_INNER[0] and abs(y - S.BIN_CENTER[1])
                < S.BIN_INNER[1] and z < S.BIN_HEIGHT)

    def in_container(self, name: str, container: str) -> bool:
        """Whether ``name`` stands inside the cup/bowl ``container``, not held."""
        s = self.specs[container]
        c = self.data.xpos[self._body(container)]
        p = self.data.xpos[self._body(name)]
        inner = s.size[0] - s.size[1]
        return (math.hypot(p[0] - c[0], p[1] - c[1]) < inner - 0.25 * self.specs[name].radius
                and c[2] - 0.01 < p[2] < c[2] + 0.8 * s.height and self.attached != name)

    def success(self) -> bool:
        """The task's outcome from the physical state: target inside the container, let go,
        and resting (speed under 5 cm/s)."""
        t, c = self.task.task_objects
        return self.in_container(t, c) and self.object_velocity(t) < 0.05

    def bin_drop_point(self) -> tuple[float, float, float]:
        """Next point (base frame) over the bin to drop into: spread over a 2x2 grid so dropped
        objects do not land on each other."""
        k = self._bin_drops % 4
        self._bin_drops += 1
        dx = (-0.05, 0.05)[k % 2]
        dy = (-0.05, 0.05)[k // 2]
        return (S.BIN_CENTER[0] + dx, S.BIN_CENTER[1] + dy, S.BIN_HEIGHT + 0.12)

    def teleport_to_bin(self, name: str, settle: float = 0.5) -> bool:
        """Oracle removal: put the object into the bin without the arm, let it settle.
        Returns ``in_bin(name)``."""
        if self.attached == name:
            self.release()
        x, y, _ = self.bin_drop_point()
        a = self._obj_qadr[self._check(name)]
        self.data.qpos[a:a + 3] = [x, y, 0.03]
        self.data.qvel[self._obj_dadr[name]:self._obj_dadr[name] + 6] = 0
        self._mj.mj_forward(self.model, self.data)
        self.step(int(settle / CONTROL_DT))
        return self.in_bin(name)

    # ------------------------------------------------------------------ cameras
    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(S.CAMERAS)

    def _camera_renderer(self):
        r = self._renderer
        if r is None:
            from stagecraft_cli.sim.render import CameraRenderer

            r = self._renderer = CameraRenderer(self.model)
        return r

    def render(self, camera: str, width: int = 256, height: int = 192, *, depth: bool = True,
               segmentation: bool = False) -> CameraFrame:
        """Render one camera now: RGB, optional depth (m) and segmentation ids.

        One render pass for RGB with or without depth; segmentation adds a second."""
        cid = self._camera_ids.get(camera)
        if cid is None:
            raise BadInput(f"unknown camera {camera!r} (known: {', '.join(S.CAMERAS)})")
        rgb, dep, geom = self._camera_renderer().render(self.data, cid, width, height,
                                                        depth=depth, segmentation=segmentation)
        seg = None
        if geom is not None:
            hit = geom >= 0
            seg = np.zeros((height, width), dtype=np.uint16)
            seg[hit] = self._geom_seg[geom[hit]]
        if dep is not None:
            # nothing drawn there: the far clipping plane
            dep[dep >= self._far_depth] = 0.0
        return CameraFrame(rgb=rgb, depth=dep, segmentation=seg,
                           calibration=calibration(self.model, self.data, camera, width, height))

    def observe(self, cameras=("front", "wrist"), width: int = 256, height: int = 192, *,
                depth: bool = True, segmentation: bool = False) -> Observation:
        """Proprioception plus the named cameras' frames."""
        frames = {c: self.render(c, width, height, depth=depth, segmentation=segmentation)
                  for c in cameras}
        return Observation(time=self.time, q=self.q, gripper=self.gripper_width, frames=frames)

    def snapshot(self, path: str | Path, *, width: int = 640, height: int = 480,
                 force: bool = False, metadata: dict | None = None):
        """Write the scene as it is now: ``<stem>.png`` (front RGB) and the sidecar files of
        ``stagecraft_cli.episodes.snapshot``. Returns the ``Snapshot`` written."""
        from stagecraft_cli.episodes.snapshot import write_snapshot

        obs = self.observe(self.cameras, width, height, depth=True, segmentation=True)
        meta = {"task": self.task.name, "seed": self.seed, "objects": list(self.object_names),
                "grasp_mode": self.grasp_mode}
        meta.update(metadata or {})
        return write_snapshot(path, obs.frames, main_camera="front", task=self.task.instruction,
                              inventory=self.inventory(), segmentation=self.segmentation_names,
                              metadata=meta, force=force)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> Workspace:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
