"""Run every benchmark, one after another (`make bench`). Each prints its own figures and ratios
against a baseline measured in the same run; see docs/benchmarks.md. Extra arguments are
ignored; run a single benchmark directly for its options."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHES = ["bench_first_frames.py", "bench_mcap_first_frames.py", "bench_reason.py",
           "bench_sim.py", "bench_ground.py", "bench_execute.py"]


def main() -> int:
    failed = []
    for name in BENCHES:
        print(f"\n=== {name} ===", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call([sys.executable, str(HERE / name)])
        print(f"=== {name}: exit {rc}, {time.perf_counter() - t0:.0f} s ===", flush=True)
        if rc:
            failed.append(name)
    if failed:
        print("failed: " + ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
