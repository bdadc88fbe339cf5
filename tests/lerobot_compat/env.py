"""Where the real-lerobot virtualenv is, and how to run a script in it offline.

Used by tests/test_lerobot_compat.py and tests/bench/bench_first_frames.py. The venv is made by
.ci/setup-lerobot.sh (see docs/formats-lerobot.md for why it is not a plain pip install).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
VENV = Path(os.environ.get("LEROBOT_VENV", REPO / ".venv-lerobot"))
PYTHON = VENV / "bin" / "python"
FFMPEG_LIBS = VENV / "ffmpeg-libs"


def missing_reason() -> str | None:
    """Why the real lerobot cannot be run here, or None if it can."""
    if not PYTHON.is_file():
        return f"no lerobot virtualenv at {VENV} (run .ci/setup-lerobot.sh)"
    if not FFMPEG_LIBS.is_dir():
        return f"{FFMPEG_LIBS} is missing (run .ci/setup-lerobot.sh)"
    return None


def lerobot_env(hf_home: Path) -> dict[str, str]:
    """The environment for lerobot: offline, its own HF cache, FFmpeg 7 sonames for torchcodec."""
    env = dict(os.environ)
    env.update({
        "HF_HUB_OFFLINE": "1",
        "HF_DATASETS_OFFLINE": "1",
        "HF_HOME": str(hf_home),
        "HF_LEROBOT_HOME": str(Path(hf_home) / "lerobot"),
        "LD_LIBRARY_PATH": os.pathsep.join(
            p for p in (str(FFMPEG_LIBS), os.environ.get("LD_LIBRARY_PATH", "")) if p),
        "TOKENIZERS_PARALLELISM": "false",
        "PYTHONWARNINGS": "ignore",
    })
    env.pop("PYTHONPATH", None)
    return env


def run_script(name: str, *args: str, hf_home: Path, timeout: float = 300
               ) -> subprocess.CompletedProcess:
    """Run tests/lerobot_compat/<name> in the lerobot venv; raise with its stderr if it fails."""
    proc = subprocess.run([str(PYTHON), str(HERE / name), *map(str, args)],
                          env=lerobot_env(hf_home), capture_output=True, text=True,
                          timeout=timeout)
    if proc.returncode != 0:
        tail = "\n".join(proc.stderr.strip().splitlines()[-25:])
        raise RuntimeError(f"{name} failed with exit code {proc.returncode}:\n{tail}")
    return proc


if __name__ == "__main__":
    print(missing_reason() or f"ready: {PYTHON}")
    sys.exit(1 if missing_reason() else 0)
