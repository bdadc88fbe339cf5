"""``human``: an operator removes the objects. For each one the terminal says what it is, where
it is (base frame, and the pixel in the scene image) and where to put it, then waits for an
answer on stdin: Enter or ``y`` = removed, ``s`` = skip it, ``n`` = could not. Works with piped
input, so a lab script (or a test) can drive it."""

from __future__ import annotations

import sys
from typing import TextIO

from stagecraft_cli.execute.backends.base import Attempt, Backend, Check
from stagecraft_cli.execute.motion import Planner, RemovalPlan

YES = {"", "y", "yes", "done", "d", "ok"}
SKIP = {"s", "skip"}
NO = {"n", "no", "f", "fail", "failed"}


class HumanBackend(Backend):
    name = "human"
    moves_robot = False

    def __init__(self, stdin: TextIO | None = None, out: TextIO | None = None):
        self.stdin = stdin or sys.stdin
        self.out = out or sys.stderr

    def _say(self, text: str) -> None:
        self.out.write(text + "\n")
        self.out.flush()

    def remove(self, removal: RemovalPlan, planner: Planner) -> Attempt:
        g = removal.grasp
        info = removal.info
        desc = f" ({info['description']})" if info.get("description") else ""
        px = info.get("pixel")
        where = f"x {g.top[0]:+.3f} m, y {g.top[1]:+.3f} m, top at z {g.top[2]:+.3f} m"
        self._say(f"\nRemove [{info.get('index', '?')}/{info.get('count', '?')}] "
                  f"{removal.name}{desc}")
        self._say(f"  where: {where} in the robot base frame"
                  + (f"; pixel ({px[0]:.0f}, {px[1]:.0f}) in the scene image" if px else ""))
        b = planner.config.bin
        self._say(f"  put it in the bin at x {b.center[0]:+.2f} m, y {b.center[1]:+.2f} m "
                  "(or take it out of the workspace)")
        while True:
            self.out.write("  done? [Enter/y = removed, s = skip, n = could not] ")
            self.out.flush()
            line = self.stdin.readline()
            if line == "":
                return Attempt("failed", "no answer from the operator (input closed)",
                               "confirm")
            a = line.strip().lower()
            if a in YES:
                return Attempt("removed", "the operator confirmed the removal", None,
                               {"removed": Check(True, "confirmed by the operator")})
            if a in SKIP:
                return Attempt("skipped", "skipped by the operator")
            if a in NO:
                return Attempt("failed", "the operator could not remove it", "confirm")
            self._say(f"  (answer y, s or n, not {a!r})")
