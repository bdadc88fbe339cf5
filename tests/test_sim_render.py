"""The one-pass camera renderer gives what ``mujoco.Renderer`` gives (RGB, depth, segmentation)."""

from __future__ import annotations

import numpy as np
import pytest

import stagecraft_cli.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

mujoco = pytest.importorskip("mujoco")
pytest.importorskip("pinocchio")

from stagecraft_cli.sim.scene import HOME_Q  # noqa: E402
from stagecraft_cli.sim.workspace import Workspace  # noqa: E402


def _reference(ws, renderers, camera, width, height):
    """The simulator's previous path: ``mujoco.Renderer``, one pass per image kind."""
    r = renderers.get((width, height))
    if r is None:
        r = renderers[(width, height)] = mujoco.Renderer(ws.model, height=height, width=width)
        for f in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                  mujoco.mjtRndFlag.mjRND_SKYBOX):
            r.scene.flags[f] = 0
    r.update_scene(ws.data, camera=camera)
    rgb = r.render().copy()
    r.enable_segmentation_rendering()
    raw = r.render()
    r.disable_segmentation_rendering()
    hit = (raw[:, :, 0] >= 0) & (raw[:, :, 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
    seg = np.zeros((height, width), dtype=np.uint16)
    seg[hit] = ws._geom_seg[raw[:, :, 0][hit]]
    r.enable_depth_rendering()
    dep = r.render().astype(np.float32)
    r.disable_depth_rendering()
    dep[dep >= 0.999 * float(ws.model.vis.map.zfar * ws.model.stat.extent)] = 0.0
    return rgb, dep, seg


def test_one_pass_matches_mujoco_renderer():
    # two workspaces in turn: the second reuses the first one's GL context
    for task, preset, seed in (("red_cup", "Three", 1), ("block_in_bowl", "Two", 2)):
        renderers: dict = {}
        with Workspace.from_preset(task, preset, seed=seed) as ws:
            ws.set_arm_targets(np.asarray(HOME_Q) + 0.2)
            ws.step(15)
            for cam in ws.cameras:
                for w, h in ((128, 96), (320, 240)):
                    rgb, dep, seg = _reference(ws, renderers, cam, w, h)
                    plain = ws.render(cam, w, h)  # RGB + depth: one pass
                    full = ws.render(cam, w, h, segmentation=True)
                    for f in (plain, full):
                        assert np.array_equal(f.rgb, rgb), (cam, w, h)
                        assert f.depth.dtype == np.float32
                        assert np.abs(f.depth.astype(np.float64) - dep).max() <= 1e-5
                        assert ((f.depth > 0) == (dep > 0)).all()
                    assert np.array_equal(full.segmentation, seg), (cam, w, h)
                    assert ws.render(cam, w, h, depth=False).depth is None
        for r in renderers.values():
            r.close()
