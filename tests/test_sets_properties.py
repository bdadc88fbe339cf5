"""Property tests of the object-set rule (hypothesis)."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from stagecraft_cli.reason.sets import Observation, Ranking, Rule, solve

NAMES = ["cup", "mug", "bowl", "plush", "block", "cloth"]
objsets = st.frozensets(st.sampled_from(NAMES), max_size=5)
obs = st.builds(Observation, objects=objsets, success=st.booleans())
buffers = st.lists(obs, min_size=1, max_size=40).filter(lambda b: any(o.success for o in b))
rules = st.builds(Rule, ranking=st.sampled_from(list(Ranking)),
                  min_episodes=st.sampled_from([1, 1, 2]),
                  tolerance=st.sampled_from([0.0, 0.0, 0.2]))


def _solve(buffer, scene, rule):
    try:
        return solve(buffer, scene, rule)
    except ValueError:  # NoSuccess under min_episodes: a refusal, not an answer
        return None


@settings(max_examples=150, deadline=None)
@given(buffers, objsets, rules)
def test_kept_set_comes_from_the_best_group_and_only_scene_objects_go(buffer, scene, rule):
    d = _solve(buffer, scene, rule)
    if d is None:
        return
    assert d.chosen in d.best
    assert d.remove <= scene and d.kept <= scene and d.kept | d.remove == scene
    assert not d.kept & d.remove
    if d.fallback is None:
        assert d.kept == d.chosen.objects
    else:
        assert d.kept == d.chosen.objects & scene
        assert not any(s.objects <= scene for s in d.best)
    # inferred task-relevant objects never need protecting: every best set contains them
    assert d.protected == frozenset()
    assert not d.task_relevant & d.remove


@settings(max_examples=150, deadline=None)
@given(buffers, objsets, rules)
def test_removal_is_minimal_under_the_rule(buffer, scene, rule):
    d = _solve(buffer, scene, rule)
    if d is None:
        return
    fitting = [s for s in d.best if s.objects <= scene]
    if fitting:
        assert len(d.remove) == len(scene) - max(len(s.objects) for s in fitting)
    best_score = max(s.score(rule.ranking) for s in d.best)
    assert all(s.score(rule.ranking) >= best_score - rule.tolerance - 1e-9 for s in d.best)
    # any object never seen in an episode is removed
    seen = frozenset().union(*(o.objects for o in buffer))
    assert scene - seen <= d.remove


@settings(max_examples=60, deadline=None)
@given(buffers, objsets, st.randoms(use_true_random=False))
def test_order_of_episodes_does_not_matter(buffer, scene, rnd: random.Random):
    shuffled = list(buffer)
    rnd.shuffle(shuffled)
    a, b = solve(buffer, scene), solve(shuffled, scene)
    assert (a.kept, a.remove, a.chosen.objects) == (b.kept, b.remove, b.chosen.objects)
