"""Motion primitives, planned in full before anything moves.

A *segment* is one primitive step: a straight Cartesian move of the TCP (``move``), a joint-space
move (``joint``), or a gripper action (``open``, ``grasp``, ``release``). Every move is sampled
into joint targets at the control rate with a minimum-jerk time profile (zero velocity and
acceleration at both ends; peak TCP speed ``motion.max_speed``). Cartesian moves are straight
lines in the base frame: IK is solved at samples at most ``ik.path_step`` apart, warm-started one
from the next, and every sample must converge and keep every joint ``ik.joint_margin`` inside its
limits, or the move is unreachable (``Unreachable``).

A *removal* is pick (open, approach from above at a safe height, descend, close and verify,
lift) + place (carry over the bin, lower, open, retreat); ``home`` ends a run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from stagecraft_cli.execute.config import RobotConfig
from stagecraft_cli.execute.kinematics import Kinematics, rotation_angle, top_down


class Unreachable(Exception):
    """A pose or a path the arm cannot follow."""


class Blocked(Exception):
    """The arm did not get where it was sent (it struck something)."""


def min_jerk(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile s(u) on [0, 1]: 10u^3 - 15u^4 + 6u^5 (peak slope 1.875)."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


PEAK = 1.875  # max of ds/du of min_jerk


@dataclass
class Segment:
    """One primitive step. ``q``: joint targets, one row per control tick (the last row is the
    end pose); ``tcp``: planned TCP positions of those rows; ``gripper``: the opening commanded
    during the step (m)."""

    kind: str  # move | joint | open | grasp | release
    label: str  # approach, descend, grasp, lift, transfer, lower, release, retreat, home...
    q: np.ndarray
    tcp: np.ndarray
    gripper: float
    duration: float

    @property
    def q_end(self) -> np.ndarray:
        return self.q[-1]

    def to_json(self, dt: float, decimals: int = 6) -> dict:
        return {"kind": self.kind, "label": self.label, "duration_s": round(self.duration, 4),
                "gripper_m": self.gripper, "dt_s": dt,
                "q": np.round(self.q, decimals).tolist(),
                "tcp": np.round(self.tcp, decimals).tolist()}


@dataclass
class GraspSpec:
    """Where and how to pick one object (base frame)."""

    name: str
    top: tuple[float, float, float]  # grasp point on the top surface (footprint centre)
    closing_yaw: float | None  # direction the fingers close along; None = any (round)
    height: float  # visible height of the object, m
    radius: float = 0.0  # half the footprint's larger extent, m (0: unknown)


@dataclass
class RemovalPlan:
    name: str
    grasp: GraspSpec
    grasp_z: float  # TCP height at the grasp
    approach_z: float
    carry_z: float
    drop: tuple[float, float, float]  # TCP position where it opens over the bin
    tcp_yaw: float  # TCP x axis yaw during the pick
    segments: list[Segment] = field(default_factory=list)
    info: dict = field(default_factory=dict)  # description, pixel... for people and logs

    @property
    def q_end(self) -> np.ndarray:
        return self.segments[-1].q_end

    @property
    def duration(self) -> float:
        return sum(s.duration for s in self.segments)

    def to_json(self, dt: float) -> dict:
        return {"name": self.name, "grasp_point": list(self.grasp.top),
                "grasp_z": self.grasp_z, "approach_z": self.approach_z,
                "carry_z": self.carry_z, "drop": list(self.drop), "tcp_yaw": self.tcp_yaw,
                "duration_s": round(self.duration, 4),
                "segments": [s.to_json(dt) for s in self.segments]}


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def tcp_yaw_of(R: np.ndarray) -> float:
    """Yaw of the TCP x axis in the base xy plane."""
    return math.atan2(R[1, 0], R[0, 0])


class Planner:
    """Plans the primitives of ``config`` with ``kin`` (a ``Kinematics``)."""

    def __init__(self, config: RobotConfig, kin: Kinematics | None = None):
        self.config = config
        self.kin = kin or config.make_kinematics()
        self.dt = config.motion.control_dt
        self.home_q = np.asarray(config.robot.home, float)
        if self.home_q.shape != (self.kin.dof,):
            raise Unreachable(f"robot.home has {self.home_q.size} values, the arm has "
                              f"{self.kin.dof} joints")
        self._slots = config.drop_points()
        p, R = self.kin.fk(self.home_q)
        self._home_yaw = tcp_yaw_of(R)
        self._home_azimuth = math.atan2(p[1], p[0]) if math.hypot(p[0], p[1]) > 1e-6 else 0.0
        self._next_slot = 0

    # ------------------------------------------------------------------ checks
    def _check_q(self, q: np.ndarray, what: str) -> None:
        m = self.config.ik.joint_margin
        if not self.kin.within_limits(q, m):
            bad = [self.kin.arm_joints[i] for i in range(len(q))
                   if q[i] < self.kin.lower[i] + m - 1e-9 or q[i] > self.kin.upper[i] - m + 1e-9]
            raise Unreachable(f"{what}: {', '.join(bad)} within {m:g} rad of a joint limit")

    def solve(self, p, R, q0, what: str = "pose") -> np.ndarray:
        """IK to one pose that must be reachable; raises Unreachable."""
        ik = self.config.ik
        r = self.kin.solve_pose(p, R, q0)
        if r.position_error > ik.reach_tol or r.rotation_error > ik.reach_rot_tol:
            raise Unreachable(f"{what} ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m is out of reach "
                              f"(closest {r.position_error * 1000:.1f} mm, "
                              f"{math.degrees(r.rotation_error):.1f} deg off)")
        self._check_q(r.q, what)
        return r.q

    # ------------------------------------------------------------------ moves
    def move(self, q0, p1, R1, label: str, gripper: float) -> Segment:
        """Straight TCP line from FK(q0) to (p1, R1), rotation interpolated on SO(3)."""
        import pinocchio as pin

        cfg = self.config
        q0 = np.asarray(q0, float)
        p0, R0 = self.kin.fk(q0)
        p1 = np.asarray(p1, float)
        dist = float(np.linalg.norm(p1 - p0))
        down = np.array([0.0, 0.0, -1.0])
        if R0[:, 2] @ down > 0.9999 and R1[:, 2] @ down > 0.9999:
            # both point straight down: turn the wrist with the base (relative to its neutral
            # yaw at each end), not along the shortest rotation, which can wind joint 7 up
            y0, y1 = tcp_yaw_of(R0), tcp_yaw_of(R1)
            rel0 = _wrap(y0 - self.natural_yaw(p0[0], p0[1]))
            rel1 = _wrap(y1 - self.natural_yaw(p1[0], p1[1]))
            dyaw = _wrap(math.atan2(p1[1], p1[0]) - math.atan2(p0[1], p0[0])) + \
                _wrap(rel1 - rel0)

            def rot(s: float) -> np.ndarray:
                return top_down(y0 + dyaw * s)

            ang = abs(dyaw)
        else:
            w = pin.log3(R0.T @ R1)

            def rot(s: float) -> np.ndarray:
                return R0 @ pin.exp3(w * s)

            ang = rotation_angle(R0, R1)
        n = max(int(math.ceil(max(dist / cfg.ik.path_step, ang / cfg.ik.path_angle_step))), 1)
        samples = [q0]
        tcps = [p0]
        q = q0
        for i in range(1, n + 1):
            s = i / n
            p = p0 + (p1 - p0) * s
            R = rot(s)
            r = self.kin.solve_pose(p, R, q, restarts=0)
            if (r.position_error > cfg.ik.reach_tol or r.rotation_error > cfg.ik.reach_rot_tol):
                # one retry with restarts, then the jump must still be small (same branch)
                r = self.kin.solve_pose(p, R, q)
                if (r.position_error > cfg.ik.reach_tol
                        or r.rotation_error > cfg.ik.reach_rot_tol):
                    raise Unreachable(f"{label}: ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m on "
                                      f"the path is out of reach ({r.position_error * 1000:.1f}"
                                      " mm off)")
            if float(np.max(np.abs(r.q - q))) > 0.5:
                raise Unreachable(f"{label}: the straight path needs a jump of the arm's "
                                  "configuration (it passes a singularity or a joint limit)")
            self._check_q(r.q, label)
            q = r.q
            samples.append(q)
            tcps.append(p)
        T = max(cfg.motion.min_segment_time, PEAK * dist / cfg.motion.max_speed,
                PEAK * ang / cfg.motion.max_angular_speed)
        return self._timed("move", label, np.array(samples), np.array(tcps), T, gripper)

    def joint_move(self, q0, q1, label: str, gripper: float) -> Segment:
        cfg = self.config
        q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
        self._check_q(q1, label)
        T = max(cfg.motion.min_segment_time,
                PEAK * float(np.max(np.abs(q1 - q0))) / cfg.motion.joint_speed)
        ticks = max(int(math.ceil(T / self.dt)), 1)
        s = min_jerk(np.arange(1, ticks + 1) / ticks)[:, None]
        q = q0 + (q1 - q0) * s
        tcp = np.array([self.kin.fk(x)[0] for x in q[:: max(ticks // 8, 1)]] +
                       [self.kin.fk(q1)[0]])
        return Segment("joint", label, q, tcp, gripper, ticks * self.dt)

    def _timed(self, kind, label, samples, tcps, T, gripper) -> Segment:
        """Resample path samples (uniform in path parameter) at control ticks, min-jerk."""
        ticks = max(int(math.ceil(T / self.dt)), 1)
        s = min_jerk(np.arange(1, ticks + 1) / ticks) * (len(samples) - 1)
        i = np.minimum(np.floor(s).astype(int), len(samples) - 2) if len(samples) > 1 else \
            np.zeros(ticks, int)
        f = (s - i)[:, None]
        if len(samples) == 1:
            q = np.repeat(samples[:1], ticks, axis=0)
            p = np.repeat(tcps[:1], ticks, axis=0)
        else:
            q = samples[i] * (1 - f) + samples[i + 1] * f
            p = tcps[i] * (1 - f) + tcps[i + 1] * f
        return Segment(kind, label, q, p, gripper, ticks * self.dt)

    def hold(self, q, kind: str, label: str, gripper: float, duration: float) -> Segment:
        ticks = max(int(math.ceil(duration / self.dt)), 1)
        q = np.asarray(q, float)
        return Segment(kind, label, np.repeat(q[None], ticks, axis=0),
                       np.array([self.kin.fk(q)[0]]), gripper, ticks * self.dt)

    # ------------------------------------------------------------------ primitives
    def next_drop(self, heights: list[float | None] | None = None) -> tuple[float, float]:
        """The next cell of the drop grid, so objects do not land on each other. With
        ``heights`` (what a look into the bin saw under each cell, m above the table; None:
        not seen, taken as the rim height) the lowest cell, to 2 cm, in the cycling order
        (objects left leaning or stacked higher in the bin deflect a dropped object out)."""
        n = len(self._slots)
        k = self._next_slot % n
        if heights is not None and len(heights) == n:
            rim = self.config.bin.height
            h = [rim if v is None else v for v in heights]
            low = min(h)
            k = next(c for c in ((k + j) % n for j in range(n)) if h[c] <= low + 0.02)
        self._next_slot = k + 1
        return self._slots[k]

    @property
    def drop_cells(self) -> list[tuple[float, float]]:
        return list(self._slots)

    def grasp_heights(self, g: GraspSpec, others_top: float = 0.0) -> tuple[float, float, float]:
        """(grasp z, approach z, carry z) of the TCP for ``g``."""
        m, ws, b = self.config.motion, self.config.workspace, self.config.bin
        top = g.top[2]
        depth = min(m.grasp_depth, m.grasp_depth_fraction * max(g.height, 0.0))
        gz = max(top - depth, ws.table_z + m.min_grasp_z)
        approach = max(m.transit_z, top + m.approach_clearance,
                       ws.table_z + m.obstacle_height + m.carry_clearance)
        hang = max(gz - ws.table_z, 0.0)  # the held object's bottom rests on the table now
        obstacles = max(m.obstacle_height, b.height, others_top - ws.table_z)
        carry = max(approach, ws.table_z + hang + obstacles + m.carry_clearance)
        return gz, approach, carry

    def natural_yaw(self, x: float, y: float) -> float:
        """The TCP yaw the home pose has, turned with the base towards (x, y): the wrist's
        neutral orientation there."""
        return _wrap(self._home_yaw + math.atan2(y, x) - self._home_azimuth)

    def finger_obstacles(self, points: np.ndarray | None, at: tuple[float, float],
                         yaw: float, grasp_z: float, radius: float = 0.0) -> int:
        """How many scene points (base frame, (N, 3)) lie where the open fingers descend to
        ``grasp_z`` at TCP yaw ``yaw`` over ``at``: above ``grasp_z``, across the closing axis
        within the finger's width, along it between the object's own footprint (``radius``) and
        the finger's outer face."""
        if points is None or not len(points):
            return 0
        r = self.config.robot
        a = np.array([-math.sin(yaw), math.cos(yaw)])  # closing axis, TCP y
        b = np.array([math.cos(yaw), math.sin(yaw)])
        d = points[:, :2] - np.asarray(at, float)
        along = np.abs(d @ a)
        across = np.abs(d @ b)
        outer = r.gripper_open / 2 + r.finger_thickness
        inner = min(max(radius + 0.004, 0.0), outer)
        hit = ((points[:, 2] > grasp_z + 0.005) & (across <= r.finger_width / 2 + 0.004)
               & (along >= inner) & (along <= outer))
        return int(hit.sum())

    def choose_yaw(self, closing_yaw: float | None, natural: float,
                   at: tuple[float, float] | None = None,
                   neighbours: list[tuple[float, ...]] = (), *,
                   grasp_z: float | None = None, radius: float = 0.0,
                   obstacles: np.ndarray | None = None) -> float:
        """TCP yaw for a closing direction: the fingers close along TCP y = yaw + pi/2; of the
        two equivalent yaws take the one nearer the wrist's neutral yaw. A round object (no
        closing direction) gets the yaw, within a quarter turn of neutral, whose fingers meet
        the fewest scene points (``obstacles``: the depth of the scene, kept objects included)
        and whose closing axis (where the hand is widest) points farthest from the neighbouring
        targets (``(x, y)`` or ``(x, y, top)``; one whose top is below ``grasp_z`` is passed
        over: the fingers stay above it)."""
        if closing_yaw is None:
            if at is None or (not neighbours and (obstacles is None or not len(obstacles))):
                return natural
            near = []
            for nb in neighbours:
                if len(nb) > 2 and grasp_z is not None and nb[2] < grasp_z:
                    continue
                near.append((nb[0], nb[1]))
            best, best_cost = natural, math.inf
            for k in range(-6, 7):
                y = natural + k * math.pi / 12
                ax = np.array([-math.sin(y), math.cos(y)])  # closing axis, TCP y
                cost = 0.0
                for nx, ny in near:
                    d = np.array([nx - at[0], ny - at[1]])
                    r = float(np.linalg.norm(d))
                    if r < 1e-6 or r > 0.25:
                        continue
                    along = abs(float(d @ ax)) / r  # 1 = right on the closing axis
                    cost += along ** 2 / max(r, 0.03)
                if grasp_z is not None:
                    cost += 1.0 * self.finger_obstacles(obstacles, at, y, grasp_z, radius)
                cost += 0.05 * abs(k) / 6
                if cost < best_cost:
                    best, best_cost = _wrap(y), cost
            return best
        cands = [_wrap(closing_yaw - math.pi / 2), _wrap(closing_yaw + math.pi / 2)]
        return min(cands, key=lambda y: abs(_wrap(y - natural)))

    def removal(self, q0, g: GraspSpec, *, others_top: float = 0.0,
                drop_xy: tuple[float, float] | None = None,
                neighbours: list[tuple[float, ...]] = (),
                obstacles: np.ndarray | None = None) -> RemovalPlan:
        """Pick ``g`` and place it in the bin, from joints ``q0``. ``obstacles``: scene points
        (base frame, (N, 3)) the fingers should keep clear of (see ``choose_yaw``). Raises
        Unreachable."""
        m, b, ws = self.config.motion, self.config.bin, self.config.workspace
        opened = self.config.robot.gripper_open
        q0 = np.asarray(q0, float)
        x, y = g.top[0], g.top[1]
        gz, approach, carry = self.grasp_heights(g, others_top)
        yaw = self.choose_yaw(g.closing_yaw, self.natural_yaw(x, y), (x, y), list(neighbours),
                              grasp_z=gz, radius=g.radius, obstacles=obstacles)
        R = top_down(yaw)
        hang = max(gz - ws.table_z, 0.0)
        dx, dy = drop_xy or self.next_drop()
        drop_z = max(ws.table_z + b.height + m.carry_clearance + hang, ws.table_z + m.transit_z)
        drop_z = min(drop_z, carry)
        # over the bin the wrist keeps its yaw relative to the base (the held object's yaw does
        # not matter there)
        Rd = top_down(_wrap(yaw - self.natural_yaw(x, y) + self.natural_yaw(dx, dy)))
        segs: list[Segment] = [self.hold(q0, "open", "open", opened, m.close_time)]
        segs.append(self.move(q0, (x, y, approach), R, "approach", opened))
        segs.append(self.move(segs[-1].q_end, (x, y, gz), R, "descend", opened))
        segs.append(self.hold(segs[-1].q_end, "grasp", "grasp", 0.0, m.close_time))
        segs.append(self.move(segs[-1].q_end, (x, y, carry), R, "lift", 0.0))
        segs.append(self.move(segs[-1].q_end, (dx, dy, carry), Rd, "transfer", 0.0))
        if carry - drop_z > 0.005:
            segs.append(self.move(segs[-1].q_end, (dx, dy, drop_z), Rd, "lower", 0.0))
        segs.append(self.hold(segs[-1].q_end, "release", "release", opened, m.settle_time))
        if carry - drop_z > 0.005:
            segs.append(self.move(segs[-1].q_end, (dx, dy, carry), Rd, "retreat", opened))
        return RemovalPlan(g.name, g, gz, approach, carry, (dx, dy, drop_z), yaw, segs)

    def recovery(self, q0, plan: RemovalPlan) -> list[Segment]:
        """After a failed grasp: open and go back up to the approach height."""
        opened = self.config.robot.gripper_open
        q0 = np.asarray(q0, float)
        p, R = self.kin.fk(q0)
        segs = [self.hold(q0, "release", "open", opened, self.config.motion.close_time)]
        segs.append(self.move(q0, (p[0], p[1], max(plan.approach_z, p[2])), R, "back off",
                              opened))
        return segs

    def home(self, q0, gripper: float | None = None) -> Segment:
        """Joint-space move to ``robot.home`` (call it from above the objects: after a retreat
        or a back-off)."""
        g = self.config.robot.gripper_open if gripper is None else gripper
        return self.joint_move(q0, self.home_q, "home", g)
