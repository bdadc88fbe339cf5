"""The ``reason`` stage: episodes + a new scene -> a Plan. The CLI only parses options."""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stagecraft_cli import __version__
from stagecraft_cli.episodes.model import Episode, Inventory, Label, Outcome
from stagecraft_cli.errors import BadInput
from stagecraft_cli.models import ModelRequest, Provider, TextPart
from stagecraft_cli.reason import sets
from stagecraft_cli.reason.answer import AnswerError, answer_schema, parse_analysis, parse_naive
from stagecraft_cli.reason.audit import audit_analysis, table_from_analysis
from stagecraft_cli.reason.images import encode, fit, side_by_side
from stagecraft_cli.reason.inventory import (
    InventoryStats,
    ask_objects,
    infer_inventories,
    views_phrase,
    vocabulary_text,
)
from stagecraft_cli.reason.plan import (
    KeepObject,
    Plan,
    PlanInput,
    RemoveObject,
    RuleUsed,
    Scene,
    SetRow,
    UsageRecord,
)
from stagecraft_cli.reason.prompts import load_prompt

MODES = ("solver", "vlm", "naive")


@dataclass
class SceneInput:
    """The new scene: an image (with or without a snapshot sidecar), a snapshot, or names."""

    objects: list[str] | None = None  # --scene-objects
    image: np.ndarray | None = None  # what the model sees (cameras side by side)
    truth: Inventory | None = None  # snapshot ground truth
    inputs: list[PlanInput] = field(default_factory=list)
    cameras: list[str] = field(default_factory=list)
    task: str | None = None


@dataclass
class ReasonOptions:
    mode: str = "solver"
    rule: sets.Rule = field(default_factory=sets.Rule)
    task_relevant: list[str] | None = None  # explicit override
    scene_source: str = "auto"  # auto | snapshot | model
    cameras: list[str] | None = None
    cache_dir: Path | None = None
    seed: int = 0
    max_buffer: int | None = None
    max_side: int | None = None


def load_scene(scene: str | None, scene_objects: str | None,
               cameras: Sequence[str] | None = None) -> SceneInput:
    """Read ``--scene`` (PNG with optional sidecar, or snapshot JSON) or ``--scene-objects``."""
    from stagecraft_cli.episodes.snapshot import SUFFIX, load_snapshot, read_rgb, sidecar_for
    from stagecraft_cli.util.digest import file_digest

    if scene_objects is not None:
        names = [n.strip() for n in scene_objects.split(",") if n.strip()]
        if not names:
            raise BadInput("--scene-objects is empty: list the objects, comma-separated")
        return SceneInput(objects=sorted(set(names)),
                          inputs=[PlanInput(role="scene-objects", path=None, digest=None)])
    if scene is None:
        raise BadInput("no new scene: give --scene now.png, --scene now.snapshot.json or "
                       "--scene-objects a,b,c")
    p = Path(scene)
    if not p.exists():
        raise BadInput("no such scene file", path=p)
    out = SceneInput()
    is_json = p.name.endswith(SUFFIX) or p.suffix == ".json"
    side = p if is_json else sidecar_for(p)
    snap = None
    if side.is_file():
        snap, base = load_snapshot(side)
        out.truth = snap.inventory
        out.task = snap.task
        out.inputs.append(PlanInput(role="scene-snapshot", path=str(side),
                                    digest=file_digest(side)))
        cams = [c for c in (cameras or list(snap.cameras)) if c in snap.cameras]
        if snap.main_camera in cams:
            cams.remove(snap.main_camera)
            cams.insert(0, snap.main_camera)
        frames = []
        for c in cams or [snap.main_camera]:
            f = base / snap.cameras[c].rgb
            if f.is_file():
                frames.append(read_rgb(f))
                out.cameras.append(c)
        if not is_json and not frames:
            frames = [read_rgb(p)]
        out.image = side_by_side(frames) if frames else None
    elif is_json:
        raise BadInput("not a snapshot file", path=p)
    else:
        out.image = read_rgb(p)  # raises BadInput when unreadable
    if not is_json:
        out.inputs.insert(0, PlanInput(role="scene-image", path=str(p), digest=file_digest(p)))
    return out


