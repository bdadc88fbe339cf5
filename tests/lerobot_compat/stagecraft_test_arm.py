"""A test-only lerobot robot, ``stagecraft_test_arm``, for tests/test_lerobot_robot.py.

Imported in .venv-lerobot by ``stagecraft_cli/lerobot_robot.py`` through
``$STAGECRAFT_LEROBOT_IMPORTS`` (the way to plug in any third-party lerobot robot). It registers
its config with lerobot's own ``RobotConfig`` registry and implements lerobot's ``Robot``
interface, so ``make_robot_from_config`` builds it as it builds a real arm. It is NOT a real
arm, nor a simulation of one: eight motors whose positions close a fixed fraction (``lag``) of
the gap to the commanded target at each ``send_action`` (a first-order lag), and cameras whose
images are drawn from the motor positions (eight vertical bands, band k's grey level
``128 + 40 * position_k``; the ``wrist`` camera is the negative, ``255 -`` that), so a test can
read the state back from the recorded video. Every connect and disconnect is appended to
``log`` (one word a line).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.robots import Robot, RobotConfig

MOTORS = ["j1", "j2", "j3", "j4", "j5", "j6", "j7", "gripper"]


def band_levels(positions: np.ndarray) -> np.ndarray:
    """The grey level of each band for these motor positions (the test reads it back)."""
    return np.clip(np.round(128.0 + 40.0 * np.asarray(positions, np.float64)), 0, 255)


@RobotConfig.register_subclass("stagecraft_test_arm")
@dataclass
class StageCraftTestArmConfig(RobotConfig):
    lag: float = 0.5
    camera_names: list[str] = field(default_factory=lambda: ["top", "wrist"])
    height: int = 192
    width: int = 256
    log: str | None = None


class StageCraftTestArm(Robot):
    config_class = StageCraftTestArmConfig
    name = "stagecraft_test_arm"

    def __init__(self, config: StageCraftTestArmConfig):
        super().__init__(config)
        self.config = config
        self.pos = np.zeros(len(MOTORS))
        self._connected = False

    def _log(self, what: str) -> None:
        if self.config.log:
            with Path(self.config.log).open("a") as f:
                f.write(what + "\n")

    @property
    def observation_features(self) -> dict:
        cams = {c: (self.config.height, self.config.width, 3) for c in self.config.camera_names}
        return {**{f"{m}.pos": float for m in MOTORS}, **cams}

    @property
    def action_features(self) -> dict:
        return {f"{m}.pos": float for m in MOTORS}

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self, calibrate: bool = True) -> None:
        self._connected = True
        self._log("connect")

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def _image(self, negative: bool) -> np.ndarray:
        levels = band_levels(self.pos)
        if negative:
            levels = 255 - levels
        row = np.repeat(levels, self.config.width // len(MOTORS)).astype(np.uint8)
        return np.broadcast_to(row[None, :, None], (self.config.height, row.size, 3)).copy()

    def get_observation(self) -> dict[str, Any]:
        if not self._connected:
            raise RuntimeError("not connected")
        obs: dict[str, Any] = {f"{m}.pos": float(p) for m, p in zip(MOTORS, self.pos,
                                                                       strict=True)}
        for c in self.config.camera_names:
            obs[c] = self._image(negative=c == "wrist")
        return obs

    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        if not self._connected:
            raise RuntimeError("not connected")
        target = np.array([float(action[f"{m}.pos"]) for m in MOTORS])
        self.pos = self.pos + self.config.lag * (target - self.pos)
        return {f"{m}.pos": float(t) for m, t in zip(MOTORS, target, strict=True)}

    def disconnect(self) -> None:
        self._connected = False
        self._log("disconnect")
