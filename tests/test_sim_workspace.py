"""The simulated workspace: determinism, geometry of the cameras, primitives, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

import stagecraft_cli.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

pytest.importorskip("mujoco")
pytest.importorskip("pinocchio")

from stagecraft_cli.errors import BadInput  # noqa: E402
from stagecraft_cli.sim.camera import deproject, project  # noqa: E402
from stagecraft_cli.sim.catalog import CATALOG, TASKS  # noqa: E402
from stagecraft_cli.sim.rollout import run_episode  # noqa: E402
from stagecraft_cli.sim.workspace import Workspace  # noqa: E402


def test_catalog_has_ten_distractors_of_every_role():
    distractors = [o for o in CATALOG.values() if o.role != "task"]
    assert len(distractors) >= 10
    assert {o.role for o in distractors} == {"ignored", "confuser", "path", "grasp"}
    for t in TASKS.values():
        assert [len(t.presets[p]) for p in ("Zero", "One", "Two", "Three")] == [0, 1, 2, 3]


def test_same_seed_same_episode_bit_for_bit():
    kw = dict(fps=5, size=(64, 48), cameras=("front", "wrist"), max_time=12.0)
    a = run_episode("red_cup", ["orange_cup"], 4, "weak", **kw)
    b = run_episode("red_cup", ["orange_cup"], 4, "weak", **kw)
    ra, rb = a.recording, b.recording
    assert a.success == b.success and ra.length == rb.length
    for cam in ("front", "wrist"):
        assert all(np.array_equal(x, y) for x, y in zip(ra.images[cam], rb.images[cam],
                                                         strict=True))
        assert all(np.array_equal(x, y) for x, y in zip(ra.depth[cam], rb.depth[cam],
                                                         strict=True))
    assert np.array_equal(ra.state, rb.state) and np.array_equal(ra.action, rb.action)
    assert a.info["final_poses"] == b.info["final_poses"]
    c = run_episode("red_cup", ["orange_cup"], 5, "weak", record=False, max_time=0.1)
    assert c.info["final_poses"] != a.info["final_poses"]


def test_placement_is_seeded_within_reach_and_collision_free():
    for seed in range(5):
        ws = Workspace.from_preset("red_cup", "Three", seed)
        again = Workspace.from_preset("red_cup", "Three", seed)
        assert ws.placements == again.placements
        inv = ws.inventory()
        assert inv.source == "sim" and inv.names == set(ws.object_names)
        for o in inv.objects:
            x, y, z = o.pose.position
            assert math.hypot(x, y) <= 0.70 and abs(z) < 0.01 and o.pose.frame == "base"
        # nothing touches anything after settling
        for a in ws.object_names:
            for b in ws.object_names:
                if a < b:
                    pa, pb = ws.placements[a], ws.placements[b]
                    assert math.hypot(pa[0] - pb[0], pa[1] - pb[1]) > 0.03
        ws.close()
        again.close()


def test_depth_deprojects_onto_the_true_object_surface():
    """Mask points of a cylinder deprojected with the calibration lie on its true surface."""
    with Workspace("red_cup", ["tall_bottle", "purple_can"], seed=2) as ws:
        f = ws.render("front", 320, 240, segmentation=True)
        assert f.depth.dtype == np.float32 and f.rgb.shape == (240, 320, 3)
        ids = {v: k for k, v in ws.segmentation_names.items()}
        for name in ("tall_bottle", "purple_can"):
            spec = ws.specs[name]
            r, h = spec.size[0], 2 * spec.size[1]
            pts = deproject(f.depth, f.calibration, f.segmentation == ids[name])
            assert len(pts) > 50
            c = np.array(ws.object_pose(name).position)
            radial = np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1])
            assert np.all(radial < r + 0.002), radial.max()
            assert np.all((pts[:, 2] > c[2] - 0.002) & (pts[:, 2] < c[2] + h + 0.002))
            # the true axis projects inside the object's mask
            u, v = project(np.array([[c[0], c[1], c[2] + h / 2]]), f.calibration)[0]
            assert f.segmentation[int(round(v)), int(round(u))] == ids[name]


def test_calibration_convention_is_opencv_optical():
    with Workspace("red_cup", [], seed=0) as ws:
        cal = ws.render("front", 128, 96).calibration
        T = cal.transform()
        assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
        assert T[2, 2] < 0  # optical z (forward) points down towards the table
        assert T[2, 1] < 0  # optical y (image down) has a downward component
        assert cal.fy == pytest.approx(0.5 * 96 / math.tan(math.radians(50) / 2))


def test_weld_grasp_lift_and_bin():
    from stagecraft_cli.sim.kinematics import PandaIK, top_down

    with Workspace("red_cup", [], seed=1) as ws:
        ik = PandaIK()
        cup = np.array(ws.object_pose("red_cup").position)

        def go(p, n=60):
            q = ws.q
            p0, _ = ik.fk(q)
            for k in range(1, n + 1):
                q, _ = ik.solve(p0 + (p - p0) * k / n, top_down(0.0), q)
                ws.set_arm_targets(q)
                ws.step()
            ws.step(15)

        go(cup + [0, 0, 0.25])
        go(cup + [0, 0, 0.06])
        assert ws.grasp("red_cup") == "red_cup" and ws.attached == "red_cup"
        go(cup + [0, 0, 0.30])
        assert ws.object_pose("red_cup").position[2] > 0.2
        ws.open_gripper()
        ws.step(40)
        assert ws.attached is None and ws.object_pose("red_cup").position[2] < 0.02
        assert not ws.in_bin("red_cup")
        assert ws.teleport_to_bin("red_cup") and ws.in_bin("red_cup")
        assert not ws.success()


@pytest.mark.parametrize("args, msg", [
    (("red_cup", ["flying_saucer"]), "unknown object"),
    (("no_such_task", []), "unknown task"),
    (("red_cup", ["red_cup"]), "listed twice"),
    (("red_cup", [n for n in CATALOG if CATALOG[n].role != "task"] * 1), "cannot place"),
])
def test_bad_scenes_raise_badinput(args, msg):
    with pytest.raises(BadInput, match=msg):
        Workspace(*args, seed=0)


def test_unknown_preset():
    with pytest.raises(BadInput, match="unknown preset"):
        Workspace.from_preset("red_cup", "Seven", 0)