def labelled(episodes: Sequence[Episode]) -> tuple[list[Episode], list[str], list[str]]:
    """(episodes with a success/failure outcome, ids without one, ids whose outcome comes from
    the data itself because no label was set). A label wins over a recorded outcome."""
    ok, missing, from_data = [], [], []
    for e in episodes:
        if e.outcome in (Outcome.success, Outcome.failure):
            ok.append(e)
        elif e.label is None and e.recorded_outcome in (Outcome.success, Outcome.failure):
            ok.append(e.model_copy(update={"label": Label(outcome=e.recorded_outcome,
                                                          source="data")}))
            from_data.append(e.id)
        else:
            missing.append(e.id)
    return ok, missing, from_data


def _ids(ids: Sequence[str], n: int = 5) -> str:
    head = ", ".join(ids[:n])
    return head + (f" and {len(ids) - n} more" if len(ids) > n else "")


def _describe(name: str, descriptions: dict[str, str]) -> str:
    return descriptions.get(name) or name.replace("_", " ")


def _descriptions(episodes: Sequence[Episode], *extra: Inventory | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for inv in [e.inventory for e in episodes] + list(extra):
        for o in (inv.objects if inv else []):
            if o.description and o.name not in out:
                out[o.name] = o.description
    return out


def _usage(model: Provider | None, stats: InventoryStats | None = None) -> UsageRecord | None:
    if model is None:
        return None
    u = model.usage
    return UsageRecord(provider=model.kind, model=model.spec, requests=u.requests,
                       attempts=u.attempts, input_tokens=u.input_tokens,
                       output_tokens=u.output_tokens, thought_tokens=u.thought_tokens,
                       latency_s=round(u.latency_s, 3), images_sent=u.images_sent,
                       bytes_sent=u.bytes_sent, cache_hits=stats.cache_hits if stats else 0)


def _rule_used(rule: sets.Rule, d: sets.Decision | None) -> RuleUsed:
    return RuleUsed(name="paper" if rule.is_paper else "modified", description=rule.describe(),
                    ranking=rule.ranking.value, min_episodes=rule.min_episodes,
                    tolerance=rule.tolerance, z=rule.z,
                    best_score=d.best_score if d else None, fallback_policy=rule.fallback.value,
                    fallback_used=d.fallback.value if d and d.fallback else None,
                    assumption=sets.MOST_SHARED_ASSUMPTION if d and d.fallback else None,
                    tie_break=sets.TIE_BREAK,
                    task_relevant_source=d.task_relevant_source if d else "inferred")


def _table(d: sets.Decision) -> list[SetRow]:
    best = {r.objects for r in d.best}
    return [SetRow(objects=sorted(r.objects), episodes=r.episodes, successes=r.successes,
                   rate=r.rate, interval=(r.low, r.high) if r.low is not None else None,
                   in_best=r.objects in best, chosen=d.chosen is not None and
                   r.objects == d.chosen.objects, episode_ids=list(r.episode_ids))
            for r in d.table]


def _keep_remove(d: sets.Decision, descriptions: dict[str, str]):
    keep = []
    for n in sorted(d.kept):
        why = ("task-relevant (in every successful episode)" if n in d.task_relevant
               else "in the best set that fits the scene")
        if n in d.protected:
            why = "task-relevant: kept against the rule"
        keep.append(KeepObject(name=n, task_relevant=n in d.task_relevant, reason=why))
    remove = []
    for n in sorted(d.remove):
        why = ("never seen in any episode" if n in d.unseen
               else "not in the chosen best set")
        remove.append(RemoveObject(name=n, description=_describe(n, descriptions), reason=why))
    return keep, remove


def reason(episodes: Sequence[Episode], scene: SceneInput, opts: ReasonOptions, *,
           model: Provider | None = None, inputs: Sequence[PlanInput] = (),
           progress: Callable[[str], None] | None = None) -> Plan:
    """Build the plan. Raises BadInput (exit 2) for inputs the chosen mode cannot use."""
    if opts.mode not in MODES:
        raise BadInput(f"unknown mode {opts.mode!r}: use one of {', '.join(MODES)}")
    if not episodes:
        raise BadInput("no episodes found")
    lab, unlabelled, from_data = labelled(episodes)
    if not lab:
        raise BadInput(f"none of the {len(episodes)} episodes has a success/failure label; run "
                       "`stagecraft label` first")
    if not any(e.outcome is Outcome.success for e in lab):
        raise BadInput(f"none of the {len(lab)} labelled episodes succeeded, so no object set is "
                       "known to work; record or label successful rollouts first")
    warnings = []
    if from_data:
        warnings.append(f"{len(from_data)} episodes have no label; used the outcome recorded in "
                        "the data (confirm with `stagecraft label --from-data`)")
    if unlabelled:
        warnings.append(f"{len(unlabelled)} episodes without a label were left out: "
                        f"{_ids(unlabelled)}")
    tasks = sorted({e.task for e in lab})
    if len(tasks) > 1:
        warnings.append(f"episodes of {len(tasks)} different tasks are mixed: {tasks}")
    if opts.mode == "solver":
        plan = _solver(lab, scene, opts, model, warnings, progress)
    else:
        plan = _vlm(lab, scene, opts, model, warnings)
    plan.inputs = list(inputs) + list(scene.inputs)
    plan.task = tasks[0] if len(tasks) == 1 else None
    return plan


def _scene_objects(scene: SceneInput, opts: ReasonOptions, model: Provider | None,
                   vocabulary: set[str], stats: InventoryStats) -> tuple[list[str], str,
                                                                       Inventory | None]:
    if scene.objects is not None:
        return scene.objects, "scene-objects", None
    use_model = opts.scene_source == "model" or (opts.scene_source == "auto"
                                                 and scene.truth is None)
    if not use_model:
        if scene.truth is None:
            raise BadInput("the scene's snapshot has no ground-truth inventory; pass --model "
                           "to list its objects, or --scene-objects a,b,c")
        return sorted(scene.truth.names), "snapshot", scene.truth
    if model is None:
        raise BadInput("the scene image has no snapshot ground truth beside it (now.snapshot."
                       "json); pass --model to list its objects, or --scene-objects a,b,c")
    if scene.image is None:
        raise BadInput("the scene has no image for the model to look at")
    objs = ask_objects(scene.image, model, opts.cache_dir, cameras=scene.cameras,
                       vocabulary=vocabulary, stats=stats, max_side=opts.max_side)
    inv = Inventory(objects=objs, source=f"model:{model.spec}")
    return sorted(inv.names), f"model:{model.spec}", inv


def _solver(lab: list[Episode], scene: SceneInput, opts: ReasonOptions, model: Provider | None,
            warnings: list[str], progress) -> Plan:
    stats = InventoryStats()
    missing = [e for e in lab if e.inventory is None]
    inventories = {e.id: e.inventory for e in lab if e.inventory is not None}
    source = "episodes"
    if missing:
        if model is None:
            raise BadInput(f"{len(missing)} of {len(lab)} labelled episodes have no object "
                           f"inventory ({_ids([e.id for e in missing])}); add one with "
                           "`stagecraft label --objects` or `label --inventory MODEL`, or pass "
                           "--model here (or use --mode vlm)")
        vocab = {n for inv in inventories.values() for n in inv.names}
        inventories.update(infer_inventories(missing, model, opts.cache_dir, opts.cameras,
                                             vocabulary=vocab, stats=stats,
                                             on_progress=progress))
        source = f"model:{model.spec}" if len(missing) == len(lab) else \
            f"episodes + model:{model.spec}"
    vocab = {n for inv in inventories.values() for n in inv.names}
    names, scene_source, scene_inv = _scene_objects(scene, opts, model, vocab, stats)
    obs = [sets.Observation(inventories[e.id].names, e.outcome is Outcome.success, e.id)
           for e in lab]
    try:
        d = sets.solve(obs, names, opts.rule, task_relevant=opts.task_relevant)
    except sets.SolverError as e:
        raise BadInput(str(e)) from None
    descriptions = _descriptions(lab, scene_inv, scene.truth)
    keep, remove = _keep_remove(d, descriptions)
    warnings.extend(d.notes)
    if d.fallback:
        warnings.append(f"fallback used: {d.fallback.value}")
    return Plan(tool_version=__version__, mode="solver", model=model.spec if model else None,
                prompt="reason_inventory" if model else None,
                prompt_digest=load_prompt("reason_inventory").digest if model else None,
                inputs=[], inventory_source=source, set_table=_table(d),
                rule=_rule_used(opts.rule, d), scene=Scene(objects=names, source=scene_source),
                keep=keep, remove=remove, warnings=warnings, usage=_usage(model, stats))


def balanced_order(episodes: Sequence[Episode], seed: int = 0,
                   limit: int | None = None) -> list[Episode]:
    """Successes and failures interleaved in proportion, each shuffled with ``seed``."""
    rng = random.Random(seed)
    wins = [e for e in episodes if e.outcome is Outcome.success]
    losses = [e for e in episodes if e.outcome is Outcome.failure]
    rng.shuffle(wins)
    rng.shuffle(losses)
    total = len(wins) + len(losses)
    out: list[Episode] = []
    i = j = 0
    while i + j < total:
        # take from whichever class is furthest behind its share of the order so far
        if j >= len(losses) or (i < len(wins) and i * total <= (i + j) * len(wins)):
            out.append(wins[i])
            i += 1
        else:
            out.append(losses[j])
            j += 1
    return out[:limit] if limit else out


def build_vlm_request(order: Sequence[Episode], scene_image: np.ndarray, task: str, mode: str,
                      model: Provider, cameras: Sequence[str] | None, vocabulary: set[str],
                      max_side: int | None = None) -> tuple[ModelRequest, str, str]:
    """(request, prompt name, prompt digest) for the paper's single call or the naive one."""
    prompt = load_prompt("reason_stagecraft" if mode == "vlm" else "reason_naive")
    side = max_side or model.limits.max_side
    parts: list = [TextPart(f"In-context rollouts of the policy ({len(order)}):")]
    cams_used: list[str] = []
    for k, ep in enumerate(order, 1):
        cams = [c for c in (cameras or ep.cameras) if c in ep.cameras] or ep.cameras[:1]
        cams_used = cams_used or cams
        img = fit(side_by_side([ep.first_frame(c) for c in cams]), side)
        label = "SUCCESS" if ep.outcome is Outcome.success else "FAILURE"
        parts += [TextPart(f"v{k}: {label}"), encode(img)]
    parts += [TextPart("NEW SCENE:"), encode(fit(scene_image, side))]
    vocab = (vocabulary_text(vocabulary) if vocabulary else "")
    parts.append(TextPart(prompt.render(task=task, n=str(len(order)),
                                        views=views_phrase(cams_used),
                                        vocabulary=vocab)))
    req = ModelRequest(parts=parts, schema=answer_schema(naive=mode == "naive"),
                       schema_name="policy_execution_analysis", max_output_tokens=16384)
    return req, prompt.name, prompt.digest


def _vlm(lab: list[Episode], scene: SceneInput, opts: ReasonOptions, model: Provider | None,
         warnings: list[str]) -> Plan:
    if model is None:
        raise BadInput(f"--mode {opts.mode} needs --model (for example gemini:gemini-2.5-pro)")
    if scene.image is None:
        raise BadInput(f"--mode {opts.mode} needs a scene image (--scene now.png): the model "
                       "must see the scene")
    order = balanced_order(lab, opts.seed, opts.max_buffer)
    if opts.max_buffer and len(lab) > opts.max_buffer:
        warnings.append(f"buffer cut to {opts.max_buffer} of {len(lab)} episodes (balanced)")
    vocab = {n for e in lab if e.inventory for n in e.inventory.names}
    if scene.truth:
        vocab |= scene.truth.names
    task = lab[0].task or scene.task or "(not given)"
    req, pname, pdigest = build_vlm_request(order, scene.image, task, opts.mode, model,
                                            opts.cameras, vocab, opts.max_side)
    reply = model.complete(req)
    labels = {f"v{k}": ep for k, ep in enumerate(order, 1)}
    buffer = [{"label": f"v{k}", "episode": ep.id, "outcome": ep.outcome.value}
              for k, ep in enumerate(order, 1)]
    try:
        a = parse_analysis(reply.data) if opts.mode == "vlm" else parse_naive(reply.data)
    except AnswerError as e:
        from stagecraft_cli.models import ModelError

        raise ModelError(f"{model.spec}: the answer is not a usable analysis ({e})") from None
    truth = None
    if scene.objects is not None:
        truth = frozenset(scene.objects)
    elif scene.truth is not None:
        truth = frozenset(scene.truth.names)
    model_scene = set(a.scene or [])
    scene_names = sorted(model_scene or (truth or set()))
    outcomes = {k: ep.outcome is Outcome.success for k, ep in labels.items()}
    if opts.mode == "vlm":
        audit = audit_analysis(a, outcomes, truth if truth and vocab else None)
        rows = table_from_analysis(a)
        best = max((r.rate for r in rows if r.rate), default=None)
        set_table = [SetRow(objects=sorted(r.objects), episodes=r.episodes,
                            successes=r.successes, rate=r.rate,
                            interval=(r.low, r.high) if r.low is not None else None,
                            in_best=best is not None and r.rate >= best - sets.EPS,
                            episode_ids=[labels[x].id if x in labels else x
                                         for x in r.episode_ids])
                     for r in rows]
    else:
        audit = None
        set_table = []
        for n in a.actions:
            if n not in model_scene and (truth is None or n not in truth):
                warnings.append(f"the model removes {n}, which it did not list in the scene")
    valid = [n for n in dict.fromkeys(a.actions)
             if n in model_scene or (truth is not None and n in truth)]
    dropped = [n for n in a.actions if n not in valid]
    if dropped:
        warnings.append(f"ignored removals of objects not in the scene: {', '.join(dropped)}")
    if audit and not audit.agrees:
        warnings.append("prompt-following failure: " + "; ".join(
            x.message for x in audit.problems))
    remove = [RemoveObject(name=n, description=_describe(n, a.descriptions),
                           reason="the model's deduced action") for n in valid]
    keep_names = sorted(set(scene_names) - set(valid))
    relevant = set()
    if a.categories:
        successful = [c.objects for c in a.categories if c.rate]
        relevant = set(frozenset.intersection(*successful)) if successful else set()
    keep = [KeepObject(name=n, task_relevant=n in relevant, reason="not removed by the model")
            for n in keep_names]
    return Plan(tool_version=__version__, mode=opts.mode, model=model.spec, prompt=pname,
                prompt_digest=pdigest, inputs=[], inventory_source="model-answer",
                buffer=buffer, set_table=set_table,
                rule=_rule_used(sets.Rule(), None) if opts.mode == "vlm" else None,
                scene=Scene(objects=scene_names, source="model-answer" if model_scene
                            else "snapshot"),
                keep=keep, remove=remove, warnings=warnings, usage=_usage(model),
                audit=audit,
                model_answer=reply.data if isinstance(reply.data, dict) else None)
