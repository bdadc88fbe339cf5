"""`stagecraft ground` end to end on simulator snapshots: outputs, statuses, exit codes and
bad input."""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from stagecraft_cli.cli import main  # noqa: E402
from stagecraft_cli.ground.targets import Targets  # noqa: E402
from stagecraft_cli.util.digest import file_digest  # noqa: E402

OBJECTS = ("orange_cup", "tall_bottle", "brown_box")


def write_plan(path: Path, scene_png: Path | None, removes: list[tuple[str, str]],
               digest: str | None = None) -> Path:
    """A plan in the reason stage's own model (stagecraft.plan v1)."""
    from stagecraft_cli.reason.plan import Plan, PlanInput, RemoveObject, Scene

    inputs = []
    if scene_png is not None:
        inputs.append(PlanInput(role="scene-image", path=str(scene_png),
                                digest=digest or file_digest(scene_png)))
    plan = Plan(tool_version="0.1.0", mode="solver", inputs=inputs,
                scene=Scene(objects=[n for n, _ in removes], source="snapshot"), keep=[],
                remove=[RemoveObject(name=n, description=d) for n, d in removes])
    path.write_text(json.dumps(plan.to_json()))
    return path


@pytest.fixture(scope="module")
def sim_scene(tmp_path_factory):
    """One 320x240 snapshot of the red-cup task with three distractors, and the true poses."""
    from stagecraft_cli.sim.workspace import Workspace

    d = tmp_path_factory.mktemp("scene")
    with Workspace("red_cup", OBJECTS, seed=3) as ws:
        ws.snapshot(d / "now.png", width=320, height=240)
        truth = {n: ws.object_pose(n).position for n in ws.object_names}
        descr = {n: ws.specs[n].description for n in ws.object_names}
    return d, truth, descr


@pytest.fixture
def scene(sim_scene, tmp_path):
    """A private copy of the snapshot (tests may damage it)."""
    src, truth, descr = sim_scene
    for f in src.iterdir():
        shutil.copy(f, tmp_path / f.name)
    return tmp_path, truth, descr


def run(args: list[str], capsys) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as e:
        main(args)
    out = capsys.readouterr()
    code = e.value.code if isinstance(e.value.code, int) else (0 if e.value.code is None else 2)
    return code, out.out, out.err


def ground_args(d: Path, plan: Path, *extra: str) -> list[str]:
    return ["ground", str(plan), "--scene", str(d / "now.png"), "-o", str(d / "targets.json"),
            *extra]


def test_all_found_writes_targets_and_image_exit_0(scene, capsys):
    d, truth, descr = scene
    plan = write_plan(d / "plan.json", d / "now.png", [(n, descr[n]) for n in OBJECTS])
    code, _, err = run(ground_args(d, plan, "--image", str(d / "annotated.png")), capsys)
    assert code == 0, err
    raw = json.loads((d / "targets.json").read_text())
    assert raw["schema"] == {"name": "stagecraft.targets", "version": 1}
    tg = Targets.model_validate(raw)
    assert tg.inputs.plan.digest == file_digest(plan)
    assert tg.inputs.scene_check == "plan's scene digest matches"
    assert [t.name for t in tg.objects] == list(OBJECTS)
    for t in tg.objects:
        assert t.status == "found" and t.detector == "sim" and t.score == 1.0
        assert t.mask_area_px > 50 and t.inlier_px > 20
        assert math.dist(t.position[:2], truth[t.name][:2]) < 0.012, t.name
        assert t.grasp.position == t.position and t.grasp.approach == (0.0, 0.0, -1.0)
        x1, y1, x2, y2 = t.box_xyxy
        assert x1 <= t.pixel[0] + 0.5 <= x2 and y1 <= t.pixel[1] + 0.5 <= y2
    bottle = next(t for t in tg.objects if t.name == "tall_bottle")
    assert bottle.position[2] == pytest.approx(0.28, abs=0.01)  # the top of a 28 cm bottle
    import cv2

    img = cv2.imread(str(d / "annotated.png"))
    assert img.shape == (240, 320, 3)
    assert not np.array_equal(img, cv2.imread(str(d / "now.png")))


