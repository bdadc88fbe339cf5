"""The README's step-by-step pipeline on the shipped sample data, offline and with no model:
reason -> ground -> execute (sim), through the real CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import stagecraft_cli.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from stagecraft_cli.cli import main

DATA = Path(__file__).resolve().parents[1] / "datasets"
BUFFER, SCENE = DATA / "red_cup_weak", DATA / "scenes" / "three.png"


def run(*args) -> int:
    try:
        main([str(a) for a in args])
    except SystemExit as e:
        return int(e.code or 0)
    return 0


@pytest.mark.skipif(not BUFFER.is_dir(), reason="sample data missing")
def test_readme_pipeline_on_sample_data(tmp_path, capsys):
    plan, targets, result = tmp_path / "plan.json", tmp_path / "targets.json", tmp_path / "r.json"
    assert run("reason", BUFFER, "--scene", SCENE, "-o", plan) == 0
    p = json.loads(plan.read_text())
    # The weak policy's buffer: Zero 3/4, One (orange cup) 1/4, Two (+ tall bottle) 1/4; the
    # best set is Zero's, so every distractor goes and the task objects stay.
    assert sorted(r["name"] for r in p["remove"]) == ["brown_box", "orange_cup", "tall_bottle"]
    assert {k["name"] for k in p["keep"] if k["task_relevant"]} == {"red_cup", "blue_bowl"}
    assert run("ground", plan, "--scene", SCENE, "-o", targets,
               "--image", tmp_path / "annotated.png") == 0
    t = json.loads(targets.read_text())
    assert {o["name"]: o["status"] for o in t["objects"]} == {
        "brown_box": "found", "orange_cup": "found", "tall_bottle": "found"}
    assert run("execute", plan, targets, "--backend", "sim", "-o", result) == 0
    r = json.loads(result.read_text())
    assert sorted(o["name"] for o in r["objects"] if o["status"] == "removed") == [
        "brown_box", "orange_cup", "tall_bottle"]
    # A stale pairing is refused before anything moves: targets for another plan.
    other = tmp_path / "other.json"
    assert run("reason", BUFFER, "--scene", SCENE, "--tolerance", "1", "-o", other) == 0
    assert run("execute", other, targets, "--backend", "dry-run",
               "-o", tmp_path / "r2.json") == 2
    assert "plan" in capsys.readouterr().err
