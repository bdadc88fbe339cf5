"""Stages not built yet say so and exit 2 (they never pretend)."""

from __future__ import annotations

import typer

from stagecraft_cli.errors import NotImplementedStage

PENDING: dict[str, str] = {}


def _pending(name: str, what: str):
    def command(ctx: typer.Context) -> None:
        raise NotImplementedStage(f"`stagecraft {name}` ({what}) is not built yet")

    command.__doc__ = f"(not built yet) {what[0].upper()}{what[1:]}."
    return command


def register(app: typer.Typer) -> None:
    for name, what in PENDING.items():
        app.command(name, context_settings={"allow_extra_args": True,
                                            "ignore_unknown_options": True})(_pending(name, what))
