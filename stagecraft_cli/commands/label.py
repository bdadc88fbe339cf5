from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command("label")
    def _cmd() -> None:
        """(being written)"""
