"""`stagecraft record` (not built yet: registered through commands/stages.py)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    from stagecraft_cli.commands.stages import PENDING, _pending

    what = {"record": "run a policy in the simulator and record episodes",
            "reason": "decide which objects to remove (plan.json)"}["record"]
    app.command("record", context_settings={"allow_extra_args": True,
                                       "ignore_unknown_options": True})(_pending("record", what))
    PENDING.pop("record", None)
