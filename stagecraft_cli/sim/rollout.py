"""One episode: build the seeded scene, run a policy, record frames, measure the outcome."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from stagecraft_cli.episodes.model import Outcome
from stagecraft_cli.episodes.recording import EpisodeRecording
from stagecraft_cli.sim.workspace import CONTROL_DT, Workspace

STATE_NAMES = [f"panda_joint{i}" for i in range(1, 8)] + ["gripper_width"]
ACTION_NAMES = [f"panda_joint{i}.target" for i in range(1, 8)] + ["gripper_width.target"]


@dataclass
class EpisodeResult:
    success: bool
    sim_time: float
    wall_time: float
    recording: EpisodeRecording | None
    info: dict = field(default_factory=dict)


def run_episode(task: str, objects, seed: int, policy: str = "weak", *, fps: float = 10.0,
                cameras=("front", "wrist"), size: tuple[int, int] = (256, 192),
                depth: bool = True, record: bool = True, max_time: float = 16.0,
                grasp_mode: str = "weld", episode_id: str | None = None,
                metadata: dict | None = None) -> EpisodeResult:
    """Run ``policy`` ("weak"/"strong") once on (task, objects, seed).

    Recorded frames are at ``fps`` starting with the first frame at t = 0 (before any action);
    state = 7 joint angles + gripper width, action = the command in force at that frame.
    Success is measured after the policy ends and the scene settles for 0.5 s.
    """
    from stagecraft_cli.sim.policies import PERCEPTION_SIZE, make_policy

    t0 = time.perf_counter()
    ws = Workspace(task, objects, seed, grasp_mode=grasp_mode)
    pol = make_policy(policy, ws.task.name)
    try:
        W, H = size
        inventory = ws.inventory()
        images: dict[str, list] = {c: [] for c in cameras}
        depths: dict[str, list] = {c: [] for c in cameras} if depth else {}
        calib = {}
        states, actions = [], []
        every = max(int(round(1.0 / (fps * CONTROL_DT))), 1) if record else 0

        def grab() -> None:
            for c in cameras:
                f = ws.render(c, W, H, depth=depth)
                images[c].append(f.rgb)
                if depth:
                    depths[c].append(f.depth)
                if c not in calib:
                    calib[c] = f.calibration
            states.append(ws.observe(cameras=()).state)
            actions.append(ws.action)

        first = ws.observe(cameras=("front",), width=PERCEPTION_SIZE[0],
                           height=PERCEPTION_SIZE[1])
        pol.reset(first)
        if record:
            grab()
        tick = 0
        ended = False
        while ws.time < max_time:
            if not ended:
                a = pol.act(ws.observe(cameras=()))
                if a is None:
                    ended = True
                    end_tick = tick
                else:
                    ws.set_arm_targets(a[0])
                    ws.set_gripper(a[1])
            if ended and tick - end_tick >= int(0.5 / CONTROL_DT):
                break
            ws.step()
            tick += 1
            if record and tick % every == 0:
                grab()
        return finish_episode(
            ws, t0, policy=policy, seed=seed, extra={"percept": _percept_info(pol.percept),
                                                     "timed_out": not ended},
            recorded=(images, depths, calib, states, actions) if record else None,
            inventory=inventory, fps=fps,
            episode_id=episode_id or f"{ws.task.name}-{policy}-seed{seed}", metadata=metadata)
    finally:
        ws.close()


def finish_episode(ws, t0: float, *, policy: str, seed: int, extra: dict, recorded, inventory,
                   fps: float, episode_id: str, metadata: dict | None) -> EpisodeResult:
    """Measure the outcome from the final physical state and assemble the result (and, when
    ``recorded`` = (images, depths, calibration, states, actions), the recording)."""
    success = ws.success()
    final = ws.inventory()
    info = {"policy": policy, "task": ws.task.name, "seed": seed,
            "objects": list(ws.object_names), "distractors": list(ws.distractors), **extra,
            "final_poses": {o.name: list(o.pose.position) for o in final.objects
                            if o.pose is not None}}
    rec = None
    if recorded is not None:
        images, depths, calib, states, actions = recorded
        rec = EpisodeRecording(
            id=episode_id, task=ws.task.instruction, fps=fps, images=images,
            state=np.stack(states), action=np.stack(actions), state_names=STATE_NAMES,
            action_names=ACTION_NAMES, depth=depths, calibration=calib,
            outcome=Outcome.success if success else Outcome.failure, outcome_source="sim",
            inventory=inventory, metadata={**info, **(metadata or {})})
    return EpisodeResult(success, ws.time, time.perf_counter() - t0, rec, info)


def _percept_info(p) -> dict:
    if p is None:
        return {}
    return {"target": None if p.target is None else [round(float(v), 4) for v in p.target],
            "container": None if p.container is None else [round(float(v), 4)
                                                           for v in p.container],
            "yaw": round(float(p.yaw), 4), "carry_z": round(float(p.carry_z), 4),
            **{k: (round(float(v), 4) if isinstance(v, float) else v) for k, v in p.notes.items()}}
