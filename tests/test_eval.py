"""A small `stagecraft eval` run end to end (slow): buffer, conditions, oracle, report files."""

from __future__ import annotations

import json

import pytest

import stagecraft_cli.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

pytest.importorskip("mujoco")
pytest.importorskip("pinocchio")

from stagecraft_cli.cli import main  # noqa: E402


@pytest.mark.slow
def test_a_small_eval_writes_a_consistent_report(tmp_path):
    out = tmp_path / "ev"
    with pytest.raises(SystemExit) as e:
        main(["eval", str(out), "--policy", "weak", "-m", "1", "-n", "1",
              "--tolerance", "1"])
    assert e.value.code in (0, None)
    rep = json.loads((out / "report.json").read_text())
    st = rep["studies"][0]
    assert st["policy"] == "weak" and st["buffer"]["Zero"]["1"]["episodes"] == 1
    conds = st["conditions"]
    assert {"none", "stagecraft", "all"} <= set(conds)
    assert conds["none"]["mean_removals"] == 0
    assert conds["all"]["mean_removals"] == 3
    scene = st["scenes"][0]
    # StageCraft never removes a task object, and its removals are distractors of the scene
    sc = scene["conditions"]["stagecraft"]
    assert set(sc["remove"]) <= set(scene["distractors"]) and not sc["task_relevant_removed"]
    # the oracle tried all 8 subsets; its minimal sets really succeed
    o = scene["oracle"]
    assert len(o["outcomes"]) == 8
    for s in o["minimal_sets"]:
        assert o["outcomes"][",".join(sorted(s)) or "-"] is True
    # tolerance 1: every observed set counts as best, so only what the buffer never showed
    # (the Three preset's brown box) is removed, whatever the outcomes were
    tol = scene["conditions"]["stagecraft tol=1"]
    assert tol["remove"] == ["brown_box"] and "stagecraft tol=1" in conds
    assert (out / "report.png").stat().st_size > 1000
    assert (out / "scenes" / "weak-000" / "stagecraft" / "result.json").is_file()
