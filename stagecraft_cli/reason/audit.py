"""Offline re-checks of plans and model answers: does the answer follow its own numbers?"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stagecraft_cli.reason.answer import Analysis, AnswerError, is_analysis, parse_analysis
from stagecraft_cli.reason.plan import PLAN_SCHEMA, AuditRecord, Plan, Problem
from stagecraft_cli.reason.sets import (
    Fallback,
    Ranking,
    Rule,
    SetStats,
    SolverError,
    decide,
    wilson_interval,
)

RATE_TOL = 0.011  # model rates are often rounded to whole percent


def _names(s) -> str:
    return "{" + ", ".join(sorted(s)) + "}"


def table_from_analysis(a: Analysis, outcomes: dict[str, bool] | None = None) -> list[SetStats]:
    """Rows from the model's own categories and rates (counts where it listed episodes)."""
    rows = []
    for c in a.categories:
        n = len(c.episodes) if c.episodes else None
        rate = c.rate if c.rate is not None else 0.0
        k = round(rate * n) if n else None
        lo, hi = wilson_interval(k, n) if n else (None, None)
        rows.append(SetStats(objects=c.objects, rate=rate, episodes=n, successes=k, low=lo,
                             high=hi, episode_ids=tuple(c.episodes or ())))
    return rows


def audit_analysis(a: Analysis, outcomes: dict[str, bool] | None = None,
                   scene_objects: frozenset[str] | None = None) -> AuditRecord:
    """Check a model answer against itself (and against the true labels when given)."""
    probs: list[Problem] = []

    def p(kind: str, msg: str) -> None:
        probs.append(Problem(kind=kind, message=msg))

    if not a.categories:
        p("format", "the answer lists no environment categories")
    if a.scene is None:
        p("format", "the answer gives no category for the new scene")
    scene = a.scene or frozenset()
    for name in a.actions:
        if name not in scene:
            p("not-in-scene", f"@remove({name}): {name} is not in the answer's own new-scene "
              f"category {_names(scene)}")
        elif scene_objects is not None and name not in scene_objects:
            p("not-in-scene", f"@remove({name}): {name} is not in the scene")
    if len(set(a.actions)) != len(a.actions):
        p("format", "an object is removed twice")
    seen_sets: set[frozenset[str]] = set()
    for c in a.categories:
        if c.objects in seen_sets:
            p("category", f"category {_names(c.objects)} is listed twice")
        seen_sets.add(c.objects)
        if c.rate is None:
            p("format", f"category {_names(c.objects)} has no success rate")
        elif not 0.0 <= c.rate <= 1.0:
            p("format", f"category {_names(c.objects)} has an impossible rate {c.rate:g}")
        if outcomes and c.episodes:
            known = [e for e in c.episodes if e in outcomes]
            unknown = [e for e in c.episodes if e not in outcomes]
            if unknown:
                p("category", f"category {_names(c.objects)} lists unknown episodes "
                  f"{', '.join(unknown)}")
            if known and c.rate is not None:
                k = sum(outcomes[e] for e in known)
                if abs(k / len(known) - c.rate) > RATE_TOL:
                    p("rate-arithmetic", f"category {_names(c.objects)} claims {c.rate:.0%} but "
                      f"its episodes {', '.join(known)} have {k}/{len(known)} successes")
        if a.episodes and c.episodes:
            wrong = [e for e in c.episodes if e in a.episodes and a.episodes[e] != c.objects]
            if wrong:
                p("category", f"category {_names(c.objects)} holds {', '.join(wrong)}, whose "
                  "listed objects differ from the category's")
    if a.episodes:
        placed = [e for c in a.categories for e in (c.episodes or [])]
        missing = [e for e in a.episodes if e not in placed]
        twice = sorted({e for e in placed if placed.count(e) > 1})
        if missing:
            p("category", f"episodes in no category: {', '.join(missing)}")
        if twice:
            p("category", f"episodes in several categories: {', '.join(twice)}")
    if outcomes and a.episodes:
        absent = [e for e in outcomes if e not in a.episodes]
        if absent:
            p("category", f"the answer skips episodes {', '.join(absent)}")

    solver_remove = None
    model_remove = sorted(set(a.actions))
    rows = [r for r in table_from_analysis(a) if r.rate is not None]
    if rows and a.scene is not None:
        try:
            d = decide(rows, scene, Rule(ranking=Ranking.rate, fallback=Fallback.most_shared))
        except SolverError as e:
            p("rule", f"the rule cannot run on the answer's own numbers: {e}")
        else:
            solver_remove = sorted(d.remove)
            if set(solver_remove) != set(a.actions):
                extra = sorted(set(a.actions) - d.remove)
                kept_wrongly = sorted(d.remove - set(a.actions))
                detail = []
                if extra:
                    detail.append(f"removes {', '.join(extra)} which the rule keeps")
                if kept_wrongly:
                    detail.append(f"keeps {', '.join(kept_wrongly)} which the rule removes")
                p("prompt-following", "the answer does not follow the rule on its own categories "
                  f"and rates: it {' and '.join(detail)} (rule keeps {_names(d.kept)})")
            relevant = d.task_relevant & set(a.actions)
            if relevant:
                p("task-relevant-removed", f"removes {_names(relevant)}, present in every "
                  "successful category")
    return AuditRecord(agrees=not probs, solver_remove=solver_remove, model_remove=model_remove,
                       problems=probs)


