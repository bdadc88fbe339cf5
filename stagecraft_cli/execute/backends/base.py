"""The interface every execution backend implements, and the shared logic of arm backends.

Two levels, pick the one that fits your robot:

- ``Backend``: one method that matters, ``remove(removal, planner)``: take one object away
  and say how it went (``Attempt``). The ``human`` backend implements only this.
- ``ArmBackend``: a robot that follows joint trajectories and has a parallel gripper. Implement
  its six small methods (``joint_positions``, ``follow``, ``set_gripper``, ``close_and_hold``,
  ``holding``, ``verify_removed``) and it inherits ``remove``: the planned primitives run in order
  with the grasp checked after closing, after the lift and before the release, and a failed grasp
  backs off and reports failure (a failed pick never ends the run).

A real robot backend is an ``ArmBackend`` subclass that sends each ``Segment.q`` row to the
robot's joint position controller every ``planner.dt`` seconds (see docs/execute.md for a worked
skeleton). Everything is planned and checked before ``start`` is called.
"""

from __future__ import annotations

import contextlib
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from stagecraft_cli.execute.motion import Blocked, Planner, RemovalPlan, Segment, Unreachable


@dataclass
class Check:
    """A verification: ``ok`` and what it rests on (``evidence``: measured values)."""

    ok: bool
    detail: str = ""
    evidence: dict[str, Any] = field(default_factory=dict)


@dataclass
class Attempt:
    """What happened to one object. ``status``: removed | failed | skipped | planned."""

    status: str
    reason: str = ""
    phase: str | None = None  # where it failed: grasp, lift, transfer, release, verify...
    checks: dict[str, Check] = field(default_factory=dict)
    sim_time_s: float | None = None


class MotionLog:
    """Receives the robot's state while it moves (an MCAP writer or nothing)."""

    def sample(self, t: float, q: np.ndarray, gripper: float, target_q: np.ndarray,
               target_gripper: float, frames: dict | None = None) -> None:  # pragma: no cover
        pass

    @property
    def wants_frames(self) -> bool:
        return False


class Backend(ABC):
    """Something that takes objects away. ``name`` appears in result.json."""

    name: str = "backend"
    moves_robot: bool = True

    def start(self, planner: Planner, log: MotionLog) -> None:
        self.planner = planner
        self.log = log

    def present(self, name: str) -> bool | None:
        """Whether the object is still in the scene (None: cannot tell)."""
        return None

    def joint_positions(self) -> np.ndarray:
        return self.planner.home_q.copy()

    def bin_heights(self, cells: list[tuple[float, float]], radius: float
                    ) -> list[float | None] | None:
        """A look into the bin: the height of what lies within ``radius`` of each drop cell
        (m above the table; None where it cannot see), or None when the backend cannot look
        (then the drop cells are used in turn)."""
        return None

    @abstractmethod
    def remove(self, removal: RemovalPlan, planner: Planner) -> Attempt:
        """Take ``removal.name`` away (to the bin) and report."""

    def go_home(self, planner: Planner) -> None:  # noqa: B027  (optional hook)
        """Return to the home pose at the end of the run (nothing to do by default)."""

    def finish(self) -> dict[str, Any]:
        """Close; return facts for result.json (e.g. simulated time)."""
        return {}


class ArmBackend(Backend):
    """A joint-position-controlled arm with a parallel gripper (see the module docstring)."""

    @abstractmethod
    def joint_positions(self) -> np.ndarray:
        """Measured arm joints now (rad)."""

    @abstractmethod
    def follow(self, segment: Segment) -> None:
        """Track ``segment.q`` (one row per ``planner.dt``), gripper at ``segment.gripper``;
        raise ``motion.Blocked`` when the arm does not reach the end."""

    @abstractmethod
    def set_gripper(self, width: float, duration: float) -> None:
        """Command the opening (m) and wait ``duration`` s."""

    @abstractmethod
    def close_and_hold(self, name: str, duration: float) -> Check:
        """Close the gripper on ``name``; ok when something is held."""

    @abstractmethod
    def holding(self, name: str) -> Check:
        """Whether ``name`` is still in the gripper."""

    @abstractmethod
    def verify_removed(self, name: str) -> Check:
        """After the release: the object is in the bin and the scene no longer shows it."""

    def sim_time(self) -> float | None:
        return None

    def remove(self, removal: RemovalPlan, planner: Planner) -> Attempt:
        checks: dict[str, Check] = {}
        t0 = self.sim_time()

        def done(status, reason="", phase=None) -> Attempt:
            t1 = self.sim_time()
            return Attempt(status, reason, phase, checks,
                           None if t0 is None or t1 is None else round(t1 - t0, 3))

        for seg in removal.segments:
            if seg.kind in ("move", "joint"):
                try:
                    self.follow(seg)
                except Blocked as e:
                    self._back_off(removal, planner)
                    return done("failed", f"blocked: {e}", seg.label)
            elif seg.kind == "open":
                self.set_gripper(seg.gripper, seg.duration)
            elif seg.kind == "grasp":
                c = checks["grasp"] = self.close_and_hold(removal.name, seg.duration)
                if not c.ok:
                    self._back_off(removal, planner)
                    return done("failed", f"grasp: {c.detail}", "grasp")
            elif seg.kind == "release":
                c = checks["before_release"] = self.holding(removal.name)
                if not c.ok:
                    self.set_gripper(seg.gripper, seg.duration)
                    return done("failed", f"dropped before the bin: {c.detail}", "transfer")
                self.set_gripper(seg.gripper, seg.duration)
            if seg.label == "lift":
                c = checks["after_lift"] = self.holding(removal.name)
                if not c.ok:
                    self._back_off(removal, planner)
                    return done("failed", f"slipped during the lift: {c.detail}", "lift")
        c = checks["removed"] = self.verify_removed(removal.name)
        if not c.ok:
            return done("failed", f"not removed: {c.detail}", "verify")
        return done("removed", c.detail)

    def _back_off(self, removal: RemovalPlan, planner: Planner) -> None:
        try:
            segs = planner.recovery(self.joint_positions(), removal)
        except Unreachable:
            segs = [planner.hold(self.joint_positions(), "release", "open",
                                 planner.config.robot.gripper_open,
                                 planner.config.motion.close_time)]
        for s in segs:
            if s.kind == "move":
                with contextlib.suppress(Blocked):
                    self.follow(s)
            else:
                self.set_gripper(s.gripper, s.duration)

    def go_home(self, planner: Planner) -> None:
        q = self.joint_positions()
        p, R = planner.kin.fk(q)
        lift_to = planner.config.workspace.table_z + planner.config.motion.transit_z
        if p[2] < lift_to - 1e-3:
            with contextlib.suppress(Unreachable, Blocked):
                self.follow(planner.move(q, (p[0], p[1], lift_to), R, "up",
                                         planner.config.robot.gripper_open))
        with contextlib.suppress(Blocked):
            self.follow(planner.home(self.joint_positions()))


def wall() -> float:
    return time.perf_counter()
