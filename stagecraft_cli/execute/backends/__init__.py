"""Execution backends: ``sim`` (MuJoCo), ``dry-run``, ``human``; ``base`` holds the interface a
real robot backend implements."""

from stagecraft_cli.execute.backends.base import ArmBackend, Attempt, Backend, Check, MotionLog

__all__ = ["ArmBackend", "Attempt", "Backend", "Check", "MotionLog"]