def _rule_of(plan: Plan) -> Rule:
    r = plan.rule
    if r is None:
        return Rule()
    return Rule(ranking=Ranking(r.ranking), min_episodes=r.min_episodes, tolerance=r.tolerance,
                z=r.z, fallback=Fallback(r.fallback_policy))


def audit_plan(plan: Plan, base: Path | None = None) -> list[Problem]:
    """Re-derive a plan's decision from its own table, scene and rule; check its inputs."""
    probs: list[Problem] = []

    def p(kind: str, msg: str) -> None:
        probs.append(Problem(kind=kind, message=msg))

    scene = frozenset(plan.scene.objects)
    keep = {k.name for k in plan.keep}
    remove = [r.name for r in plan.remove]
    for name in remove:
        if name not in scene:
            p("not-in-scene", f"removes {name}, which is not in the scene {_names(scene)}")
    if keep & set(remove):
        p("rule", f"{_names(keep & set(remove))} both kept and removed")
    if (keep | set(remove)) != scene:
        p("rule", f"keep + remove {_names(keep | set(remove))} is not the scene {_names(scene)}")
    for r in plan.remove:
        if not r.description.strip():
            p("format", f"{r.name} has no description for the detector")
    rows = []
    for row in plan.set_table:
        if plan.mode == "solver" and row.episodes and (
                row.successes is None or abs(row.successes / row.episodes - row.rate) > 1e-6):
            p("rate-arithmetic", f"set {_names(row.objects)}: rate {row.rate:g} is not "
                  f"{row.successes}/{row.episodes}")
        lo, hi = (row.interval or (None, None))
        rows.append(SetStats(objects=frozenset(row.objects), rate=row.rate, episodes=row.episodes,
                             successes=row.successes, low=lo, high=hi))
    if plan.mode == "solver":
        if not rows:
            p("rule", "a solver plan without a set table cannot be checked")
        else:
            given = [k.name for k in plan.keep if k.task_relevant]
            tr = given if plan.rule and plan.rule.task_relevant_source == "given" else None
            try:
                d = decide(rows, scene, _rule_of(plan), task_relevant=tr)
            except SolverError as e:
                p("rule", f"the plan's own table does not support a decision: {e}")
            else:
                if d.remove != set(remove):
                    p("rule", f"the plan removes {_names(remove)} but its table and rule remove "
                      f"{_names(d.remove)}")
                bad = d.task_relevant & set(remove)
                if bad and (not plan.rule or plan.rule.task_relevant_source == "inferred"):
                    p("task-relevant-removed", f"removes task-relevant {_names(bad)}")
    if plan.model_answer is not None and plan.mode == "vlm":
        outcomes = {b["label"]: b["outcome"] == "success" for b in plan.buffer
                    if "label" in b and "outcome" in b}
        try:
            rec = audit_analysis(parse_analysis(plan.model_answer), outcomes or None)
        except AnswerError as e:
            p("format", f"the stored model answer is unreadable: {e}")
        else:
            probs.extend(rec.problems)
    from stagecraft_cli.util.digest import file_digest, files_digest

    for inp in plan.inputs:
        if not inp.path or not inp.digest:
            continue
        path = Path(inp.path)
        if not path.is_absolute() and base is not None and not path.exists():
            path = base / path
        if not path.exists():
            continue
        now = (files_digest(sorted(x for x in path.rglob("*") if x.is_file()))
               if path.is_dir() else file_digest(path))
        if now != inp.digest:
            p("stale-input", f"{inp.role} {inp.path} changed since the plan was made")
    return probs


@dataclass
class FileAudit:
    path: str
    kind: str  # "plan", "reference-answer", "unreadable"
    problems: list[Problem] = field(default_factory=list)
    detail: dict[str, Any] = field(default_factory=dict)


def audit_file(path: str | Path) -> FileAudit:
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        try:
            doc = parse_analysis(path.read_text(encoding="utf-8"))
            return _audit_answer(path, doc)
        except (OSError, UnicodeDecodeError, AnswerError):
            return FileAudit(str(path), "unreadable", [Problem(kind="format",
                                                               message=f"not JSON ({e})")])
    if isinstance(doc, dict) and (doc.get("schema") or {}).get("name") == PLAN_SCHEMA["name"]:
        try:
            plan = Plan.model_validate(doc)
        except Exception as e:  # pydantic ValidationError
            return FileAudit(str(path), "plan", [Problem(kind="format", message=(
                f"does not follow the plan schema ({str(e).splitlines()[0]})"))])
        probs = audit_plan(plan, base=path.parent)
        return FileAudit(str(path), "plan", probs, {"mode": plan.mode,
                                                    "remove": [r.name for r in plan.remove]})
    if is_analysis(doc):
        return _audit_answer(path, parse_analysis(doc))
    return FileAudit(str(path), "unreadable", [Problem(kind="format", message=(
        "neither a stagecraft.plan nor a policy_execution_analysis answer"))])


def _audit_answer(path: Path, a: Analysis) -> FileAudit:
    rec = audit_analysis(a)
    return FileAudit(str(path), "reference-answer", rec.problems,
                     {"remove": rec.model_remove, "rule_remove": rec.solver_remove})
