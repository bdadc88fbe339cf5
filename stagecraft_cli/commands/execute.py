"""`stagecraft execute PLAN TARGETS`: remove the targets with robot primitives (result.json)."""

from __future__ import annotations

from pathlib import Path

import typer

from stagecraft_cli.commands.common import ForceOpt, refuse_existing, split_names
from stagecraft_cli.errors import BadInput

HELP = """Remove the objects of a plan, at the positions `ground` found, with IK-driven primitives
(pick from above, place into the bin, return home), after checking every target first.

Backends: [bold]sim[/] (the MuJoCo tabletop, rebuilt from the scene's snapshot),
[bold]dry-run[/] (plan and check everything, write the joint trajectories, move nothing),
[bold]human[/] (an operator removes each object and confirms on stdin).

Exit codes: 0 every object removed (dry-run: planned); 1 some failed or were skipped
(result.json says why); 2 bad input or refused for safety (nothing moved, nothing written)."""


def register(app: typer.Typer) -> None:
    @app.command("execute", help=HELP)
    def execute_cmd(
        plan: str = typer.Argument(None, help="plan.json from `stagecraft reason`.",
                                   show_default=False),
        targets: str = typer.Argument(None, help="targets.json from `stagecraft ground`.",
                                      show_default=False),
        backend: str = typer.Option("sim", "--backend", "-b", help="sim | dry-run | human"),
        robot: str = typer.Option(None, "--robot", help="robot configuration: a packaged name "
                                  "(panda) or a TOML file; see docs/execute.md"),
        urdf: str = typer.Option(None, "--urdf", help="override the configuration's URDF"),
        tcp_frame: str = typer.Option(None, "--tcp-frame", help="override its TCP frame"),
        base_frame: str = typer.Option(None, "--base-frame", help="override its base frame"),
        scene: Path = typer.Option(None, "--scene", help="sim: the snapshot to rebuild (default: "
                                   "the one targets.json was grounded in)"),
        output: Path = typer.Option(Path("result.json"), "-o", "--output",
                                    help="where to write result.json"),
        log: str = typer.Option(None, "--log", help="MCAP log of the motion (default: beside "
                                 "result.json, execute.mcap); '' for none"),
        no_frames: bool = typer.Option(False, "--no-frames", help="log joint states only"),
        log_fps: float = typer.Option(10.0, "--log-fps", min=0.5, max=50.0,
                                      help="log samples (and camera frames) per second"),
        trajectory: Path = typer.Option(None, "--trajectory", help="write the planned joint "
                                        "trajectories here (dry-run: default trajectory.json)"),
        skip: list[str] = typer.Option([], "--skip", help="objects not to remove (repeatable or "
                                       "comma-separated)"),
        skip_unsafe: bool = typer.Option(False, "--skip-unsafe", help="skip unsafe objects "
                                         "instead of refusing the whole run"),
        allow_other_plan: bool = typer.Option(False, "--allow-other-plan", help="accept targets "
                                              "grounded for a different plan"),
        force: bool = ForceOpt,
        schema: bool = typer.Option(False, "--schema", help="print the result JSON Schema, exit"),
    ) -> None:
        import json
        import sys

        from stagecraft_cli.execute.result import result_json_schema

        if schema:
            sys.stdout.write(json.dumps(result_json_schema(), indent=2) + "\n")
            return
        if plan is None or targets is None:
            raise BadInput("give the plan and the targets: stagecraft execute plan.json "
                           "targets.json")
        from stagecraft_cli.execute.config import load_robot_config
        from stagecraft_cli.execute.run import (
            BACKENDS,
            ExecuteOptions,
            execute,
            load_inputs,
            make_backend,
        )
        from stagecraft_cli.util.atomic import write_text
        from stagecraft_cli.util.console import err_console

        if backend not in BACKENDS:
            raise BadInput(f"--backend {backend!r}: use {', '.join(BACKENDS)}")
        cfg = load_robot_config(robot)
        if urdf:
            cfg.robot.urdf = urdf
        if tcp_frame:
            cfg.robot.tcp_frame = tcp_frame
        if base_frame:
            cfg.robot.base_frame = base_frame
        log_path = None
        if log is None:
            log_path = output.with_name("execute.mcap")
        elif log:
            log_path = Path(log)
        if trajectory is None and backend == "dry-run":
            trajectory = output.with_name("trajectory.json")
        outs = [output] + ([log_path] if log_path else []) + ([trajectory] if trajectory else [])
        refuse_existing(outs, force=force)
        inp = load_inputs(plan, targets, allow_other_plan=allow_other_plan)
        names = {n for s in skip for n in split_names(s)}
        unknown = sorted(names - set(inp.remove) - {t.name for t in inp.targets.objects})
        if unknown:
            raise BadInput(f"--skip names objects the plan does not remove: {', '.join(unknown)}")
        from stagecraft_cli.execute.motion import Planner

        planner = Planner(cfg)
        be, scene_ref = make_backend(backend, scene=scene, targets=inp.targets,
                                     log_fps=log_fps)
        opts = ExecuteOptions(skip=names, skip_unsafe=skip_unsafe, log_path=log_path,
                              log_frames=not no_frames, log_fps=log_fps,
                              trajectory_path=trajectory, force=force, scene_ref=scene_ref,
                              allow_other_plan=allow_other_plan)
        result = execute(inp, cfg, be, opts, planner=planner,
                         progress=lambda m: err_console.print(m, highlight=False))
        write_text(output, result.dump_json())
        from rich.table import Table

        t = Table(title=f"execute ({result.backend})", title_justify="left")
        for col in ("object", "status", "why", "robot s"):
            t.add_column(col)
        for o in result.objects:
            colour = {"removed": "green", "planned": "cyan", "failed": "red"}.get(
                o.status.value, "yellow")
            t.add_row(o.name, f"[{colour}]{o.status.value}[/]", o.reason,
                      "" if o.robot_time_s is None else f"{o.robot_time_s:.1f}")
        err_console.print(t)
        s = result.summary
        err_console.print(f"{s.removed} removed, {s.failed} failed, {s.skipped} skipped"
                          + (f", {s.planned} planned" if s.planned else "")
                          + f" in {result.wall_time_s:.1f} s; wrote {output}"
                          + (f", {result.log}" if result.log else "")
                          + (f", {result.trajectory}" if result.trajectory else ""),
                          highlight=False)
        if result.exit_code:
            raise typer.Exit(result.exit_code)
