"""A small run of tests/bench/bench_ground.py: on seeded simulator scenes our grasp points beat
the goal (median horizontal error <= 8 mm) and the reference method (box centre, one pixel)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "bench"))

import bench_ground  # noqa: E402


def test_grasp_points_beat_the_goal_and_the_reference_on_sim_scenes():
    rows = bench_ground.measure(range(8))
    s = bench_ground.summary(rows)
    assert s["visible"] >= 30
    assert s["ours"]["no_estimate"] == 0
    assert s["ours"]["median_mm"] <= 8.0
    assert s["ours"]["median_mm"] * 2 < s["reference"]["median_mm"]
    assert s["ours"]["median_top_error_mm"] <= 5.0
