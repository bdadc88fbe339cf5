"""`stagecraft audit PLAN...`: re-check plans and model answers offline."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

HELP = """Re-check plans and model answers offline.

Reads our plans (stagecraft.plan) and model answers in the reference format
(policy_execution_analysis). Reports actions that do not follow the answer's own
categories and rates, removals of task-relevant objects, names not in the scene, wrong rate
arithmetic and stale inputs. Exit 0: no problems; 1: problems found; 2: unreadable input."""


def register(app: typer.Typer) -> None:
    @app.command("audit", help=HELP)
    def audit_cmd(
        plans: list[Path] = typer.Argument(..., help="plan.json files or model answers"),
        as_json: bool = typer.Option(False, "--json", help="print the findings as JSON"),
    ) -> None:
        from stagecraft_cli.errors import BadInput
        from stagecraft_cli.reason.audit import audit_file
        from stagecraft_cli.util.console import err_console

        results = []
        for p in plans:
            if not p.is_file():
                raise BadInput("no such file", path=p)
            results.append(audit_file(p))
        unreadable = [r for r in results if r.kind == "unreadable"]
        for r in results:
            tag = "[green]ok[/]" if not r.problems else (f"[red]{len(r.problems)} problem"
                                                      f"{'' if len(r.problems) == 1 else 's'}[/]")
            err_console.print(f"{r.path} ({r.kind}): {tag}", highlight=False)
            for prob in r.problems:
                err_console.print(f"  [{prob.kind}] {prob.message}", highlight=False,
                                  soft_wrap=True, markup=False)
        if as_json:
            sys.stdout.write(json.dumps([{"path": r.path, "kind": r.kind, "detail": r.detail,
                                          "problems": [x.model_dump() for x in r.problems]}
                                         for r in results], indent=2) + "\n")
        if unreadable and len(unreadable) == len(results):
            raise typer.Exit(2)
        if any(r.problems for r in results):
            raise typer.Exit(1)
