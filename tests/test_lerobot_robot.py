"""LeRobot policies on a lerobot robot (`stagecraft record --policy lerobot:CKPT --robot
lerobot:CONFIG.json`).

The slow test proves the PLUMBING THROUGH LEROBOT'S ROBOT INTERFACE, NOT A REAL ARM: there is no
arm here. It registers a test-only robot (tests/lerobot_compat/stagecraft_test_arm.py) with
lerobot's own RobotConfig registry, plugged in through $STAGECRAFT_LEROBOT_IMPORTS, so that
lerobot's make_robot_from_config builds it from a JSON config; its motors follow the commanded
action with a first-order lag and its cameras draw the motor positions. A random-weight ACT
checkpoint (as in tests/test_lerobot_policy.py) drives it for two 1 s episodes; the test checks
the frame counts, that the recorded images are the robot's camera images, that the recorded
state follows the recorded actions by the robot's own law, the camera mapping, that connect and
disconnect were each called once, and that a robot whose features do not match the policy is
refused before it is connected. The fast tests cover the feature mapping and the spec checks.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from lerobot_compat.env import PYTHON, missing_reason, run_script

from stagecraft_cli.errors import BadInput
from stagecraft_cli.lerobot_robot import IMPORTS_ENV, map_features, parse_robot_spec

ARM = Path(__file__).parent / "lerobot_compat" / "stagecraft_test_arm.py"
MOTORS = [f"{m}.pos" for m in ("j1", "j2", "j3", "j4", "j5", "j6", "j7", "gripper")]
POLICY = {"input_features": {
    "observation.images.front": {"type": "VISUAL", "shape": [3, 48, 64]},
    "observation.images.wrist": {"type": "VISUAL", "shape": [3, 48, 64]},
    "observation.state": {"type": "STATE", "shape": [8]}},
    "output_features": {"action": {"type": "ACTION", "shape": [8]}}}


def _robot(n: int = 8, cams: tuple[str, ...] = ("top", "wrist")) -> dict:
    return {"observation_features": {**{m: "float" for m in MOTORS[:n]},
                                     **{c: [192, 256, 3] for c in cams}},
            "action_features": {m: "float" for m in MOTORS[:n]}}


def test_feature_mapping():
    m = map_features(POLICY, _robot(), {"front": "top"})
    assert m == {"cameras": ["top", "wrist"],
                 "images": {"observation.images.front": ["top", 48, 64],
                            "observation.images.wrist": ["wrist", 48, 64]},
                 "state": MOTORS, "action": MOTORS, "wants_state": True}
    with pytest.raises(BadInput, match=r"expects camera 'front'.*lerobot:CKPT::front=CAMERA"):
        map_features(POLICY, _robot(), {})
    with pytest.raises(BadInput, match=r"observation.state of shape \[8\]; the robot has 6"):
        map_features(POLICY, _robot(6), {"front": "top"})
    pol = {**POLICY, "input_features": {k: v for k, v in POLICY["input_features"].items()
                                        if k != "observation.state"}}
    with pytest.raises(BadInput, match=r"action is \[8\]; the robot takes 6"):
        map_features(pol, _robot(6), {"front": "top"})
    with pytest.raises(BadInput, match="which the policy does not use"):
        map_features(POLICY, _robot(), {"front": "top", "side": "wrist"})
    extra = {**POLICY, "input_features": {**POLICY["input_features"],
                                          "observation.environment_state":
                                          {"type": "ENV", "shape": [3]}}}
    with pytest.raises(BadInput, match="which the robot does not provide"):
        map_features(extra, _robot(), {"front": "top"})


def test_robot_spec(tmp_path):
    with pytest.raises(BadInput, match="lerobot:CONFIG.json"):
        parse_robot_spec("so101.json")
    with pytest.raises(BadInput, match="no robot config file"):
        parse_robot_spec(f"lerobot:{tmp_path / 'nope.json'}")
    (tmp_path / "r.json").write_text('{"port": "/dev/ttyACM0"}')
    with pytest.raises(BadInput, match='"type"'):
        parse_robot_spec(f"lerobot:{tmp_path / 'r.json'}")
    (tmp_path / "r.json").write_text('{"type": "so101_follower", "port": "/dev/ttyACM0"}')
    assert parse_robot_spec(f"lerobot:{tmp_path / 'r.json'}") == tmp_path / "r.json"


def test_robot_options_need_a_lerobot_policy(tmp_path, capsys):
    from stagecraft_cli.cli import main

    (tmp_path / "r.json").write_text('{"type": "so101_follower"}')
    with pytest.raises(SystemExit) as e:
        main(["record", str(tmp_path / "o"), "--robot", f"lerobot:{tmp_path / 'r.json'}"])
    assert e.value.code == 2
    assert "give --policy lerobot:CKPT" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["record", str(tmp_path / "o"), "--episode-time", "3"])
    assert e.value.code == 2


@pytest.mark.lerobot
@pytest.mark.slow
@pytest.mark.skipif(missing_reason() is not None, reason=str(missing_reason()))
def test_record_on_a_lerobot_robot_with_a_random_act_policy(tmp_path, monkeypatch, capsys):
    import pyarrow.parquet as pq

    from stagecraft_cli.cli import main
    from stagecraft_cli.episodes import open_episodes
    from stagecraft_cli.episodes.model import Outcome

    ckpt = tmp_path / "act"
    run_script("lr_make_act.py", ckpt, hf_home=tmp_path / "hf", timeout=240)
    monkeypatch.setenv(IMPORTS_ENV, str(ARM))
    monkeypatch.setenv("STAGECRAFT_LEROBOT_PYTHON", str(PYTHON))
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    log = tmp_path / "arm.log"

    def config(**extra) -> Path:
        p = tmp_path / "arm.json"
        p.write_text(json.dumps({"type": "stagecraft_test_arm", "id": "t1",
                                 "calibration_dir": str(tmp_path / "calib"), "log": str(log),
                                 **extra}))
        return p

    # a robot whose cameras the policy cannot find: refused before connecting, exit 2
    with pytest.raises(SystemExit) as e:
        main(["record", str(tmp_path / "bad"), "--policy", f"lerobot:{ckpt}",
              "--robot", f"lerobot:{config()}", "-n", "1", "--episode-time", "1", "--yes"])
    assert e.value.code == 2
    assert "expects camera 'front'" in capsys.readouterr().err
    assert not log.exists(), "the robot must not be connected when the features do not match"

    out = tmp_path / "rec"
    with pytest.raises(SystemExit) as e:
        main(["record", str(out), "--policy", f"lerobot:{ckpt}::front=top",
              "--robot", f"lerobot:{config(lag=0.5)}", "-n", "2", "--episode-time", "1",
              "--yes", "--fps", "10"])
    assert e.value.code in (0, None)
    assert "--interactive" in capsys.readouterr().err
    assert log.read_text().split() == ["connect", "disconnect"]

    eps = open_episodes(out).episodes()
    assert [ep.length for ep in eps] == [10, 10]
    assert all(ep.outcome == Outcome.unknown for ep in eps)
    t = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    state = np.array(t.column("observation.state").to_pylist(), np.float64)
    action = np.array(t.column("action").to_pylist(), np.float64)
    assert state.shape == action.shape == (20, 8)
    np.testing.assert_allclose(state[0], 0.0)
    # the robot's law, across both episodes (it is not reset between them)
    np.testing.assert_allclose(state[1:], state[:-1] + 0.5 * (action[:-1] - state[:-1]),
                               atol=1e-5)
    assert np.abs(state[-1] - state[0]).max() > 0.05, "the arm should have moved"
    # the images are the robot's cameras, drawn from the state of their own frame
    for ep, off in zip(eps, (0, 10), strict=True):
        assert set(ep.cameras) == {"top", "wrist"}
        for i in (0, 5, 9):
            want = np.clip(np.round(128 + 40 * state[off + i]), 0, 255)
            top, wrist = ep.frame("top", i), ep.frame("wrist", i)
            assert top.shape == (192, 256, 3)
            got = top[96, 16::32].astype(float).mean(axis=-1)
            np.testing.assert_allclose(got, want, atol=4)
            np.testing.assert_allclose(wrist[96, 16::32].astype(float).mean(axis=-1),
                                       255 - want, atol=4)
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["robot_type"] == "stagecraft_test_arm"
    assert info["features"]["observation.state"]["names"] == MOTORS
