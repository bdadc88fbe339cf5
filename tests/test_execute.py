"""The execute stage: safety refusals, dry-run trajectories, sim pick-and-place from `ground`
targets, a failed pick that does not end the run, the human backend over piped stdin, and
result.json + the MCAP log read back with mcap."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

import stagecraft_cli.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

pytest.importorskip("mujoco")
pytest.importorskip("pinocchio")

from stagecraft_cli import __version__  # noqa: E402
from stagecraft_cli.cli import main  # noqa: E402

DISTRACTORS = ("orange_cup", "tall_bottle", "green_block")


def make_plan(snapshot_json: Path, remove, *, relevant=("red_cup", "blue_bowl")) -> dict:
    from stagecraft_cli.reason.plan import KeepObject, Plan, PlanInput, RemoveObject, Scene
    from stagecraft_cli.sim.catalog import CATALOG
    from stagecraft_cli.util.digest import file_digest

    scene = ["red_cup", "blue_bowl", *DISTRACTORS]
    return Plan(tool_version=__version__, mode="solver",
                inputs=[PlanInput(role="scene-snapshot", path=str(snapshot_json),
                                  digest=file_digest(snapshot_json))],
                scene=Scene(objects=scene, source="snapshot"),
                keep=[KeepObject(name=n, task_relevant=True) for n in relevant],
                remove=[RemoveObject(name=n, description=CATALOG[n].description)
                        for n in remove]).to_json()


def run_cli(args, capsys, stdin: str | None = None, monkeypatch=None) -> int:
    if stdin is not None:
        import io

        monkeypatch.setattr(sys, "stdin", io.StringIO(stdin))
    try:
        main(args)
    except SystemExit as e:
        return int(e.code or 0)
    return 0


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A snapshot of a seeded Three-like scene, a plan removing two distractors, its targets
    from `stagecraft ground --detector sim`."""
    from stagecraft_cli.record import record_snapshot

    d = tmp_path_factory.mktemp("exec")
    record_snapshot(d / "now.png", "red_cup", DISTRACTORS, 7, config="test")
    plan = make_plan(d / "now.snapshot.json", ["orange_cup", "tall_bottle"])
    (d / "plan.json").write_text(json.dumps(plan, indent=2))
    r = subprocess.run([sys.executable, "-m", "stagecraft_cli", "ground", str(d / "plan.json"),
                        "--scene", str(d / "now.png"), "-o", str(d / "targets.json")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return d


def _edit_targets(src: Path, dst: Path, name: str, **pos) -> Path:
    t = json.loads(src.read_text())
    for o in t["objects"]:
        if o["name"] == name:
            p = list(o["grasp"]["position"])
            for k, v in pos.items():
                p["xyz".index(k)] = v
            o["grasp"]["position"] = p
            o["position"] = p
    dst.write_text(json.dumps(t))
    return dst


def test_sim_removes_the_planned_objects_from_ground_targets(scene, tmp_path, capsys):
    out = tmp_path / "result.json"
    code = run_cli(["execute", str(scene / "plan.json"), str(scene / "targets.json"),
                    "-o", str(out), "--log-fps", "2"], capsys)
    assert code == 0, capsys.readouterr().err
    res = json.loads(out.read_text())
    assert res["schema"] == {"name": "stagecraft.result", "version": 1}
    assert res["inputs"]["plan"]["digest"].startswith("sha256:")
    assert res["inputs"]["scene"]["path"].endswith("now.snapshot.json")
    st = {o["name"]: o for o in res["objects"]}
    assert set(st) == {"orange_cup", "tall_bottle"}
    for o in st.values():
        assert o["status"] == "removed", o
        assert o["checks"]["grasp"]["ok"] and o["checks"]["removed"]["evidence"]["in_bin"]
        assert o["checks"]["removed"]["evidence"]["visible_in_workspace_px"] == 0
    # tall objects go first (they are what the arm would strike)
    assert [o["name"] for o in res["objects"]] == ["tall_bottle", "orange_cup"]
    # the MCAP log: joint states and camera frames, readable by mcap
    from mcap.reader import make_reader

    with open(res["log"], "rb") as f:
        reader = make_reader(f)
        topics = {c.topic for c in reader.get_summary().channels.values()}
        counts = reader.get_summary().statistics.channel_message_counts
    assert {"/joint_states", "/action", "/camera/front/image", "/camera/wrist/image"} <= topics
    assert sum(counts.values()) > 40


def test_dry_run_writes_trajectories_within_limits_and_moves_nothing(scene, tmp_path, capsys):
    import numpy as np

    from stagecraft_cli.execute.config import load_robot_config

    out = tmp_path / "result.json"
    code = run_cli(["execute", str(scene / "plan.json"), str(scene / "targets.json"),
                    "--backend", "dry-run", "-o", str(out)], capsys)
    assert code == 0
    res = json.loads(out.read_text())
    assert {o["status"] for o in res["objects"]} == {"planned"}
    traj = json.loads((tmp_path / "trajectory.json").read_text())
    assert traj["joint_names"][0] == "panda_joint1" and traj["dt_s"] == 0.02
    kin = load_robot_config().make_kinematics()
    labels = [s["label"] for s in traj["objects"][0]["segments"]]
    assert labels[:5] == ["open", "approach", "descend", "grasp", "lift"]
    assert "transfer" in labels and "release" in labels
    for obj in traj["objects"]:
        for s in obj["segments"]:
            q = np.array(s["q"])
            assert np.all(q >= kin.lower) and np.all(q <= kin.upper)
            assert np.abs(np.diff(q, axis=0)).max(initial=0) < 0.05  # smooth at 50 Hz
        grasp = next(s for s in obj["segments"] if s["label"] == "descend")
        p, _ = kin.fk(grasp["q"][-1])
        assert abs(p[2] - obj["grasp_z"]) < 2e-3
    assert traj["home"]["label"] == "home"


@pytest.mark.parametrize("edit,expect", [
    (dict(x=1.2), "outside the workspace"),
    (dict(z=-0.08), "below the table"),
])
def test_unsafe_targets_refuse_the_whole_run(scene, tmp_path, capsys, edit, expect):
    t = _edit_targets(scene / "targets.json", tmp_path / "targets.json", "orange_cup", **edit)
    out = tmp_path / "result.json"
    code = run_cli(["execute", str(scene / "plan.json"), str(t), "-o", str(out),
                    "--backend", "dry-run"], capsys)
    err = capsys.readouterr().err
    assert code == 2 and "refused" in err and expect in err and "orange_cup" in err
    assert not out.exists()
    # skipping that object lets the rest go on (exit 1: something was skipped)
    code = run_cli(["execute", str(scene / "plan.json"), str(t), "-o", str(out),
                    "--backend", "dry-run", "--skip-unsafe"], capsys)
    assert code == 1
    st = {o["name"]: o for o in json.loads(out.read_text())["objects"]}
    assert st["orange_cup"]["status"] == "skipped" and expect in st["orange_cup"]["reason"]
    assert st["tall_bottle"]["status"] == "planned"


def test_task_relevant_objects_and_targets_of_another_plan_are_refused(scene, tmp_path, capsys):
    # a plan that removes an object it also marks task-relevant
    bad = make_plan(scene / "now.snapshot.json", ["orange_cup", "tall_bottle"],
                    relevant=("red_cup", "blue_bowl", "tall_bottle"))
    (tmp_path / "plan.json").write_text(json.dumps(bad))
    t = json.loads((scene / "targets.json").read_text())
    from stagecraft_cli.util.digest import bytes_digest

    t["inputs"]["plan"]["digest"] = bytes_digest((tmp_path / "plan.json").read_bytes())
    (tmp_path / "targets.json").write_text(json.dumps(t))
    code = run_cli(["execute", str(tmp_path / "plan.json"), str(tmp_path / "targets.json"),
                    "--backend", "dry-run", "-o", str(tmp_path / "r.json")], capsys)
    err = capsys.readouterr().err
    assert code == 2 and "task-relevant" in err and "tall_bottle" in err
    # the original targets with another plan's bytes: refused before anything else
    code = run_cli(["execute", str(tmp_path / "plan.json"), str(scene / "targets.json"),
                    "--backend", "dry-run", "-o", str(tmp_path / "r.json")], capsys)
    err = capsys.readouterr().err
    assert code == 2 and "another plan" in err
    assert not (tmp_path / "r.json").exists()


def test_a_failed_pick_does_not_end_the_run(scene, tmp_path, capsys):
    # the orange cup's target on a free patch of table (a grounding error): the gripper
    # closes on nothing there
    import numpy as np

    snap = json.loads((scene / "now.snapshot.json").read_text())
    objs = np.array([o["pose"]["position"][:2] for o in snap["inventory"]["objects"]])
    grid = [(x, y) for x in np.linspace(0.35, 0.65, 7) for y in np.linspace(-0.25, 0.25, 11)]
    free = max(grid, key=lambda p: np.min(np.linalg.norm(objs - np.array(p), axis=1)))
    assert np.min(np.linalg.norm(objs - np.array(free), axis=1)) > 0.12
    _edit_targets(scene / "targets.json", tmp_path / "targets.json", "orange_cup",
                  x=float(free[0]), y=float(free[1]))
    out = tmp_path / "result.json"
    code = run_cli(["execute", str(scene / "plan.json"), str(tmp_path / "targets.json"),
                    "-o", str(out), "--log", ""], capsys)
    assert code == 1
    res = json.loads(out.read_text())
    st = {o["name"]: o for o in res["objects"]}
    assert st["orange_cup"]["status"] == "failed"
    assert st["orange_cup"]["phase"] in ("grasp", "descend", "approach")
    assert st["tall_bottle"]["status"] == "removed"
    assert res["summary"] == {"removed": 1, "failed": 1, "skipped": 0, "planned": 0}
    assert res["log"] is None


def test_human_backend_is_driven_by_piped_stdin(scene, tmp_path, capsys, monkeypatch):
    out = tmp_path / "result.json"
    code = run_cli(["execute", str(scene / "plan.json"), str(scene / "targets.json"),
                    "--backend", "human", "-o", str(out), "--log", ""], capsys,
                   stdin="maybe\ny\ns\n", monkeypatch=monkeypatch)
    err = capsys.readouterr().err
    assert code == 1
    assert "Remove [1/2] tall_bottle" in err and "robot base frame" in err
    assert "answer y, s or n" in err
    st = {o["name"]: o["status"] for o in json.loads(out.read_text())["objects"]}
    assert st == {"tall_bottle": "removed", "orange_cup": "skipped"}
    # input closed before the second answer: failed, and the run still ends cleanly
    code = run_cli(["execute", str(scene / "plan.json"), str(scene / "targets.json"),
                    "--backend", "human", "-o", str(out), "--log", "", "--force"], capsys,
                   stdin="y\n", monkeypatch=monkeypatch)
    assert code == 1
    objs = json.loads(out.read_text())["objects"]
    assert objs[1]["status"] == "failed" and "input closed" in objs[1]["reason"]


def test_objects_already_gone_and_scenes_that_do_not_match(scene, tmp_path):
    from stagecraft_cli.errors import BadInput
    from stagecraft_cli.execute.backends.sim import SimBackend
    from stagecraft_cli.execute.config import load_robot_config
    from stagecraft_cli.execute.run import ExecuteOptions, execute, load_inputs, make_backend
    from stagecraft_cli.record import record_snapshot

    inp = load_inputs(scene / "plan.json", scene / "targets.json")
    be, _ = make_backend("sim", scene=None, targets=inp.targets)
    assert isinstance(be, SimBackend)
    be.ws.teleport_to_bin("orange_cup")  # someone took it away already
    res = execute(inp, load_robot_config(), be, ExecuteOptions(log_path=None))
    st = {o.name: o for o in res.objects}
    assert st["orange_cup"].status == "skipped" and "already gone" in st["orange_cup"].reason
    assert st["tall_bottle"].status == "removed"
    # a different scene than the one the targets were grounded in
    record_snapshot(tmp_path / "other.png", "red_cup", DISTRACTORS, 8)
    with pytest.raises(BadInput, match="another scene"):
        make_backend("sim", scene=tmp_path / "other.png", targets=inp.targets)


def test_round_objects_keep_their_fingers_clear_of_scene_points_and_drops_go_low():
    """A round object beside something the targets do not name (a kept object, seen only in
    the depth): the fingers close across, not into it; the bin's lowest drop cell is used."""
    import math

    import numpy as np

    from stagecraft_cli.execute.config import load_robot_config
    from stagecraft_cli.execute.motion import GraspSpec, Planner

    pl = Planner(load_robot_config())
    at = (0.45, 0.02)
    rng = np.random.default_rng(0)
    # a kept cup, 7.6 cm away along +x, 10 cm tall
    ang = rng.uniform(0, 2 * math.pi, 400)
    rad = rng.uniform(0, 0.032, 400)
    pts = np.stack([at[0] + 0.076 + rad * np.cos(ang), at[1] + rad * np.sin(ang),
                    np.full(400, 0.095)], axis=1)
    g = GraspSpec("mug", (at[0], at[1], 0.10), None, 0.10, 0.04)
    gz = pl.grasp_heights(g)[0]
    plan = pl.removal(pl.home_q, g, obstacles=pts, drop_xy=(0.05, 0.5))
    assert pl.finger_obstacles(pts, at, plan.tcp_yaw, gz, 0.04) == 0
    closing = np.array([-math.sin(plan.tcp_yaw), math.cos(plan.tcp_yaw)])
    assert abs(closing[0]) < 0.5  # closing across x, not towards the cup
    # a flat target below the grasp height does not push the closing axis around
    low = pl.choose_yaw(None, 0.0, at, [(at[0], at[1] + 0.15, 0.012)], grasp_z=gz)
    assert low == 0.0
    # drops: the lowest cell (to 2 cm), ties in turn; unseen cells count as the rim height
    cells = pl.drop_cells
    assert pl.next_drop([0.25, 0.01, None, 0.02]) == cells[1]
    assert pl.next_drop([0.25, 0.01, None, 0.02]) == cells[3]
    assert pl.next_drop(None) == cells[0]
