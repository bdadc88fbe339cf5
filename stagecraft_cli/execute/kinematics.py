"""Kinematics of a serial arm from its URDF (Pinocchio): forward kinematics to a tool frame and
damped-least-squares inverse kinematics with joint limits, warm starts and restarts.

Frames: every pose is expressed in the robot's *base frame* (``base_frame``, default the URDF's
root link, e.g. ``panda_link0``); positions metres, rotations 3x3 matrices (``base_R_tcp``),
joint angles radians. The solved joints are the ones on the chain from the base to the tool
frame (``arm_joints``); any other joint (the Panda's fingers) is held at ``fixed_q``.

``Kinematics`` is a superset of ``stagecraft_cli.sim.kinematics.PandaIK``: ``fk(q)`` returns
(position, rotation) and ``solve(position, rotation, q0)`` returns (q, position error), so either
can stand in for the other.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stagecraft_cli.errors import BadInput

DEFAULT_TCP = "panda_hand_tcp"


def top_down(yaw: float) -> np.ndarray:
    """``base_R_tcp`` of a tool pointing straight down (tool z = base -z) whose x axis lies at
    angle ``yaw`` in the base xy plane (a parallel gripper then closes along yaw + pi/2)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (rad) of the rotation taking ``R_a`` to ``R_b``."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(math.acos(max(-1.0, min(1.0, c))))


def resolve_urdf(spec: str | Path | None) -> Path:
    """``None`` or ``example-robot-data:panda`` -> the packaged Panda URDF; else a file path."""
    if spec is None or str(spec) in ("example-robot-data:panda", "panda"):
        from stagecraft_cli.sim.scene import panda_urdf_path

        return panda_urdf_path()
    p = Path(spec).expanduser()
    if not p.is_file():
        raise BadInput("URDF not found", path=p)
    return p


@dataclass
class IKResult:
    """One solve: joints of ``arm_joints``, errors at the end, and whether they meet the
    tolerances (``converged``) with every joint inside its limits (always, by construction)."""

    q: np.ndarray
    position_error: float  # m
    rotation_error: float  # rad
    iterations: int
    converged: bool
    restarts: int = 0


