"""Scene assembly: the Panda from the example-robot-data URDF, a table, a gray bin, two cameras
and the catalog objects, compiled into one MuJoCo model.

Frames: the world frame *is* the robot base frame (``panda_link0`` at the origin, x forward, z up);
the table top is the plane z = 0. Units: metres, radians, seconds, kilograms.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from stagecraft_cli.sim.catalog import ObjectSpec

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
HOME_Q = (0.0, -0.6, 0.0, -2.3, 0.0, 1.7, math.pi / 4)
TCP_FRAME = "panda_hand_tcp"
HAND_BODY = "panda_hand"
MAX_FINGER = 0.04  # m, each finger; the gripper opens to 2 * MAX_FINGER

# fixtures (not part of any inventory)
TABLE_X = (-0.35, 1.05)
TABLE_Y = (-0.75, 0.75)
BIN_CENTER = (0.05, 0.52)
BIN_INNER = (0.13, 0.13)  # half extents of the inside (m)
BIN_HEIGHT = 0.12
BIN_WALL = 0.01

PHYSICS_DT = 0.002  # 500 Hz

# segmentation ids of fixtures; object i (in scene order) gets OBJECT_SEG_BASE + i
SEG_NONE, SEG_TABLE, SEG_ROBOT, SEG_BIN = 0, 1, 2, 3
OBJECT_SEG_BASE = 10


@dataclass(frozen=True)
class CameraSpec:
    """A camera; ``pos`` and ``target`` in the base frame for fixed cameras. ``fovy`` in degrees."""

    name: str
    fovy: float
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    body: str | None = None  # mounted on this body (then pos is in that body's frame)


FRONT = CameraSpec("front", 50.0, pos=(1.22, 0.0, 0.70), target=(0.46, 0.0, 0.03))
WRIST = CameraSpec("wrist", 70.0, pos=(0.055, 0.0, 0.02), body=HAND_BODY)
CAMERAS = {c.name: c for c in (FRONT, WRIST)}


def _panda_dir() -> Path:
    import sys

    for base in [Path(p) for p in sys.path] + [Path(sys.prefix) / "lib"]:
        cand = base / "cmeel.prefix/share/example-robot-data/robots/panda_description"
        if (cand / "urdf/panda.urdf").is_file():
            return cand
    from stagecraft_cli.errors import BadInput

    raise BadInput("example-robot-data is not installed (pip install 'stagecraft-cli[sim]')")


def panda_urdf_path() -> Path:
    """The example-robot-data Panda URDF: the file MuJoCo and Pinocchio both load."""
    return _panda_dir() / "urdf/panda.urdf"


@lru_cache(maxsize=1)
def _urdf_text() -> str:
    d = _panda_dir()
    txt = (d / "urdf/panda.urdf").read_text()
    txt = txt.replace("package://example-robot-data/robots/panda_description/", f"{d}/")
    return re.sub(r"(<robot[^>]*>)",
                  r'\1<mujoco><compiler discardvisual="true" fusestatic="false" '
                  r'strippath="false"/></mujoco>', txt, count=1)


def _look_at_quat(pos, target) -> list[float]:
    """MuJoCo camera orientation (looks along its -z, y up) looking from pos at target."""
    fwd = np.asarray(target, float) - np.asarray(pos, float)
    fwd /= np.linalg.norm(fwd)
    z = -fwd
    x = np.cross(np.array([0.0, 0.0, 1.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return _mat_to_quat(np.stack([x, y, z], axis=1))


def _mat_to_quat(R: np.ndarray) -> list[float]:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).reshape(9))
    return q.tolist()


def _add_ring(body, spec: ObjectSpec, rgba, n: int = 14) -> None:
    """A cup or bowl: a ring of box walls plus a bottom disc; body origin at the bottom centre."""
    import mujoco

    R, t, h = spec.size
    half_w = R * math.tan(math.pi / n) * 1.02
    r_mid = R - t / 2
    for k in range(n):
        a = 2 * math.pi * k / n
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[t / 2, half_w, h / 2 - 0.001],
                      pos=[r_mid * math.cos(a), r_mid * math.sin(a), h / 2 + 0.0005],
                      quat=[math.cos(a / 2), 0, 0, math.sin(a / 2)], rgba=rgba)
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[R - 0.002, 0.004, 0],
                  pos=[0, 0, 0.004], rgba=rgba)
    # only the bottom disc touches the table (the walls start 1 mm above it): fewer contacts


def _add_object_geoms(body, spec: ObjectSpec) -> None:
    import mujoco

    rgba = list(spec.rgba)
    G = mujoco.mjtGeom
    if spec.shape in ("cup", "bowl"):
        _add_ring(body, spec, rgba, n=14 if spec.shape == "cup" else 20)
    elif spec.shape == "box":
        body.add_geom(type=G.mjGEOM_BOX, size=list(spec.size), pos=[0, 0, spec.size[2]], rgba=rgba)
    elif spec.shape == "cylinder":
        body.add_geom(type=G.mjGEOM_CYLINDER, size=[spec.size[0], spec.size[1], 0],
                      pos=[0, 0, spec.size[1]], rgba=rgba)
    elif spec.shape == "sphere":
        # high torsional/rolling friction so a ball stays where it was put
        body.add_geom(type=G.mjGEOM_SPHERE, size=[spec.size[0], 0, 0], pos=[0, 0, spec.size[0]],
                      rgba=rgba, condim=6, friction=[1.0, 0.05, 0.05])
    elif spec.shape == "capsule":
        # lying flat along the body x axis
        r, hl = spec.size
        body.add_geom(type=G.mjGEOM_CAPSULE, size=[r, hl, 0], pos=[0, 0, r],
                      quat=[math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0], rgba=rgba)
    else:  # pragma: no cover
        raise ValueError(spec.shape)


def _object_height(spec: ObjectSpec) -> float:
    if spec.shape == "capsule":
        return 2 * spec.size[0]
    return spec.height


def build_model(objects: list[ObjectSpec], *, physical_grasp: bool = False,
                max_render: tuple[int, int] = (640, 480)):
    """Compile the scene. Returns the ``mujoco.MjModel``.

    Objects get a free joint each, named ``<name>/joint``, and a (disabled) weld equality to the
    hand named ``<name>/grasp``; the fingers are coupled by a joint equality.
    """
    import mujoco

    spec = mujoco.MjSpec.from_string(_urdf_text())
    spec.modelname = "stagecraft_tabletop"
    # the URDF's DAE visuals are gone once parsed; keep our own visual-only geoms
    spec.compiler.discardvisual = False
    spec.option.timestep = PHYSICS_DT
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if physical_grasp:
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = 10
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0
    spec.visual.global_.offwidth = max_render[0]
    spec.visual.global_.offheight = max_render[1]
    spec.visual.map.znear = 0.01
    spec.visual.headlight.ambient = [0.45, 0.45, 0.45]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]

    # the robot: damping, armature, gravity compensation, position servos
    for j in spec.joints:
        if j.name in ARM_JOINTS:
            j.damping = [2.0, 0.0, 0.0]
            j.armature = 0.1
        elif j.name in FINGER_JOINTS:
            j.damping = [5.0, 0.0, 0.0]
            j.armature = 0.01
    for b in spec.bodies:
        if b.name.startswith("panda_"):
            b.gravcomp = 1.0
    for g in spec.geoms:
        g.rgba = [0.92, 0.92, 0.94, 1]
        if physical_grasp and g.parent.name in ("panda_leftfinger", "panda_rightfinger"):
            g.condim = 4
            g.friction = [1.5, 0.005, 0.0001]
    for k, jn in enumerate(ARM_JOINTS):
        kp = 1800.0 if k < 4 else 600.0
        a = spec.add_actuator(name=f"{jn}/servo", target=jn, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=kp, kv=0.08 * kp if k < 4 else 0.06 * kp)
        a.forcelimited = 1
        a.forcerange = [-87, 87] if k < 4 else [-12, 12]
    g = spec.add_actuator(name="gripper/servo", target=FINGER_JOINTS[0],
                          trntype=mujoco.mjtTrn.mjTRN_JOINT)
    g.set_to_position(kp=400.0, kv=20.0)
    g.ctrllimited = 1
    g.ctrlrange = [0.0, MAX_FINGER]
    g.forcelimited = 1
    g.forcerange = [-40, 40]
    spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name="fingers", name1=FINGER_JOINTS[1],
                      name2=FINGER_JOINTS[0], objtype=mujoco.mjtObj.mjOBJ_JOINT)

    wb = spec.worldbody
    G = mujoco.mjtGeom
    wb.add_light(name="sun", pos=[0.4, 0, 2.0], dir=[0, 0, -1],
                 type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, diffuse=[0.5, 0.5, 0.5],
                 castshadow=False)
    wb.add_geom(name="floor", type=G.mjGEOM_PLANE, size=[3, 3, 0.1], pos=[0, 0, -0.75],
                rgba=[0.35, 0.36, 0.38, 1], contype=0, conaffinity=0)
    # the table collides as a plane (cheap contacts; objects never leave the top) and renders
    # as a box; the plane sits in geom group 3, which cameras do not draw
    wb.add_geom(name="table/plane", type=G.mjGEOM_PLANE, size=[2, 2, 0.1], pos=[0, 0, 0],
                group=3)
    tx, ty = TABLE_X, TABLE_Y
    wb.add_geom(name="table", type=G.mjGEOM_BOX,
                size=[(tx[1] - tx[0]) / 2, (ty[1] - ty[0]) / 2, 0.02],
                pos=[(tx[0] + tx[1]) / 2, (ty[0] + ty[1]) / 2, -0.02], rgba=[0.70, 0.68, 0.64, 1],
                contype=0, conaffinity=0)
    bx, by = BIN_CENTER
    ix, iy = BIN_INNER
    gray = [0.45, 0.46, 0.48, 1]
    wb.add_geom(name="bin/bottom", type=G.mjGEOM_BOX, size=[ix + BIN_WALL, iy + BIN_WALL, 0.005],
                pos=[bx, by, 0.005], rgba=gray)
    for k, (dx, dy, sx, sy) in enumerate([(ix + BIN_WALL / 2, 0, BIN_WALL / 2, iy + BIN_WALL),
                                          (-ix - BIN_WALL / 2, 0, BIN_WALL / 2, iy + BIN_WALL),
                                          (0, iy + BIN_WALL / 2, ix, BIN_WALL / 2),
                                          (0, -iy - BIN_WALL / 2, ix, BIN_WALL / 2)]):
        wb.add_geom(name=f"bin/wall{k}", type=G.mjGEOM_BOX, size=[sx, sy, BIN_HEIGHT / 2],
                    pos=[bx + dx, by + dy, BIN_HEIGHT / 2], rgba=gray)

    for cam in CAMERAS.values():
        if cam.body is None:
            wb.add_camera(name=cam.name, pos=list(cam.pos), quat=_look_at_quat(cam.pos, cam.target),
                          fovy=cam.fovy)
        else:
            body = next(b for b in spec.bodies if b.name == cam.body)
            # looks along the hand's +z (the fingers' direction): camera -z = hand +z
            body.add_camera(name=cam.name, pos=list(cam.pos), quat=[0, 1, 0, 0], fovy=cam.fovy)

    for o in objects:
        body = wb.add_body(name=o.name, pos=[0, 0, 0])
        body.add_freejoint(name=f"{o.name}/joint")
        _add_object_geoms(body, o)
        # mass spread over the geoms by volume
        for gg in body.geoms:
            gg.density = 0.0
        body.geoms[0].density = 1.0
        inertia_mass = o.mass
        body.mass = inertia_mass
        body.explicitinertial = True
        h = _object_height(o)
        r = max(o.radius, 0.01)
        body.ipos = [0, 0, h / 2]
        body.inertia = [o.mass * (3 * r * r + h * h) / 12] * 2 + [o.mass * r * r / 2]
        spec.add_equality(type=mujoco.mjtEq.mjEQ_WELD, name=f"{o.name}/grasp", name1=HAND_BODY,
                          name2=o.name, objtype=mujoco.mjtObj.mjOBJ_BODY, active=False)
    return spec.compile()
