"""Stage the scene before each rollout of a policy, from Python (docs/api.md).

Runs on the built-in simulator with the shipped buffer (datasets/red_cup_weak: the weak scripted
policy's earlier rollouts). For three new scenes of the preset Three it captures the scene,
reasons, grounds and removes what the buffer says the policy cannot cope with, then runs the
policy, and adds each staged rollout to the buffer (an MCAP folder beside the runs), so the
buffer grows with use.

    python docs/examples/staged_rollout.py [OUT_DIR] [--scenes N]
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from stagecraft_cli import api
from stagecraft_cli.evaluate.study import run_policy
from stagecraft_cli.execute.backends.sim import SimBackend
from stagecraft_cli.sim.catalog import get_task, resolve_preset
from stagecraft_cli.sim.workspace import Workspace

REPO = Path(__file__).resolve().parents[2]
BUFFER = REPO / "datasets" / "red_cup_weak"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", nargs="?", default="stagecraft-example", type=Path)
    ap.add_argument("--scenes", type=int, default=3)
    args = ap.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)

    buffer = api.load_buffer(BUFFER, grow_into=args.out / "grown-buffer")
    config = api.StageConfig(skip_unsafe=True)  # reason: the solver; ground: sim; execute: sim
    sc = api.StageCraft(buffer, config, workdir=args.out / "runs", grow=True)

    task = get_task("red_cup")
    for i in range(args.scenes):
        with Workspace(task, resolve_preset(task, "Three"), seed=200 + i) as ws:

            def capture(path: Path) -> None:
                ws.snapshot(path, width=640, height=480)  # now.png + now.snapshot.json

            @sc.staged(capture, backend=SimBackend(ws))
            def rollout() -> bool:
                return run_policy(ws, "weak")  # the policy, on the staged scene

            run = rollout()
        print(f"scene {i}: removed {run.removed or 'nothing'} "
              f"(planned {[r.name for r in run.plan.remove]}), policy "
              f"{'succeeded' if run.success else 'failed'}; buffer now {len(buffer)} episodes; "
              f"files in {run.workdir}")


if __name__ == "__main__":
    main()
