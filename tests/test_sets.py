"""The object-set rule, read like the paper's examples."""

from __future__ import annotations

import pytest

from stagecraft_cli.reason.sets import (
    Fallback,
    NoContainedSet,
    NoEpisodes,
    NoSuccess,
    Observation,
    Ranking,
    Rule,
    build_table,
    solve,
    task_relevant_of,
    wilson_interval,
)

CUP = "red_cup"


def episodes(objects: set[str], successes: int, failures: int, tag: str = "") -> list[Observation]:
    objs = frozenset(objects) | {CUP}
    return ([Observation(objs, True, f"{tag}s{i}") for i in range(successes)]
            + [Observation(objs, False, f"{tag}f{i}") for i in range(failures)])


def test_weak_policy_removes_every_distractor():
    # pi_weak: 78 % alone, worse with each distractor (environments Zero, One, Two).
    buffer = (episodes(set(), 8, 2, "zero") + episodes({"mug"}, 5, 5, "one")
              + episodes({"mug", "bowl"}, 2, 8, "two"))
    d = solve(buffer, {CUP, "mug", "bowl", "plush"})  # environment Three
    assert d.kept == {CUP}
    assert d.remove == {"mug", "bowl", "plush"}
    assert d.fallback is None and d.chosen.objects == {CUP}


def test_strong_policy_removes_only_the_unseen_object():
    buffer = (episodes(set(), 10, 0, "zero") + episodes({"mug"}, 10, 0, "one")
              + episodes({"mug", "bowl"}, 10, 0, "two"))
    d = solve(buffer, {CUP, "mug", "bowl", "plush"})
    assert d.kept == {CUP, "mug", "bowl"}
    assert d.remove == {"plush"}
    assert d.unseen == {"plush"}


def test_unseen_object_is_always_removed_even_with_a_perfect_policy():
    buffer = episodes({"mug"}, 5, 0)
    d = solve(buffer, {CUP, "mug", "toaster"})
    assert d.remove == {"toaster"}


def test_tolerated_distractor_stays():
    buffer = episodes(set(), 4, 1) + episodes({"mug"}, 5, 0) + episodes({"bowl"}, 1, 4)
    d = solve(buffer, {CUP, "mug", "bowl"})
    assert d.kept == {CUP, "mug"} and d.remove == {"bowl"}
    assert solve(buffer, {CUP, "mug"}).remove == frozenset()


def test_one_lucky_success_misleads_the_paper_rule_and_the_options_fix_it():
    # environment Two seen once, and that one rollout happened to succeed
    buffer = episodes(set(), 8, 2) + episodes({"mug", "bowl"}, 1, 0)
    scene = {CUP, "mug", "bowl"}
    assert solve(buffer, scene).remove == frozenset()  # the paper's rule trusts it
    assert solve(buffer, scene, Rule(min_episodes=3)).remove == {"mug", "bowl"}
    assert solve(buffer, scene, Rule(ranking=Ranking.wilson_lower)).remove == {"mug", "bowl"}
    assert not Rule(min_episodes=3).is_paper and Rule().is_paper


def test_tolerance_lets_near_best_sets_join():
    buffer = episodes(set(), 10, 0) + episodes({"mug"}, 9, 1)
    assert solve(buffer, {CUP, "mug"}).remove == {"mug"}
    assert solve(buffer, {CUP, "mug"}, Rule(tolerance=0.1)).remove == frozenset()


def test_fallback_keeps_the_intersection_and_says_so():
    # the best set {cup, mug, bowl} is not in the scene (no bowl); nothing else reaches 100 %
    buffer = episodes({"mug", "bowl"}, 5, 0) + episodes(set(), 3, 2)
    d = solve(buffer, {CUP, "mug", "plush"})
    assert d.fallback is Fallback.most_shared
    assert d.kept == {CUP, "mug"} and d.remove == {"plush"}
    assert any("assuming" in n for n in d.notes)
    with pytest.raises(NoContainedSet):
        solve(buffer, {CUP, "mug", "plush"}, Rule(fallback=Fallback.refuse))


def test_ties_are_broken_deterministically():
    buffer = episodes({"mug"}, 3, 0) + episodes({"bowl"}, 3, 0)
    d1 = solve(buffer, {CUP, "mug", "bowl"})
    d2 = solve(list(reversed(buffer)), {CUP, "mug", "bowl"})
    assert d1.kept == d2.kept == {CUP, "bowl"}  # alphabetically first of two equal sets
    assert any("tie broken" in n for n in d1.notes)
    # larger beats more episodes; more episodes beats alphabetical order
    buffer = episodes({"apple"}, 2, 0) + episodes({"mug"}, 5, 0) + episodes({"apple", "mug"}, 1, 0)
    assert solve(buffer, {CUP, "mug", "apple"}).kept == {CUP, "mug", "apple"}
    buffer = buffer[:-1]
    assert solve(buffer, {CUP, "mug", "apple"}).kept == {CUP, "mug"}


def test_task_relevant_objects_are_inferred_and_protected_when_given():
    buffer = episodes(set(), 4, 0) + episodes({"mug"}, 0, 4)
    assert task_relevant_of(buffer) == {CUP}
    d = solve(buffer, {CUP, "mug"})
    assert d.task_relevant == {CUP} and CUP in d.kept
    # a user saying the mug is task-relevant keeps it against the rule
    d = solve(buffer, {CUP, "mug"}, task_relevant={CUP, "mug"})
    assert d.remove == frozenset() and d.protected == {"mug"}
    assert d.task_relevant_source == "given"
    # explicit empty override: nothing protected; the rule still decides
    assert solve(buffer, {CUP, "mug"}, task_relevant=()).remove == {"mug"}


def test_no_success_and_no_episodes_refuse():
    with pytest.raises(NoSuccess, match="no episode succeeded"):
        solve(episodes({"mug"}, 0, 3), {CUP})
    with pytest.raises(NoEpisodes):
        solve([], {CUP})
    with pytest.raises(NoSuccess, match="at least 5"):
        solve(episodes({"mug"}, 2, 1), {CUP}, Rule(min_episodes=5))


def test_table_and_wilson():
    t = build_table(episodes({"mug"}, 8, 2) + episodes(set(), 1, 0))
    row = next(r for r in t if r.objects == {CUP, "mug"})
    assert (row.episodes, row.successes, row.rate) == (10, 8, 0.8)
    lo, hi = wilson_interval(8, 10)
    assert row.low == lo and row.high == hi
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    assert wilson_interval(5, 5)[1] == pytest.approx(1.0)
