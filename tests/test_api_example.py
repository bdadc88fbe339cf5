"""docs/examples/staged_rollout.py runs as documented and leaves what docs/api.md says."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "docs" / "examples" / "staged_rollout.py"


def test_example_runs(tmp_path):
    pytest.importorskip("mujoco")
    if not (REPO / "datasets" / "red_cup_weak" / "meta" / "info.json").is_file():
        pytest.skip("the sample buffer datasets/red_cup_weak is not shipped in this checkout")
    out = tmp_path / "ex"
    proc = subprocess.run([sys.executable, str(EXAMPLE), str(out), "--scenes", "2"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("scene ")]
    assert len(lines) == 2
    assert "buffer now 13 episodes" in lines[0] and "buffer now 14 episodes" in lines[1]
    for run in ("run-0001", "run-0002"):
        for f in ("now.png", "now.snapshot.json", "plan.json", "targets.json", "result.json",
                  "staged.png"):
            assert (out / "runs" / run / f).is_file(), f"{run}/{f}"
    grown = sorted(p.name for p in (out / "grown-buffer").glob("*.mcap"))
    assert grown == ["staged-run-0001.mcap", "staged-run-0002.mcap"]
