"""The Python API (stagecraft_cli.api) against the CLI it wraps.

- The wrapper around the weak scripted policy reproduces `stagecraft eval` scene by scene for the
  same seeds: the same removals planned, the same objects removed, the same outcome. The buffer
  is recorded with `stagecraft record` at the seeds eval uses for its own buffer.
- A staged rollout joins the buffer (opt-in): in memory, and in an MCAP folder with its label,
  and the next plan counts it.
- The API's errors are the CLI's: the same message, the same exit code.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import stagecraft_cli.sim  # noqa: F401  (picks MuJoCo's GL backend before mujoco loads)
from stagecraft_cli import api
from stagecraft_cli.cli import main
from stagecraft_cli.errors import StageCraftError

pytest.importorskip("mujoco")
pytest.importorskip("pinocchio")

TASK = "red_cup"
SCENES = 2
EVAL_SEED = 100_000


def _cli(*args: str) -> None:
    try:
        main(list(args))
    except SystemExit as e:
        assert e.code in (0, None), f"stagecraft {' '.join(args)} exited {e.code}"


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> dict:
    """`stagecraft eval` (weak, M=1, N=2) and the same buffer recorded with `stagecraft record`."""
    tmp = tmp_path_factory.mktemp("api")
    _cli("eval", str(tmp / "eval"), "--task", TASK, "--policy", "weak", "--episodes", "1",
         "--scenes", str(SCENES), "--no-oracle", "--eval-seed", str(EVAL_SEED))
    report = json.loads((tmp / "eval" / "report.json").read_text())
    # eval's buffer: preset k of (Zero, One, Two), episode j at seed buffer_seed + 1000 k + j
    cfg = tmp / "buffer.json"
    cfg.write_text(json.dumps({"configurations": [
        {"preset": p, "seed": 1000 * k} for k, p in enumerate(("Zero", "One", "Two"))]}))
    _cli("record", str(tmp / "buffer"), "--task", TASK, "--policy", "weak", "--config", str(cfg),
         "--episodes", "1", "--no-depth", "--cameras", "front")
    return {"tmp": tmp, "report": report, "buffer": tmp / "buffer"}


def test_wrapper_reproduces_eval(study):
    from stagecraft_cli.evaluate.study import run_policy
    from stagecraft_cli.execute.backends.sim import SimBackend
    from stagecraft_cli.sim.catalog import get_task, resolve_preset
    from stagecraft_cli.sim.workspace import Workspace

    st = study["report"]["studies"][0]
    rates = {p: r["1"]["successes"] for p, r in st["buffer"].items()}
    buffer = api.load_buffer(study["buffer"])
    got_rates = {e.metadata["config"]: int(e.recorded_outcome == "success")
                 for e in buffer.episodes}
    assert got_rates == rates, "the recorded buffer is not eval's buffer"

    sc = api.StageCraft(buffer, api.StageConfig(skip_unsafe=True),
                        workdir=study["tmp"] / "runs")
    assert any(row["conditions"]["stagecraft"]["remove"] for row in st["scenes"]), \
        "eval removed nothing in any scene: the comparison would be empty"
    task = get_task(TASK)
    distractors = list(resolve_preset(task, "Three"))
    for i, row in enumerate(st["scenes"]):
        assert row["seed"] == EVAL_SEED + i
        want = row["conditions"]["stagecraft"]
        with Workspace(task, distractors, row["seed"]) as ws:
            run = sc.prepare_and_run(lambda p, ws=ws: ws.snapshot(p, width=640, height=480),
                                     run_policy, ws, "weak", backend=SimBackend(ws))
        assert [r.name for r in run.plan.remove] == want["remove"], f"scene {i}"
        assert run.removed == want["removed"], f"scene {i}"
        assert run.success == want["success"], f"scene {i}"
        assert run.result is run.success  # the rollout's own return value, handed back
        # the files the CLI would have written, tied by their digests
        targets = json.loads((run.workdir / "targets.json").read_text())
        assert targets["inputs"]["plan"]["path"] == str(run.workdir / "plan.json")
        assert (run.workdir / "result.json").is_file()


def test_staged_run_grows_the_buffer(study, tmp_path):
    from stagecraft_cli.execute.backends.sim import SimBackend
    from stagecraft_cli.sim.workspace import Workspace

    grow = tmp_path / "grown"
    buffer = api.load_buffer(study["buffer"], grow_into=grow)
    n0 = len(buffer)
    sc = api.StageCraft(buffer, api.StageConfig(skip_unsafe=True), workdir=tmp_path / "runs",
                        grow=True)
    with Workspace(TASK, ["orange_cup", "purple_can"], 7) as ws:

        @sc.staged(lambda p: ws.snapshot(p, width=320, height=240), backend=SimBackend(ws))
        def rollout() -> dict:
            return {"success": True, "steps": 3}  # a stand-in: the buffer is under test

        run = rollout()
    assert run.result == {"success": True, "steps": 3}
    assert run.success is True
    assert len(buffer) == n0 + 1
    ep = run.episode
    assert ep is not None and ep.outcome == "success"
    left = set(run.plan.scene.objects) - set(run.removed)
    assert ep.inventory is not None and ep.inventory.names == left
    assert ep.first_frame("front").shape == (240, 320, 3)
    # it is on disk, labelled, and a fresh load finds it beside the recorded episodes
    again = api.load_buffer(study["buffer"], grow_into=grow)
    assert len(again) == n0 + 1
    back = next(e for e in again.episodes if e.id == ep.id)
    assert back.label is not None and back.label.outcome == "success"
    assert back.inventory is not None and back.inventory.names == left
    # and the next plan counts it in its object-set table
    plan = api.reason(again, sorted(left))
    assert any(ep.id in row.episode_ids for row in plan.set_table)
    assert any(i.path == str(grow) for i in plan.inputs)


def test_stages_one_by_one_match_the_cli(study, tmp_path):
    """reason -> ground -> execute (dry-run) through the API and through the CLI on one scene:
    the same plan decisions, the same targets, the same per-object outcome."""
    scene = tmp_path / "now.png"
    _cli("record", str(scene), "--task", TASK, "--preset", "Three", "--seed", "5", "--snapshot",
         "--size", "320x240")
    cli_dir = tmp_path / "cli"
    cli_dir.mkdir()
    _cli("reason", str(study["buffer"]), "--scene", str(scene), "-o", str(cli_dir / "plan.json"))
    subprocess.run([sys.executable, "-m", "stagecraft_cli", "ground", str(cli_dir / "plan.json"),
                    "--scene", str(scene), "-o", str(cli_dir / "targets.json")], check=False)
    subprocess.run([sys.executable, "-m", "stagecraft_cli", "execute", str(cli_dir / "plan.json"),
                    str(cli_dir / "targets.json"), "--backend", "dry-run", "--skip-unsafe",
                    "-o", str(cli_dir / "result.json"), "--log", ""], check=False)
    cfg = api.StageConfig(skip_unsafe=True, backend="dry-run")
    plan = api.reason(study["buffer"], scene, cfg)
    targets = api.ground(plan, scene, cfg, workdir=tmp_path / "api")
    result = api.execute(plan, targets, cfg, workdir=tmp_path / "api")
    cli_plan = json.loads((cli_dir / "plan.json").read_text())
    cli_targets = json.loads((cli_dir / "targets.json").read_text())
    cli_result = json.loads((cli_dir / "result.json").read_text())
    assert [r.name for r in plan.remove] == [r["name"] for r in cli_plan["remove"]]
    assert plan.remove, "the scene should need some removal, or this compares nothing"
    assert [k.name for k in plan.keep] == [k["name"] for k in cli_plan["keep"]]
    assert [(t.name, t.status.value, t.position) for t in targets.objects] == \
        [(t["name"], t["status"], tuple(t["position"]) if t["position"] else None)
         for t in cli_targets["objects"]]
    assert [(o.name, o.status.value) for o in result.objects] == \
        [(o["name"], o["status"]) for o in cli_result["objects"]]


def test_errors_are_the_cli_errors(study, tmp_path):
    missing = tmp_path / "missing.png"
    with pytest.raises(StageCraftError) as e:
        api.reason(study["buffer"], missing)
    proc = subprocess.run([sys.executable, "-m", "stagecraft_cli", "reason",
                           str(study["buffer"]), "--scene", str(missing)],
                          capture_output=True, text=True)
    assert proc.returncode == e.value.exit_code == 2
    assert f"error: {e.value.message}" in " ".join(proc.stderr.split())
    with pytest.raises(api.BadInput, match="--mode 'bogus'"):
        api.reason(study["buffer"], ["red_cup", "blue_bowl"], api.StageConfig(mode="bogus"))
    with pytest.raises(api.BadInput, match="no readable episodes|no such file"):
        api.load_buffer(tmp_path / "nothing-here")
