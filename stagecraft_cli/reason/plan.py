"""``plan.json``: schema ``stagecraft.plan`` v1. What to remove, and the evidence for it."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from stagecraft_cli.episodes.model import utc_now

PLAN_SCHEMA = {"name": "stagecraft.plan", "version": 1}


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PlanInput(_M):
    role: str = Field(description="'episodes', 'labels', 'scene-image', 'scene-snapshot', "
                      "'scene-objects'")
    path: str | None = None
    digest: str | None = Field(None, description="sha256 of the file (or of the folder's files)")


class SetRow(_M):
    objects: list[str]
    episodes: int | None = None
    successes: int | None = None
    rate: float
    interval: tuple[float, float] | None = Field(None, description="Wilson score interval")
    in_best: bool = Field(False, description="reaches the best observed score")
    chosen: bool = Field(False, description="the best set the kept objects come from")
    episode_ids: list[str] = Field(default_factory=list)


class RuleUsed(_M):
    name: str = Field(description="'paper' or 'modified' (see ranking, min_episodes, tolerance)")
    description: str
    ranking: Literal["rate", "wilson-lower"] = "rate"
    min_episodes: int = 1
    tolerance: float = 0.0
    z: float = 1.96
    best_score: float | None = None
    fallback_policy: Literal["most-shared", "refuse"] = "most-shared"
    fallback_used: str | None = Field(None, description="the fallback applied, or null when "
                                      "a best set was contained in the scene")
    assumption: str | None = None
    tie_break: str
    task_relevant_source: Literal["inferred", "given"] = "inferred"


class KeepObject(_M):
    name: str
    task_relevant: bool = False
    reason: str = ""


class RemoveObject(_M):
    name: str = Field(description="the exact name used in the inventories")
    description: str = Field(description="a short visual description for a detector prompt")
    reason: str = ""


class Scene(_M):
    objects: list[str]
    source: str = Field(description="'snapshot', 'scene-objects', 'model:<spec>', "
                        "'model-answer'")


class UsageRecord(_M):
    provider: str | None = None
    model: str | None = None
    requests: int = 0
    attempts: int = 0
    input_tokens: int = 0
    output_tokens: int = 0
    thought_tokens: int = 0
    latency_s: float = 0.0
    images_sent: int = 0
    bytes_sent: int = 0
    cache_hits: int = 0


class Problem(_M):
    kind: str = Field(description="'prompt-following', 'rate-arithmetic', 'not-in-scene', "
                      "'task-relevant-removed', 'category', 'stale-input', 'rule', 'format'")
    message: str


class AuditRecord(_M):
    agrees: bool
    solver_remove: list[str] | None = Field(None, description="what the rule removes on the "
                                            "model's own categories and rates")
    model_remove: list[str] | None = None
    problems: list[Problem] = Field(default_factory=list)


class Plan(_M):
    schema_: dict = Field(default_factory=lambda: dict(PLAN_SCHEMA), alias="schema")
    tool_version: str
    created_at: datetime = Field(default_factory=utc_now)
    mode: Literal["solver", "vlm", "naive"]
    model: str | None = None
    prompt: str | None = Field(None, description="prompt template name")
    prompt_digest: str | None = None
    task: str | None = None
    inputs: list[PlanInput]
    inventory_source: str | None = Field(None, description="where episode inventories came "
                                         "from: 'episodes', 'model:<spec>', 'model-answer'")
    buffer: list[dict[str, Any]] = Field(default_factory=list,
                                         description="vlm/naive: label (v1..), episode id, outcome")
    set_table: list[SetRow] = Field(default_factory=list)
    rule: RuleUsed | None = None
    scene: Scene
    keep: list[KeepObject]
    remove: list[RemoveObject]
    warnings: list[str] = Field(default_factory=list)
    usage: UsageRecord | None = None
    audit: AuditRecord | None = None
    model_answer: dict[str, Any] | None = Field(None, description="the model's parsed answer")

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    def to_json(self) -> dict[str, Any]:
        return self.model_dump(mode="json", by_alias=True)


def plan_json_schema() -> dict[str, Any]:
    return Plan.model_json_schema(by_alias=True)
