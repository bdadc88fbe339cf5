"""``result.json`` (schema ``stagecraft.result`` v1): what happened to each object the plan
removes, why, and when; the inputs it came from, with their digests."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from stagecraft_cli.episodes.model import utc_now
from stagecraft_cli.ground.targets import FileRef

RESULT_SCHEMA = {"name": "stagecraft.result", "version": 1}


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ObjectStatus(StrEnum):
    removed = "removed"
    failed = "failed"
    skipped = "skipped"
    planned = "planned"  # dry-run: planned and checked, nothing moved


class CheckRecord(_M):
    ok: bool
    detail: str = ""
    evidence: dict[str, Any] = Field(default_factory=dict)


class ObjectResult(_M):
    name: str
    description: str | None = None
    status: ObjectStatus
    reason: str = ""
    phase: str | None = Field(None, description="where it failed: safety, grasp, lift, "
                              "transfer, verify, confirm, plan")
    safety: list[str] = Field(default_factory=list, description="safety problems found before "
                              "any motion (why it was skipped)")
    target: tuple[float, float, float] | None = Field(None, description="grasp point, base "
                                                      "frame, m")
    grasp_z: float | None = None
    drop: tuple[float, float, float] | None = None
    started_at: datetime | None = None
    wall_time_s: float | None = None
    robot_time_s: float | None = Field(None, description="simulated or planned seconds")
    checks: dict[str, CheckRecord] = Field(default_factory=dict)


class ResultInputs(_M):
    plan: FileRef
    targets: FileRef
    scene: FileRef | None = Field(None, description="the snapshot the sim backend rebuilt")
    robot: FileRef


class Summary(_M):
    removed: int = 0
    failed: int = 0
    skipped: int = 0
    planned: int = 0


class Result(_M):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    schema_: dict = Field(default_factory=lambda: dict(RESULT_SCHEMA), alias="schema")
    tool_version: str
    created_at: datetime = Field(default_factory=utc_now)
    backend: str
    robot: str
    inputs: ResultInputs
    objects: list[ObjectResult]
    summary: Summary
    log: str | None = Field(None, description="MCAP log of the motion")
    trajectory: str | None = Field(None, description="planned joint trajectories (JSON)")
    wall_time_s: float
    planning_time_s: float
    backend_info: dict[str, Any] = Field(default_factory=dict)
    warnings: list[str] = Field(default_factory=list)

    def dump_json(self) -> str:
        return self.model_dump_json(by_alias=True, indent=2) + "\n"

    @property
    def exit_code(self) -> int:
        """0: everything removed (or planned, dry-run); 1: something failed or was skipped."""
        s = self.summary
        return 0 if s.failed == 0 and s.skipped == 0 else 1


def result_json_schema() -> dict:
    return Result.model_json_schema(by_alias=True)
