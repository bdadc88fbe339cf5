"""`stagecraft eval`: the paper's simulation study (buffer, evaluation scenes, conditions,
oracle), reported as a table, report.json and a PNG chart."""

from __future__ import annotations

from pathlib import Path

import typer

from stagecraft_cli.commands.common import ForceOpt, refuse_existing, split_names
from stagecraft_cli.errors import BadInput

HELP = """Measure the closed loop in the simulator, as the paper's simulation study does.

For each policy: record an in-context buffer (presets Zero, One, Two; M episodes each), then
run N evaluation scenes of Three with no intervention, with StageCraft (reason -> ground ->
execute -> policy), with every distractor removed, and (with --model) the vlm and naive modes;
the oracle tries every subset of distractors to find the truly minimal removals.

Writes OUT/report.json, OUT/report.png and every intervention's files under OUT/scenes/.
Exit codes: 0 done; 2 bad input."""


def register(app: typer.Typer) -> None:
    @app.command("eval", help=HELP)
    def eval_cmd(
        out: Path = typer.Argument(Path("stagecraft-eval"), help="output folder"),
        task: str = typer.Option("red_cup", "--task", "-t", help="red_cup or block_in_bowl"),
        policy: str = typer.Option("weak,strong", "--policy", "-p", help="scripted policies, "
                                   "comma-separated (weak, strong)"),
        episodes: int = typer.Option(10, "--episodes", "-m", help="M: in-context episodes per "
                                     "buffer preset"),
        scenes: int = typer.Option(30, "--scenes", "-n", help="N: evaluation scenes"),
        ic_sizes: str = typer.Option("", "--ic-sizes", help="also compare these in-context "
                                     "sizes, e.g. 1,20 (the paper's study)"),
        tolerance: str = typer.Option("", "--tolerance", help="also run the solver with these "
                                      "tolerances, e.g. 0.1: sets within 0.1 of the best rate "
                                      "count as best (reason --tolerance)"),
        eval_preset: str = typer.Option("Three", "--eval-preset", help="evaluation scenes"),
        buffer_seed: int = typer.Option(0, "--buffer-seed"),
        eval_seed: int = typer.Option(100_000, "--eval-seed"),
        no_oracle: bool = typer.Option(False, "--no-oracle", help="skip the subset oracle"),
        model: str = typer.Option(None, "--model", help="a model spec: adds the vlm and naive "
                                  "conditions"),
        robot: str = typer.Option(None, "--robot", help="robot configuration (default panda)"),
        workers: int = typer.Option(1, "--workers", "-j", help="parallel processes"),
        force: bool = ForceOpt,
    ) -> None:
        from stagecraft_cli.evaluate.report import chart, table
        from stagecraft_cli.evaluate.study import StudyConfig, run_study, write_report
        from stagecraft_cli.util.console import err_console

        pols = split_names(policy)
        if not pols:
            raise BadInput("--policy is empty")
        try:
            sizes = tuple(int(x) for x in split_names(ic_sizes))
        except ValueError:
            raise BadInput(f"--ic-sizes must be integers, not {ic_sizes!r}") from None
        if any(s < 1 for s in sizes):
            raise BadInput("--ic-sizes must be at least 1")
        try:
            tols = tuple(float(x) for x in split_names(tolerance))
        except ValueError:
            raise BadInput(f"--tolerance must be numbers, not {tolerance!r}") from None
        if any(not 0.0 <= t <= 1.0 for t in tols):
            raise BadInput("--tolerance must be between 0 and 1")
        refuse_existing([out / "report.json", out / "report.png"], force=force)
        out.mkdir(parents=True, exist_ok=True)
        sections = []
        for p in pols:
            cfg = StudyConfig(task=task, policy=p, episodes=episodes, scenes=scenes,
                              ic_sizes=sizes, tolerances=tols, eval_preset=eval_preset,
                              buffer_seed=buffer_seed,
                              eval_seed=eval_seed, oracle=not no_oracle, model=model,
                              robot=robot, workers=workers)
            sections.append(run_study(cfg, out, progress=lambda m: err_console.print(
                m, highlight=False)))
            report = write_report(sections, out)  # after each policy: partial results survive
        chart(report, out / "report.png")
        err_console.print(table(report))
        for st in report["studies"]:
            o = st.get("oracle")
            if o:
                err_console.print(f"{st['policy']}: oracle minimal removals "
                                  f"{o['mean_minimal_removals']} on {o['solvable']}/"
                                  f"{o['scenes']} solvable scenes", highlight=False)
        err_console.print(f"wrote {out / 'report.json'} and {out / 'report.png'}")
