"""Errors every stage raises; the CLI prints the message as one line and exits with the code.

Exit codes (documented in docs/cli.md):
  0  done
  1  ran, but found a problem (a failed removal, an inconsistent plan, a skipped bad episode
     under --strict is 2 instead)
  2  bad input: unreadable or missing file, unknown format, bad option; nothing was written
"""

from __future__ import annotations

from pathlib import Path

EXIT_OK = 0
EXIT_PROBLEM = 1
EXIT_BAD_INPUT = 2


class StageCraftError(Exception):
    """An error with a one-line message for the user and an exit code."""

    exit_code = EXIT_BAD_INPUT

    def __init__(self, message: str, *, path: str | Path | None = None,
                 exit_code: int | None = None):
        self.path = None if path is None else str(path)
        self.message = f"{self.path}: {message}" if self.path else message
        if exit_code is not None:
            self.exit_code = exit_code
        super().__init__(self.message)


class BadInput(StageCraftError):
    """The input cannot be used (missing, unreadable, wrong format, inconsistent)."""


class EpisodeError(BadInput):
    """One episode is bad; with many episodes it is reported and skipped unless --strict."""

    def __init__(self, message: str, *, path: str | Path | None = None, episode: str | None = None):
        self.episode = episode
        prefix = f"episode {episode}: " if episode is not None else ""
        super().__init__(prefix + message, path=path)
