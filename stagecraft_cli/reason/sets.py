"""The object-set rule of StageCraft, exactly and with its open cases decided. Pure: no I/O.

Vocabulary (paper, Method section):
- an *object set* is the frozenset of object names in an episode's initial scene;
- ``sr(s)`` is the empirical success rate of the episodes whose object set is ``s``;
- ``S`` ("the best group") holds the sets whose score reaches the best observed score;
- for a new scene ``X0`` the kept set is the largest ``s`` in ``S`` with ``s <= X0``; everything
  else in ``X0`` is removed.

Decisions the paper leaves open, each named in the returned ``Decision`` (and so in the plan):
- no set of ``S`` inside the scene: ``Fallback.most_shared`` (default) keeps ``s & X0`` for the
  ``s`` in ``S`` sharing most objects with the scene, assuming that removing objects never lowers
  success; ``Fallback.refuse`` raises ``NoContainedSet`` instead;
- ties: sorted by the key documented in ``TIE_BREAK`` (deterministic, independent of input order);
- sets seen once: ``Rule.min_episodes`` drops thin sets from ``S``; ``Ranking.wilson_lower``
  scores each set by the lower Wilson bound instead of the raw rate. Defaults are the paper's;
- no successful episode: ``NoSuccess`` is raised; ``S`` only ever holds sets with a success.
Objects present in every successful episode are task-relevant and are never removed, unless the
caller passes ``task_relevant`` explicitly (an empty set switches the protection off).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import StrEnum

EPS = 1e-12
TIE_BREAK = ("larger set first, then higher score, then more episodes, then the "
             "alphabetically first sorted list of names")
MOST_SHARED_ASSUMPTION = ("removing objects never lowers the success rate, so the scene minus "
                          "the objects the chosen best set lacks is at least as good")


class SolverError(ValueError):
    """The rule cannot be applied to these inputs."""


class NoEpisodes(SolverError):
    pass


class NoSuccess(SolverError):
    pass


class NoContainedSet(SolverError):
    pass


class Ranking(StrEnum):
    rate = "rate"  # the paper: raw success rate
    wilson_lower = "wilson-lower"  # lower bound of the Wilson score interval


class Fallback(StrEnum):
    most_shared = "most-shared"
    refuse = "refuse"


@dataclass(frozen=True)
class Observation:
    """One labelled episode: its initial object set and whether it succeeded."""

    objects: frozenset[str]
    success: bool
    episode: str = ""


@dataclass(frozen=True)
class SetStats:
    """One row of the object-set table. ``episodes``/``successes`` are None when only a rate
    is known (a model's answer in the reference format)."""

    objects: frozenset[str]
    rate: float
    episodes: int | None = None
    successes: int | None = None
    low: float | None = None
    high: float | None = None
    episode_ids: tuple[str, ...] = ()

    def score(self, ranking: Ranking) -> float:
        if ranking is Ranking.rate:
            return self.rate
        if self.low is None:
            raise SolverError("the Wilson lower bound needs episode counts for every set")
        return self.low

    @property
    def has_success(self) -> bool:
        return self.successes > 0 if self.successes is not None else self.rate > EPS


@dataclass(frozen=True)
class Rule:
    ranking: Ranking = Ranking.rate
    min_episodes: int = 1
    tolerance: float = 0.0  # sets within this much of the best score also join S (paper: 0)
    z: float = 1.96  # Wilson interval width (95 %)
    fallback: Fallback = Fallback.most_shared

    @property
    def is_paper(self) -> bool:
        return (self.ranking is Ranking.rate and self.min_episodes <= 1
                and self.tolerance == 0.0)

    def describe(self) -> str:
        parts = ["raw success rate" if self.ranking is Ranking.rate
                 else f"Wilson lower bound (z={self.z:g})"]
        if self.min_episodes > 1:
            parts.append(f"sets with at least {self.min_episodes} episodes")
        if self.tolerance:
            parts.append(f"within {self.tolerance:g} of the best")
        return ("paper rule: " if self.is_paper else "modified rule: ") + ", ".join(parts)


@dataclass(frozen=True)
class Decision:
    table: tuple[SetStats, ...]  # every set, best score first (tie order)
    best: tuple[SetStats, ...]  # S, in tie order
    best_score: float
    scene: frozenset[str]
    chosen: SetStats | None  # the set of S the kept objects come from
    kept: frozenset[str]
    remove: frozenset[str]
    task_relevant: frozenset[str]
    task_relevant_source: str  # "inferred" (in every success) or "given"
    fallback: Fallback | None  # None when the paper's rule applied directly
    rule: Rule
    protected: frozenset[str] = frozenset()  # task-relevant objects kept against the rule
    unseen: frozenset[str] = frozenset()  # scene objects no episode had
    excluded: tuple[SetStats, ...] = ()  # sets left out of S by min_episodes
    notes: tuple[str, ...] = field(default=())


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion; (0, 1) for n == 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def build_table(observations: Iterable[Observation], z: float = 1.96) -> list[SetStats]:
    """Group episodes by object set; rows sorted by set (stable, input-order independent)."""
    groups: dict[frozenset[str], list[Observation]] = {}
    for o in observations:
        groups.setdefault(frozenset(o.objects), []).append(o)
    rows = []
    for objs, obs in groups.items():
        n = len(obs)
        k = sum(1 for o in obs if o.success)
        low, high = wilson_interval(k, n, z)
        rows.append(SetStats(objects=objs, rate=k / n, episodes=n, successes=k, low=low,
                             high=high, episode_ids=tuple(o.episode for o in obs)))
    rows.sort(key=lambda r: (len(r.objects), sorted(r.objects)))
    return rows


def _tie_key(row: SetStats, ranking: Ranking) -> tuple:
    return (-len(row.objects), -row.score(ranking), -(row.episodes or 0), sorted(row.objects))


def task_relevant_of(observations: Iterable[Observation]) -> frozenset[str]:
    """Objects present in every successful episode (empty if there is none)."""
    common: frozenset[str] | None = None
    for o in observations:
        if o.success:
            common = frozenset(o.objects) if common is None else common & o.objects
    return common or frozenset()


def _task_relevant_of_table(table: Iterable[SetStats]) -> frozenset[str]:
    common: frozenset[str] | None = None
    for r in table:
        if r.has_success:
            common = r.objects if common is None else common & r.objects
    return common or frozenset()


def decide(table: Iterable[SetStats], scene: Iterable[str], rule: Rule = Rule(), *,
           task_relevant: Iterable[str] | None = None) -> Decision:
    """Apply the rule to an object-set table and a scene inventory."""
    table = list(table)
    scene = frozenset(scene)
    if not table:
        raise NoEpisodes("no labelled episodes: the rule needs successes and failures to compare")
    if not any(r.has_success for r in table):
        raise NoSuccess("no episode succeeded, so no object set is known to work; record or "
                        "label some successful rollouts first")
    eligible = [r for r in table if r.episodes is None or r.episodes >= rule.min_episodes]
    excluded = tuple(r for r in table
                     if r.episodes is not None and r.episodes < rule.min_episodes)
    candidates = [r for r in eligible if r.has_success]
    if not candidates:
        raise NoSuccess(f"no object set with at least {rule.min_episodes} episodes has a success; "
                        "lower --min-episodes or record more rollouts")
    best_score = max(r.score(rule.ranking) for r in candidates)
    best = sorted((r for r in candidates
                   if r.score(rule.ranking) >= best_score - rule.tolerance - EPS),
                  key=lambda r: _tie_key(r, rule.ranking))
    notes: list[str] = []

    contained = [r for r in best if r.objects <= scene]
    fallback = None
    if contained:
        chosen = contained[0]  # best is already in tie order
        kept = chosen.objects
        if len(contained) > 1 and len(contained[1].objects) == len(chosen.objects):
            notes.append(f"{sum(len(r.objects) == len(chosen.objects) for r in contained)} best "
                         f"sets of size {len(chosen.objects)} fit the scene; tie broken by "
                         f"{TIE_BREAK}")
    elif rule.fallback is Fallback.refuse:
        raise NoContainedSet("no best object set is contained in the scene (the paper's rule "
                             "has no answer); use the most-shared fallback or re-stage the scene")
    else:
        fallback = Fallback.most_shared
        chosen = min(best, key=lambda r: (-len(r.objects & scene), len(r.objects - scene),
                                          *_tie_key(r, rule.ranking)))
        kept = chosen.objects & scene
        missing = sorted(chosen.objects - scene)
        notes.append(f"no best set is contained in the scene; kept the objects it shares with "
                     f"the best set {sorted(chosen.objects)} (missing from the scene: "
                     f"{', '.join(missing)}), assuming {MOST_SHARED_ASSUMPTION}")

    if task_relevant is None:
        relevant = _task_relevant_of_table(table)
        source = "inferred"
    else:
        relevant = frozenset(task_relevant)
        source = "given"
    protected = (relevant & scene) - kept
    if protected:
        notes.append(f"kept task-relevant {sorted(protected)} although the rule would remove them")
    kept = kept | protected
    seen = frozenset().union(*(r.objects for r in table))
    unseen = scene - seen
    if unseen:
        notes.append(f"never seen in any episode, so removed: {sorted(unseen)}")
    missing_relevant = relevant - scene
    if missing_relevant:
        notes.append(f"task-relevant objects missing from the scene: {sorted(missing_relevant)}")
    ordered = sorted(table, key=lambda r: (-r.score(rule.ranking), *_tie_key(r, rule.ranking)))
    return Decision(table=tuple(ordered), best=tuple(best), best_score=best_score, scene=scene,
                    chosen=chosen, kept=kept, remove=scene - kept, task_relevant=relevant,
                    task_relevant_source=source, fallback=fallback, rule=rule,
                    protected=protected, unseen=unseen, excluded=excluded, notes=tuple(notes))


def solve(observations: Iterable[Observation], scene: Iterable[str], rule: Rule = Rule(), *,
          task_relevant: Iterable[str] | None = None) -> Decision:
    """Table + rule in one call. ``task_relevant=None`` infers it from the successes."""
    return decide(build_table(observations, rule.z), scene, rule, task_relevant=task_relevant)