def test_unknown_name_is_not_found_exit_1_and_nothing_dropped(scene, capsys):
    d, _, descr = scene
    plan = write_plan(d / "plan.json", d / "now.png",
                      [("orange_cup", descr["orange_cup"]), ("unicorn", "a pink unicorn")])
    code, _, err = run(ground_args(d, plan), capsys)
    assert code == 1
    tg = Targets.model_validate_json((d / "targets.json").read_text())
    status = {t.name: t.status.value for t in tg.objects}
    assert status == {"orange_cup": "found", "unicorn": "not_found"}
    unicorn = tg.objects[1]
    assert unicorn.position is None and unicorn.reason
    assert tg.summary.not_found == 1 and "unicorn: not_found" in err


def test_plan_for_another_scene_is_bad_input_unless_overridden(scene, capsys):
    d, _, descr = scene
    plan = write_plan(d / "plan.json", d / "now.png", [("orange_cup", descr["orange_cup"])],
                      digest="sha256:" + "0" * 64)
    code, _, err = run(ground_args(d, plan), capsys)
    assert code == 2 and "another scene" in err and "--allow-other-scene" in err
    assert not (d / "targets.json").exists()
    code, _, err = run(ground_args(d, plan, "--allow-other-scene"), capsys)
    assert code == 0
    tg = Targets.model_validate_json((d / "targets.json").read_text())
    assert tg.inputs.scene_check.startswith("MISMATCH")


def test_stdout_and_refusing_to_overwrite(scene, capsys):
    d, _, descr = scene
    plan = write_plan(d / "plan.json", d / "now.png", [("brown_box", descr["brown_box"])])
    code, out, _ = run(["ground", str(plan), "--scene", str(d / "now.snapshot.json"), "-o", "-"],
                       capsys)
    assert code == 0
    assert Targets.model_validate_json(out).objects[0].status == "found"
    (d / "targets.json").write_text("keep me")
    code, _, err = run(ground_args(d, plan), capsys)
    assert code == 2 and "--force" in err
    assert (d / "targets.json").read_text() == "keep me"
    code, _, _ = run(ground_args(d, plan, "--force"), capsys)
    assert code == 0


def test_missing_depth_and_wrong_sized_depth_are_bad_input(scene, capsys):
    import cv2

    d, _, descr = scene
    plan = write_plan(d / "plan.json", d / "now.png", [("brown_box", descr["brown_box"])])
    depth = d / "now.front.depth.png"
    small = cv2.resize(cv2.imread(str(depth), cv2.IMREAD_UNCHANGED), (160, 120),
                       interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(depth), small)
    code, _, err = run(ground_args(d, plan), capsys)
    assert code == 2 and "160x120" in err and "320x240" in err
    depth.unlink()
    code, _, err = run(ground_args(d, plan), capsys)
    assert code == 2 and "depth" in err
    assert len(err.strip().splitlines()) == 1


