"""The robot configuration file (TOML): URDF and frames, IK tolerances, heights and speeds of the
primitives, the workspace the targets must lie in, and the bin. Nothing of this is a constant in
code: ``robots/panda.toml`` is the packaged default and documents every key."""

from __future__ import annotations

import tomllib
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, model_validator

from stagecraft_cli.errors import BadInput
from stagecraft_cli.util.digest import bytes_digest

ROBOTS_DIR = Path(__file__).parent / "robots"
DEFAULT_ROBOT = "panda"


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RobotSection(_M):
    urdf: str = "example-robot-data:panda"
    tcp_frame: str = "panda_hand_tcp"
    base_frame: str | None = None
    home: list[float]
    gripper_open: float = Field(0.08, gt=0)
    gripper_min_held: float = Field(0.004, ge=0)
    finger_width: float = Field(0.02, ge=0)  # each finger's extent across the closing axis, m
    finger_thickness: float = Field(0.025, ge=0)  # ... beyond the open gripper's inner face, m


class IKSection(_M):
    damping: float = Field(1e-4, gt=0)
    max_iter: int = Field(100, ge=1)
    tol: float = Field(1e-5, gt=0)
    rot_tol: float = Field(1e-4, gt=0)
    reach_tol: float = Field(1e-3, gt=0)
    reach_rot_tol: float = Field(1e-2, gt=0)
    restarts: int = Field(6, ge=0)
    posture_gain: float = Field(0.1, ge=0, le=1)
    joint_margin: float = Field(0.01, ge=0)
    path_step: float = Field(0.05, gt=0)
    path_angle_step: float = Field(0.25, gt=0)


class MotionSection(_M):
    control_dt: float = Field(0.02, gt=0)
    max_speed: float = Field(0.30, gt=0)
    max_angular_speed: float = Field(1.5, gt=0)
    min_segment_time: float = Field(0.4, ge=0)
    joint_speed: float = Field(1.0, gt=0)
    transit_z: float = 0.30
    approach_clearance: float = Field(0.10, ge=0)
    grasp_depth: float = Field(0.03, ge=0)
    grasp_depth_fraction: float = Field(0.5, gt=0, le=1)
    min_grasp_z: float = 0.012
    obstacle_height: float = Field(0.15, ge=0)
    carry_clearance: float = Field(0.05, ge=0)
    close_time: float = Field(0.6, gt=0)
    settle_time: float = Field(0.6, ge=0)
    grasp_attempts: int = Field(1, ge=1)


class WorkspaceSection(_M):
    x: tuple[float, float]
    y: tuple[float, float]
    z: tuple[float, float]
    table_z: float = 0.0
    max_reach: float = Field(0.75, gt=0)
    max_object_height: float = Field(0.32, gt=0)

    @model_validator(mode="after")
    def _ordered(self):
        for k in ("x", "y", "z"):
            lo, hi = getattr(self, k)
            if lo >= hi:
                raise ValueError(f"workspace.{k}: the lower bound must be below the upper")
        return self


class BinSection(_M):
    center: tuple[float, float]
    inner_half: tuple[float, float]
    height: float = Field(gt=0)
    drop_grid: tuple[int, int] = (2, 2)
    drop_margin: float = Field(0.05, ge=0)


class RobotConfig(_M):
    name: str
    robot: RobotSection
    ik: IKSection = Field(default_factory=IKSection)
    motion: MotionSection = Field(default_factory=MotionSection)
    workspace: WorkspaceSection
    bin: BinSection
    path: str | None = Field(None, description="where it was read from (not in the file)")
    digest: str | None = Field(None, description="sha256 of the file (not in the file)")

    def drop_points(self) -> list[tuple[float, float]]:
        """Centres of the drop grid's cells over the bin, row by row."""
        nx, ny = self.bin.drop_grid
        cx, cy = self.bin.center
        hx = max(self.bin.inner_half[0] - self.bin.drop_margin, 0.0)
        hy = max(self.bin.inner_half[1] - self.bin.drop_margin, 0.0)
        xs = [cx] if nx <= 1 else [cx - hx + 2 * hx * i / (nx - 1) for i in range(nx)]
        ys = [cy] if ny <= 1 else [cy - hy + 2 * hy * j / (ny - 1) for j in range(ny)]
        return [(x, y) for y in ys for x in xs]

    def make_kinematics(self):
        from stagecraft_cli.execute.kinematics import Kinematics

        ik = self.ik
        return Kinematics(self.robot.urdf, tcp_frame=self.robot.tcp_frame,
                          base_frame=self.robot.base_frame, damping=ik.damping,
                          max_iter=ik.max_iter, tol=ik.tol, rot_tol=ik.rot_tol,
                          restarts=ik.restarts, posture=self.robot.home,
                          posture_gain=ik.posture_gain)


def load_robot_config(spec: str | Path | None = None) -> RobotConfig:
    """``None``/``panda``: the packaged ``robots/panda.toml``; else a path to a TOML file. A
    relative ``urdf`` in the file is taken relative to the file's folder."""
    if spec is None or (isinstance(spec, str) and (ROBOTS_DIR / f"{spec}.toml").is_file()):
        path = ROBOTS_DIR / f"{spec or DEFAULT_ROBOT}.toml"
    else:
        path = Path(spec)
    if not path.is_file():
        known = ", ".join(p.stem for p in sorted(ROBOTS_DIR.glob("*.toml")))
        raise BadInput(f"robot configuration not found (packaged: {known})", path=path)
    raw = path.read_bytes()
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise BadInput(f"not valid TOML ({e})", path=path) from None
    try:
        cfg = RobotConfig.model_validate({**doc, "path": str(path), "digest": bytes_digest(raw)})
    except ValueError as e:
        first = str(e).splitlines()
        raise BadInput(f"invalid robot configuration ({'; '.join(first[:3])})",
                       path=path) from None
    u = cfg.robot.urdf
    if not u.startswith("example-robot-data:") and not Path(u).is_absolute():
        cfg.robot.urdf = str((path.parent / u).resolve())
    return cfg