class Kinematics:
    """FK and IK of the chain from ``base_frame`` to ``tcp_frame`` of the URDF at ``urdf``."""

    def __init__(self, urdf: str | Path | None = None, *, tcp_frame: str = DEFAULT_TCP,
                 base_frame: str | None = None, fixed_q: dict[str, float] | None = None,
                 damping: float = 1e-4, max_iter: int = 100, tol: float = 1e-5,
                 rot_tol: float = 1e-4, max_step: float = 0.4, restarts: int = 6,
                 posture=None, posture_gain: float = 0.1, seed: int = 0):
        import pinocchio as pin

        self._pin = pin
        self.urdf = resolve_urdf(urdf)
        try:
            self.model = pin.buildModelFromUrdf(str(self.urdf))
        except Exception as e:  # pinocchio raises plain RuntimeError/ValueError
            raise BadInput(f"cannot load the URDF ({str(e).splitlines()[0]})",
                           path=self.urdf) from None
        self.data = self.model.createData()
        self.tcp_frame = tcp_frame
        if not self.model.existFrame(tcp_frame):
            raise BadInput(f"the URDF has no frame {tcp_frame!r} for the TCP (frames: "
                           f"{', '.join(f.name for f in self.model.frames[1:])})", path=self.urdf)
        self.frame = self.model.getFrameId(tcp_frame)
        self.base_frame = base_frame or self.model.frames[1].name
        if not self.model.existFrame(self.base_frame):
            raise BadInput(f"the URDF has no base frame {self.base_frame!r}", path=self.urdf)
        self._base = self.model.getFrameId(self.base_frame)
        # the chain: joints from the tool frame's parent up to the root
        chain = []
        j = self.model.frames[self.frame].parentJoint
        while j > 0:
            if self.model.joints[j].nq == 1:
                chain.append(j)
            elif self.model.joints[j].nq > 1:
                raise BadInput(f"joint {self.model.names[j]} has {self.model.joints[j].nq} "
                               "coordinates; only 1-DoF joints are supported", path=self.urdf)
            j = self.model.parents[j]
        chain.reverse()
        if not chain:
            raise BadInput(f"no movable joint between the root and {tcp_frame!r}",
                           path=self.urdf)
        self.arm_joints: tuple[str, ...] = tuple(self.model.names[j] for j in chain)
        self._qidx = np.array([self.model.joints[j].idx_q for j in chain])
        self._vidx = np.array([self.model.joints[j].idx_v for j in chain])
        self.dof = len(chain)
        self.lower = self.model.lowerPositionLimit[self._qidx].copy()
        self.upper = self.model.upperPositionLimit[self._qidx].copy()
        self.velocity_limit = self.model.velocityLimit[self._vidx].copy()
        # joints off the chain (a Panda's fingers) at their upper limit when it is finite (open
        # fingers, as PandaIK), else neutral; ``fixed_q`` overrides by joint name
        self._q_full = pin.neutral(self.model)
        hi = self.model.upperPositionLimit
        for i in sorted(set(range(self.model.nq)) - set(self._qidx.tolist())):
            if math.isfinite(hi[i]) and abs(hi[i]) < 1e3:
                self._q_full[i] = hi[i]
        for n, v in (fixed_q or {}).items():
            if not self.model.existJointName(n):
                raise BadInput(f"fixed joint {n!r} is not in the URDF", path=self.urdf)
            self._q_full[self.model.joints[self.model.getJointId(n)].idx_q] = float(v)
        self.damping = damping
        self.max_iter = max_iter
        self.tol = tol
        self.rot_tol = rot_tol
        self.max_step = max_step
        self.restarts = restarts
        # redundancy: the first step of a solve also moves towards ``posture`` inside the task's
        # null space (so warm-started paths do not drift towards the limits)
        self.posture = (0.5 * (self.lower + self.upper) if posture is None
                        else np.asarray(posture, float).reshape(self.dof))
        self.posture_gain = posture_gain
        self._eye6 = np.eye(6)
        self._rng = np.random.default_rng(seed)
        # base_T_root: poses are given in the base frame, Pinocchio works in the root's
        pin.forwardKinematics(self.model, self.data, self._q_full)
        root_T_base = pin.updateFramePlacement(self.model, self.data, self._base)
        if self.model.frames[self._base].parentJoint != 0:
            raise BadInput(f"base frame {self.base_frame!r} moves with a joint; it must be "
                           "fixed to the root", path=self.urdf)
        self._root_T_base = root_T_base.copy()
        self._base_T_root = root_T_base.inverse()
        self.stats = {"solves": 0, "iterations": 0, "seconds": 0.0}

    # ------------------------------------------------------------------ forward
    def _full(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape[0] != self.dof:
            raise BadInput(f"expected {self.dof} joint values ({', '.join(self.arm_joints)}), "
                           f"got {q.shape[0]}")
        full = self._q_full.copy()
        full[self._qidx] = q
        return full

    def fk(self, q) -> tuple[np.ndarray, np.ndarray]:
        """``base_T_tcp`` at joints ``q``: (position (3,), rotation (3, 3)) in the base frame."""
        pin = self._pin
        pin.forwardKinematics(self.model, self.data, self._full(q))
        M = self._base_T_root * pin.updateFramePlacement(self.model, self.data, self.frame)
        return M.translation.copy(), M.rotation.copy()

    def within_limits(self, q, margin: float = 0.0) -> bool:
        q = np.asarray(q, float)
        return bool(np.all(q >= self.lower + margin - 1e-9) and np.all(q <= self.upper - margin
                                                                       + 1e-9))

    # ------------------------------------------------------------------ inverse
    def _solve_once(self, target, q0: np.ndarray) -> tuple[np.ndarray, float, float, int]:
        """Levenberg-Marquardt style DLS from ``q0``; the error is taken in the root frame at
        the TCP (LOCAL_WORLD_ALIGNED), so its angular part matches the Jacobian's."""
        pin = self._pin
        m, d, f = self.model, self.data, self.frame
        q = self._q_full.copy()
        idx, vidx = self._qidx, self._vidx
        q[idx] = np.clip(q0, self.lower, self.upper)
        Rt, pt = target.rotation, target.translation
        eye = self._eye6
        e = np.empty(6)
        pe = re = math.inf
        for it in range(self.max_iter + 1):
            pin.forwardKinematics(m, d, q)
            cur = pin.updateFramePlacement(m, d, f)
            e[:3] = pt - cur.translation
            e[3:] = pin.log3(Rt @ cur.rotation.T)
            pe = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
            re = math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5])
            if (pe < self.tol and re < self.rot_tol) or it == self.max_iter:
                break
            J = pin.computeFrameJacobian(m, d, q, f, pin.LOCAL_WORLD_ALIGNED)[:, vidx]
            A = J @ J.T
            A += (self.damping + 0.05 * (pe + 0.1 * re) ** 2) * eye
            if it == 0 and self.posture_gain > 0 and self.dof > 6:
                z = self.posture_gain * (self.posture - q[idx])
                y = np.linalg.solve(A, e - J @ z)
                dq = J.T @ y + z
            else:
                dq = J.T @ np.linalg.solve(A, e)
            n = float(np.abs(dq).max())
            if n > self.max_step:
                dq *= self.max_step / n
            qa = q[idx] + dq
            np.minimum(qa, self.upper, out=qa)
            np.maximum(qa, self.lower, out=qa)
            q[idx] = qa
        return q[idx].copy(), pe, re, it

    def solve_pose(self, position, rotation, q0=None, *, restarts: int | None = None
                   ) -> IKResult:
        """Joints reaching ``base_T_tcp = (rotation, position)``, warm-started at ``q0`` (default
        mid-range); if that does not converge, restarted from seeded random configurations.
        The best attempt is returned either way: check ``converged``."""
        pin = self._pin
        t0 = time.perf_counter()
        target = self._root_T_base * pin.SE3(np.asarray(rotation, float),
                                             np.asarray(position, float))
        q0 = (0.5 * (self.lower + self.upper) if q0 is None
              else np.asarray(q0, float).reshape(self.dof))
        best = None
        total_it = 0
        tries = self.restarts if restarts is None else restarts
        for k in range(tries + 1):
            start = q0 if k == 0 else self._rng.uniform(self.lower, self.upper)
            q, pe, re, it = self._solve_once(target, start)
            total_it += it
            ok = pe < self.tol and re < self.rot_tol
            if best is None or (pe + 0.1 * re) < (best.position_error + 0.1 * best.rotation_error):
                best = IKResult(q, pe, re, total_it, ok, k)
            if ok:
                break
        best.iterations = total_it
        self.stats["solves"] += 1
        self.stats["iterations"] += total_it
        self.stats["seconds"] += time.perf_counter() - t0
        return best

    def solve(self, position, rotation, q0) -> tuple[np.ndarray, float]:
        """(q, position error in m): the call shape of ``sim.kinematics.PandaIK.solve``; one
        warm-started attempt, no restarts (for tracking inside a control loop)."""
        r = self.solve_pose(position, rotation, q0, restarts=0)
        return r.q, r.position_error

    def reachable(self, position, rotation, q0=None, *, tol: float = 1e-3,
                  rot_tol: float = 1e-2) -> IKResult | None:
        """The IK solution when the pose is reachable within (tol m, rot_tol rad), else None."""
        r = self.solve_pose(position, rotation, q0)
        return r if (r.position_error <= tol and r.rotation_error <= rot_tol) else None
