"""``dry-run``: plan and check everything, log the planned joint trajectories, move nothing."""

from __future__ import annotations

import numpy as np

from stagecraft_cli.execute.backends.base import Attempt, Backend, MotionLog
from stagecraft_cli.execute.motion import Planner, RemovalPlan, Segment


class DryRunBackend(Backend):
    """Follows the plan on paper: the joints are where the plan says, time is planned time."""

    name = "dry-run"
    moves_robot = False

    def start(self, planner: Planner, log: MotionLog) -> None:
        super().start(planner, log)
        self.q = planner.home_q.copy()
        self.t = 0.0
        self.g = planner.config.robot.gripper_open
        self.log.sample(self.t, self.q, self.g, self.q, self.g, None)

    def joint_positions(self) -> np.ndarray:
        return self.q.copy()

    def _run(self, seg: Segment) -> None:
        dt = self.planner.dt
        for row in seg.q:
            self.t += dt
            self.q = np.asarray(row, float)
            self.g = seg.gripper
            self.log.sample(self.t, self.q, self.g, self.q, self.g, None)

    def remove(self, removal: RemovalPlan, planner: Planner) -> Attempt:
        t0 = self.t
        for seg in removal.segments:
            self._run(seg)
        return Attempt("planned", "dry-run: planned and checked, nothing moved",
                       sim_time_s=round(self.t - t0, 3))

    def go_home(self, planner: Planner) -> None:
        self._run(planner.home(self.q))

    def finish(self) -> dict:
        return {"planned_time_s": round(self.t, 3)}
