"""`stagecraft demo`: the whole loop on the built-in simulation in a few minutes."""

from __future__ import annotations

from pathlib import Path

import typer

from stagecraft_cli.errors import BadInput

HELP = """Run the whole loop on the built-in simulation, small: record a buffer, then for a few
scenes reason -> ground -> execute -> run the policy, and print the before/after table.

Writes into OUT (default ./stagecraft-demo; refused if it exists unless --force): the
episodes, and per scene now.png (+ snapshot), plan.json, targets.json, result.json (and the
first scene's execute.mcap). Exit codes: 0 done; 2 bad input."""


def register(app: typer.Typer) -> None:
    @app.command("demo", help=HELP)
    def demo_cmd(
        out: Path = typer.Argument(Path("stagecraft-demo"), help="output folder"),
        scenes: int = typer.Option(3, "--scenes", "-n", min=1, help="evaluation scenes"),
        episodes: int = typer.Option(3, "--episodes", "-m", min=1,
                                     help="buffer episodes per preset"),
        policy: str = typer.Option("weak", "--policy", "-p", help="weak or strong"),
        no_sample: bool = typer.Option(False, "--no-sample", help="record a fresh buffer even "
                                       "if datasets/ ships one"),
        force: bool = typer.Option(False, "--force", help="reuse an existing output folder"),
    ) -> None:
        from rich.table import Table

        from stagecraft_cli.evaluate.demo import run_demo
        from stagecraft_cli.util.console import err_console

        if out.exists() and any(out.iterdir()) and not force:
            raise BadInput("already exists; pass --force to overwrite, or give another folder",
                           path=out)
        if policy not in ("weak", "strong"):
            raise BadInput(f"--policy must be weak or strong, not {policy!r}")
        res = run_demo(out, policy=policy, episodes=episodes, scenes=scenes,
                       use_sample=not no_sample,
                       progress=lambda m: err_console.print(m, highlight=False))
        b = Table(title="in-context buffer", title_justify="left")
        for c in ("distractors", "successes", "episodes"):
            b.add_column(c)
        for k, (s, n) in sorted(res.buffer.items()):
            b.add_row(k, str(s), str(n))
        err_console.print(b)
        t = Table(title=f"before / after StageCraft ({policy} policy, scenes of Three)",
                  title_justify="left")
        for c in ("scene", "before", "StageCraft removes", "removed", "after", "s"):
            t.add_column(c)
        for r in res.rows:
            t.add_row(r.scene, "[green]success[/]" if r.before else "[red]failure[/]",
                      ", ".join(r.remove) or "-", ", ".join(r.removed) or "-",
                      "[green]success[/]" if r.after else "[red]failure[/]",
                      f"{r.intervention_s:.1f}")
        err_console.print(t)
        nb = sum(r.before for r in res.rows)
        na = sum(r.after for r in res.rows)
        err_console.print(f"success {nb}/{len(res.rows)} before, {na}/{len(res.rows)} after; "
                          f"{res.wall_s:.0f} s; outputs in {out}/", highlight=False)
