"""The MuJoCo tabletop (extra ``sim``): scene assembly, object catalog, cameras, scripted policies.

Public entry points: ``Workspace`` (``workspace.py``), ``run_episode`` (``rollout.py``), the
policies ``make_policy("weak"|"strong")`` (``policies.py``) and the catalog (``catalog.py``).
Importing this package is cheap; mujoco and pinocchio load when a workspace is built.
"""

from __future__ import annotations

import os
import sys


def ensure_gl() -> None:
    """Pick MuJoCo's offscreen GL backend: EGL when unset and there is no display."""
    if "MUJOCO_GL" not in os.environ and (sys.platform.startswith("linux")
                                          and not os.environ.get("DISPLAY")):
        os.environ["MUJOCO_GL"] = "egl"
    if os.environ.get("MUJOCO_GL") == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


# MuJoCo reads MUJOCO_GL when it is first imported: set it as soon as this package is.
ensure_gl()
