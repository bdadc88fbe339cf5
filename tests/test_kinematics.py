"""Kinematics (execute/kinematics.py): FK against MuJoCo, IK convergence, limits, reach."""

from __future__ import annotations

import math

import numpy as np
import pytest

import stagecraft_cli.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

pytest.importorskip("pinocchio")
pytest.importorskip("mujoco")

from stagecraft_cli.errors import BadInput  # noqa: E402
from stagecraft_cli.execute.config import load_robot_config  # noqa: E402
from stagecraft_cli.execute.kinematics import Kinematics, rotation_angle, top_down  # noqa: E402


@pytest.fixture(scope="module")
def kin():
    return load_robot_config().make_kinematics()


def _random_q(kin, rng, n):
    lo, hi = kin.lower + 0.1, kin.upper - 0.1
    return rng.uniform(lo, hi, size=(n, kin.dof))


def test_fk_agrees_with_the_mujoco_tcp_frame_to_a_micrometre(kin):
    import mujoco

    from stagecraft_cli.sim.workspace import Workspace

    rng = np.random.default_rng(3)
    with Workspace("red_cup", [], 0) as ws:
        for q in _random_q(kin, rng, 25):
            ws.data.qpos[ws._arm_qadr] = q
            mujoco.mj_forward(ws.model, ws.data)
            p, R = kin.fk(q)
            assert np.linalg.norm(p - ws.data.xpos[ws._tcp]) < 1e-6
            assert np.abs(R - ws.data.xmat[ws._tcp].reshape(3, 3)).max() < 1e-6


def test_ik_converges_to_fk_poses_and_stays_inside_the_limits(kin):
    rng = np.random.default_rng(0)
    home = np.asarray(load_robot_config().robot.home)
    worst = 0.0
    for q in _random_q(kin, rng, 40):
        p, R = kin.fk(q)
        r = kin.solve_pose(p, R, home)
        assert r.converged, (p, r)
        assert kin.within_limits(r.q)
        p2, R2 = kin.fk(r.q)
        worst = max(worst, float(np.linalg.norm(p2 - p)))
        assert rotation_angle(R, R2) < 1e-3
    assert worst < 1e-4


def test_warm_start_takes_few_iterations_and_matches_the_sim_call_shape(kin):
    from stagecraft_cli.sim.kinematics import PandaIK

    home = np.asarray(load_robot_config().robot.home)
    p0, _ = kin.fk(home)
    R = top_down(0.0)
    q, err = kin.solve(p0 + [0.01, 0.0, -0.01], R, home)  # PandaIK.solve's call shape
    assert q.shape == (7,) and err < 1e-4
    r = kin.solve_pose(p0 + [0.02, 0.0, -0.01], R, q)
    assert r.converged and r.iterations <= 6 and r.restarts == 0
    ref = PandaIK()
    for qq in (home, q):
        assert np.allclose(kin.fk(qq)[0], ref.fk(qq)[0], atol=1e-9)


def test_unreachable_poses_are_detected(kin):
    home = np.asarray(load_robot_config().robot.home)
    for p in ([1.4, 0.0, 0.2], [0.0, 0.0, 1.6], [0.05, 0.0, -0.5]):
        assert kin.reachable(p, top_down(0.0), home) is None
    assert kin.reachable([0.5, 0.0, 0.2], top_down(0.0), home) is not None


def test_limits_hold_even_when_the_target_needs_more(kin):
    # a pose the arm reaches only by leaving joint 7's range: the best solution stays inside
    home = np.asarray(load_robot_config().robot.home)
    r = kin.solve_pose([0.45, 0.0, 0.1], top_down(math.pi * 0.999), home, restarts=0)
    assert kin.within_limits(r.q)


def test_other_tcp_and_base_frames_and_bad_frames(kin):
    hand = Kinematics(tcp_frame="panda_hand", base_frame="panda_link0")
    q = np.asarray(load_robot_config().robot.home)
    p_tcp, R = kin.fk(q)
    p_hand, _ = hand.fk(q)
    # the TCP sits 0.1034 m along the hand's z axis
    assert np.allclose(p_tcp - p_hand, R[:, 2] * 0.1034, atol=1e-4)
    with pytest.raises(BadInput, match="no frame"):
        Kinematics(tcp_frame="nope")
    with pytest.raises(BadInput, match="URDF not found"):
        Kinematics("/nonexistent/robot.urdf")
