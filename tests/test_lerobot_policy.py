"""LeRobot policies in the simulator (`stagecraft record --policy lerobot:PATH`).

The slow test runs the real lerobot 0.4.4 (in .venv-lerobot) on a small ACT checkpoint with
RANDOM weights, built offline from a config and saved with save_pretrained. It proves the
plumbing, not the policy's skill (a random policy cannot do the task): the policy's features
are mapped (two cameras resized from 256x192 to 64x48, the 8-value state), the action lerobot
itself computes for the first observation is the action the simulator received and recorded,
and the arm follows the policy's targets. The fast tests cover the wire format, the spec, the
resize and a lerobot environment that cannot load the policy.
"""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from lerobot_compat.env import missing_reason, run_script

from stagecraft_cli.errors import BadInput
from stagecraft_cli.sim import lerobot_policy as lp

HOME = np.array([0.0, -0.6, 0.0, -2.3, 0.0, 1.7, np.pi / 4, 0.08], np.float32)


def test_wire_format_round_trip():
    buf = io.BytesIO()
    arrays = {"a": np.arange(12, dtype=np.float32).reshape(3, 4),
              "img": np.full((2, 3, 3), 7, np.uint8), "s": np.float64(2.5).reshape(())}
    lp.send(buf, {"op": "act", "task": "pick"}, arrays)
    lp.send(buf, {"op": "close"})
    buf.seek(0)
    head, got = lp.receive(buf)
    assert head == {"op": "act", "task": "pick"}
    for k, v in arrays.items():
        assert got[k].dtype == v.dtype and got[k].shape == v.shape
        np.testing.assert_array_equal(got[k], v)
    assert lp.receive(buf)[0] == {"op": "close"}
    with pytest.raises(EOFError):
        lp.receive(buf)


def test_spec_and_checkpoint_checks(tmp_path):
    assert lp.parse_spec("lerobot:out/act") == (Path("out/act"), {})
    assert lp.parse_spec("lerobot:/x/y::top=front, side=wrist") == (
        Path("/x/y"), {"top": "front", "side": "wrist"})
    with pytest.raises(BadInput, match="POLICY_CAMERA=SIM_CAMERA"):
        lp.parse_spec("lerobot:/x::top")
    with pytest.raises(BadInput, match="needs the checkpoint folder"):
        lp.parse_spec("lerobot:")
    (tmp_path / "config.json").write_text("{}")
    with pytest.raises(BadInput, match="no model.safetensors"):
        lp.check_spec(f"lerobot:{tmp_path}")
    with pytest.raises(BadInput, match="no LeRobot checkpoint folder"):
        lp.check_spec(f"lerobot:{tmp_path / 'nope'}")


def test_crop_resize_keeps_the_aspect_ratio():
    img = np.zeros((192, 256, 3), np.uint8)
    img[:, :32] = 255  # a band on the left, cropped away when the policy wants a square
    sq = lp._crop_resize(img, 96, 96)
    assert sq.shape == (96, 96, 3) and sq.max() == 0
    q = lp._crop_resize(img, 48, 64)  # same aspect: no crop, 4x4 area averages
    assert q.shape == (48, 64, 3) and (q[:, :8] == 255).all() and (q[:, 8:] == 0).all()


def test_an_environment_without_lerobot_fails_clearly(tmp_path, monkeypatch):
    """This venv has no torch: the policy process reports it, the client raises BadInput."""
    (tmp_path / "config.json").write_text("{}")
    (tmp_path / "model.safetensors").write_bytes(b"")
    monkeypatch.setenv(lp.PYTHON_ENV, sys.executable)
    with pytest.raises(BadInput, match="lerobot could not load it: ModuleNotFoundError"):
        lp.LeRobotPolicy(tmp_path)


@pytest.mark.lerobot
@pytest.mark.slow
@pytest.mark.skipif(missing_reason() is not None, reason=str(missing_reason()))
def test_record_with_a_random_act_policy(tmp_path):
    pytest.importorskip("mujoco")
    import pyarrow.parquet as pq

    from stagecraft_cli.cli import main
    from stagecraft_cli.episodes import open_episodes
    from stagecraft_cli.sim.catalog import get_task, resolve_preset
    from stagecraft_cli.sim.workspace import Workspace

    seed, preset = 3, "One"
    task = get_task("red_cup")
    # the first observation the policy will get, rendered here independently
    with Workspace(task, resolve_preset(task, preset), seed) as ws:
        obs = {c: ws.render(c, 256, 192, depth=False).rgb for c in ("front", "wrist")}
        np.savez(tmp_path / "obs.npz", state=ws.observe(cameras=()).state, **obs)
    ckpt = tmp_path / "act"
    run_script("lr_make_act.py", ckpt, tmp_path / "obs.npz", tmp_path / "expected.npz",
               hf_home=tmp_path / "hf", timeout=240)
    expected = np.load(tmp_path / "expected.npz")["action"]

    out = tmp_path / "rec"
    with pytest.raises(SystemExit) as e:
        main(["record", str(out), "--policy", f"lerobot:{ckpt}", "--preset", preset,
              "--seed", str(seed), "-n", "1", "--fps", "5", "--no-depth"])
    assert e.value.code in (0, None)
    ep = open_episodes(out).episodes()[0]
    assert ep.length == 80  # 16 s at 5 Hz: one policy call per recorded frame
    meta = ep.metadata["lerobot"]
    assert meta["calls"] == ep.length
    assert meta["camera_map"] == {"observation.images.front": "front",
                                  "observation.images.wrist": "wrist"}
    assert meta["seen"] == {"observation.images.front": [1, 3, 48, 64],
                            "observation.images.wrist": [1, 3, 48, 64],
                            "observation.state": [1, 8]}
    t = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    action = np.array(t.column("action").to_pylist(), np.float32)
    state = np.array(t.column("observation.state").to_pylist(), np.float32)
    # frame 0's action is what lerobot computes from the first observation on its own
    assert np.abs(expected - HOME).max() > 1e-3, "the random policy should not output home"
    np.testing.assert_allclose(action[0], expected, atol=2e-4)
    np.testing.assert_allclose(meta["first_actions"][0], expected, atol=2e-4)
    # the arm followed the policy's joint targets
    assert np.abs(state[-1, :7] - state[0, :7]).max() > 1e-3
    np.testing.assert_allclose(state[-1, :7], action[-2, :7], atol=0.02)
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["action"]["shape"] == [8]
