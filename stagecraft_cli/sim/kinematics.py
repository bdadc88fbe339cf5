"""Damped-least-squares IK on the Panda URDF (Pinocchio), to the ``panda_hand_tcp`` frame.

Poses are in the robot base frame (``panda_link0``); positions metres, joint angles radians.
"""

from __future__ import annotations

import math

import numpy as np

from stagecraft_cli.sim.scene import TCP_FRAME, panda_urdf_path


def top_down(yaw: float) -> np.ndarray:
    """Rotation of a TCP pointing straight down (TCP z = base -z) with its x axis at angle
    ``yaw`` in the base xy plane; the fingers close along the TCP y axis (yaw + pi/2)."""
    c, s = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ np.diag([1.0, -1.0, -1.0])


class PandaIK:
    """``solve(position, rotation, q0)`` -> 7 joint angles reaching the TCP pose, warm-started."""

    def __init__(self, damping: float = 1e-3, max_iter: int = 60, tol: float = 1e-4):
        import pinocchio as pin

        self._pin = pin
        self.model = pin.buildModelFromUrdf(str(panda_urdf_path()))
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(TCP_FRAME)
        self.lower = self.model.lowerPositionLimit[:7].copy()
        self.upper = self.model.upperPositionLimit[:7].copy()
        self.damping = damping
        self.max_iter = max_iter
        self.tol = tol

    def fk(self, q7) -> tuple[np.ndarray, np.ndarray]:
        """TCP (position (3,), rotation (3, 3)) in the base frame."""
        pin = self._pin
        q = np.concatenate([np.asarray(q7, float), [0.04, 0.04]])
        pin.framesForwardKinematics(self.model, self.data, q)
        M = self.data.oMf[self.frame]
        return M.translation.copy(), M.rotation.copy()

    def solve(self, position, rotation, q0) -> tuple[np.ndarray, float]:
        """Returns (q7, residual) where residual is the final position error in metres."""
        pin = self._pin
        target = pin.SE3(np.asarray(rotation, float), np.asarray(position, float))
        q = np.concatenate([np.asarray(q0, float), [0.04, 0.04]])
        err = np.inf
        for _ in range(self.max_iter):
            pin.framesForwardKinematics(self.model, self.data, q)
            cur = self.data.oMf[self.frame]
            # error in the world-aligned frame at the TCP
            e = np.concatenate([target.translation - cur.translation,
                                pin.log3(target.rotation @ cur.rotation.T)])
            err = float(np.linalg.norm(e[:3]))
            if err < self.tol and np.linalg.norm(e[3:]) < 1e-3:
                break
            J = pin.computeFrameJacobian(self.model, self.data, q, self.frame,
                                         pin.LOCAL_WORLD_ALIGNED)[:, :7]
            dq = J.T @ np.linalg.solve(J @ J.T + self.damping * np.eye(6), e)
            q[:7] = np.clip(q[:7] + dq, self.lower, self.upper)
        return q[:7].copy(), err
