"""Calibration of the scripted policies, measured (not asserted by rule).

Seeds 100..105 (not the seeds of docs/simulation.md). Tolerances, with 6 episodes per cell:
- mechanisms (Lookalike, Obstruction, Neighbour pooled, 18 episodes per policy): the strong
  policy's success rate exceeds the weak one's by at least 25 points, and is at least 60%;
- harmless distractors cost each policy at most 2 of 6 episodes against Zero.
"""

from __future__ import annotations

import pytest

import stagecraft_cli.sim  # noqa: F401

pytest.importorskip("mujoco")
pytest.importorskip("pinocchio")

from stagecraft_cli.sim.catalog import get_task, resolve_preset  # noqa: E402
from stagecraft_cli.sim.rollout import run_episode  # noqa: E402

SEEDS = range(100, 106)


def rate(preset: str, policy: str, task: str = "red_cup") -> float:
    objs = resolve_preset(get_task(task), preset)
    wins = [run_episode(task, objs, s, policy, record=False).success for s in SEEDS]
    return sum(wins) / len(wins)


@pytest.mark.slow
def test_weak_drops_more_than_strong_and_harmless_costs_little():
    r = {(p, pol): rate(p, pol) for p in ("Zero", "Harmless", "Lookalike", "Obstruction",
                                          "Neighbour") for pol in ("weak", "strong")}
    hard = ("Lookalike", "Obstruction", "Neighbour")
    weak = sum(r[(p, "weak")] for p in hard) / 3
    strong = sum(r[(p, "strong")] for p in hard) / 3
    assert strong - weak >= 0.25, r
    assert strong >= 0.6, r
    for pol in ("weak", "strong"):
        assert r[("Zero", pol)] - r[("Harmless", pol)] <= 2 / 6 + 1e-9, r