def test_depth_invalid_inside_a_mask_is_a_per_object_status(scene, capsys):
    import cv2

    d, _, descr = scene
    snap = json.loads((d / "now.snapshot.json").read_text())
    box_id = int(next(k for k, v in snap["segmentation"].items() if v == "brown_box"))
    seg = cv2.imread(str(d / "now.front.seg.png"), cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(str(d / "now.front.depth.png"), cv2.IMREAD_UNCHANGED)
    depth[seg == box_id] = 0
    cv2.imwrite(str(d / "now.front.depth.png"), depth)
    plan = write_plan(d / "plan.json", d / "now.png",
                      [("brown_box", descr["brown_box"]), ("tall_bottle", descr["tall_bottle"])])
    code, _, _ = run(ground_args(d, plan), capsys)
    assert code == 1
    tg = Targets.model_validate_json((d / "targets.json").read_text())
    box, bottle = tg.objects
    assert box.status == "no_depth" and box.valid_depth_px == 0 and box.position is None
    assert box.mask_area_px > 0 and "valid depth" in box.reason
    assert bottle.status == "found"


def test_calibration_file_forms_and_missing_transform(scene, capsys):
    d, truth, descr = scene
    snap = json.loads((d / "now.snapshot.json").read_text())
    cal = snap["cameras"]["front"]["calibration"]
    plan = write_plan(d / "plan.json", d / "now.png", [("tall_bottle", descr["tall_bottle"])])
    # ROS CameraInfo-like, pose as translation + quaternion
    from stagecraft_cli.ground.calibration import matrix_quaternion

    T = np.array(cal["base_T_camera"])
    ros = {"width": cal["width"], "height": cal["height"],
           "k": [cal["fx"], 0, cal["cx"], 0, cal["fy"], cal["cy"], 0, 0, 1],
           "d": [0, 0, 0, 0, 0], "distortion_model": "plumb_bob", "depth_scale": 0.001,
           "base_T_camera": {"translation": T[:3, 3].tolist(),
                             "quaternion": matrix_quaternion(T[:3, :3])}}
    (d / "ros.json").write_text(json.dumps(ros))
    code, _, err = run(ground_args(d, plan, "--camera", str(d / "ros.json")), capsys)
    assert code == 0, err
    tg = Targets.model_validate_json((d / "targets.json").read_text())
    assert tg.inputs.camera.path.endswith("ros.json")
    assert math.dist(tg.objects[0].position[:2], truth["tall_bottle"][:2]) < 0.012
    # no camera-to-base transform: bad input, one line
    del cal["base_T_camera"]
    (d / "nopose.json").write_text(json.dumps(cal))
    code, _, err = run(ground_args(d, plan, "--camera", str(d / "nopose.json"), "--force"),
                       capsys)
    assert code == 2 and "base_T_camera" in err


def test_scene_without_snapshot_needs_depth_and_calibration(scene, capsys):
    d, _, descr = scene
    lone = d / "lone.png"
    shutil.copy(d / "now.png", lone)
    plan = write_plan(d / "plan.json", lone, [("tall_bottle", descr["tall_bottle"])])
    args = ["ground", str(plan), "--scene", str(lone), "-o", str(d / "t.json")]
    code, _, err = run(args, capsys)
    assert code == 2 and "depth" in err
    code, _, err = run(args + ["--depth", str(d / "now.front.depth.png")], capsys)
    assert code == 2 and "calibration" in err
    # and the sim detector needs a segmentation, which a lone image has not
    snap = json.loads((d / "now.snapshot.json").read_text())
    (d / "cal.json").write_text(json.dumps(snap["cameras"]["front"]["calibration"]))
    code, _, err = run(args + ["--depth", str(d / "now.front.depth.png"),
                               "--camera", str(d / "cal.json")], capsys)
    assert code == 2 and "segmentation" in err


def test_reference_format_plan_is_read_without_a_scene_check(scene, capsys):
    d, _, _ = scene
    plan = d / "reference.json"
    plan.write_text(json.dumps({"policy_execution_analysis": {
        "object_list": "orange_cup, tall_bottle", "deduced_actions": "@remove(orange_cup)",
        "rationale": "it is unseen"}}))
    code, _, err = run(ground_args(d, plan), capsys)
    assert code == 0
    tg = Targets.model_validate_json((d / "targets.json").read_text())
    assert [t.name for t in tg.objects] == ["orange_cup"]
    assert tg.inputs.scene_check.startswith("not checked") and "not checked" in err


def test_bad_options_are_bad_input(scene, capsys):
    d, _, descr = scene
    plan = write_plan(d / "plan.json", d / "now.png", [("brown_box", descr["brown_box"])])
    for extra, needle in ((["--detector", "yolo"], "unknown detector"),
                          (["--min-score", "1.5"], "--min-score"),
                          (["--detector", "vlm"], "--model"),
                          (["--view", "ceiling"], "ceiling")):
        code, _, err = run(ground_args(d, plan, *extra), capsys)
        assert code == 2 and needle in err, (extra, err)
    code, _, err = run(["ground", str(d / "nope.json"), "--scene", str(d / "now.png")], capsys)
    assert code == 2 and "plan not found" in err
