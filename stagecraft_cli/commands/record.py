"""`stagecraft record`: run a scripted policy in the MuJoCo tabletop and record episodes, or
capture one scene as a snapshot (``--snapshot``). Logic lives in ``stagecraft_cli/record.py``."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from stagecraft_cli.errors import BadInput


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise BadInput(f"--size must look like 256x192, not {text!r}") from None
    return w, h


def register(app: typer.Typer) -> None:
    @app.command("record")
    def record(
        out: Path = typer.Argument(..., help="Output dataset folder (or, with --snapshot, the "
                                   "scene's .png)."),
        task: str = typer.Option("red_cup", "--task", "-t",
                                 help="Task: red_cup or block_in_bowl."),
        policy: str = typer.Option("weak", "--policy", "-p", help="Scripted policy: weak or "
                                   "strong; or lerobot:PATH, a LeRobot checkpoint folder (see "
                                   "docs/api.md)."),
        preset: list[str] = typer.Option([], "--preset", help="Scene preset (repeatable): Zero, "
                                         "One, Two, Three, Harmless, Lookalike, Obstruction, "
                                         "Neighbour."),
        objects: list[str] = typer.Option([], "--objects", help="Comma-separated distractors "
                                          "for one configuration (repeatable); '' for none."),
        config: Path = typer.Option(None, "--config", help="YAML or JSON file listing "
                                    "configurations (see docs/simulation.md)."),
        episodes: int = typer.Option(5, "--episodes", "-n", help="Episodes per configuration."),
        seed: int = typer.Option(0, "--seed", help="First seed; episode j uses seed + j."),
        fmt: str = typer.Option("lerobot", "--format", help="lerobot (v3 dataset) or mcap (a "
                                "folder of .mcap episodes)."),
        fps: int = typer.Option(10, "--fps", help="Recorded frame rate (divides 50)."),
        size: str = typer.Option("256x192", "--size", help="Camera image size WxH."),
        cameras: str = typer.Option("front,wrist", "--cameras", help="Cameras to record."),
        no_depth: bool = typer.Option(False, "--no-depth", help="Do not record depth."),
        grasp: str = typer.Option("weld", "--grasp", help="weld (attach on contact, as "
                                  "RLBench) or physical (friction only)."),
        workers: int = typer.Option(1, "--workers", "-j", help="Parallel worker processes."),
        force: bool = typer.Option(False, "--force", help="Replace data already at the output "
                                   "(and staged episodes recorded with other settings)."),
        snapshot: bool = typer.Option(False, "--snapshot", help="Capture the scene of one "
                                      "configuration (at --seed) without running the policy."),
        as_json: bool = typer.Option(False, "--json", help="Print a JSON report on stdout."),
        robot: str = typer.Option(None, "--robot", help="lerobot:CONFIG.json: run the "
                                  "lerobot:CKPT policy on a robot built by lerobot from this "
                                  "config, not in the simulator (see docs/robots.md)."),
        episode_time: float = typer.Option(None, "--episode-time", help="With --robot: "
                                           "seconds per episode (default 20)."),
        yes: bool = typer.Option(False, "--yes", "-y", help="With --robot: do not ask the "
                                 "operator to reset the scene before each episode."),
    ) -> None:
        """Run a policy in the simulator and record episodes (LeRobot v3 or MCAP), with the
        ground-truth inventory and the measured outcome of each; resumable."""
        from stagecraft_cli import record as R
        from stagecraft_cli.util.console import err_console

        if robot is not None:  # a real (lerobot) robot: stagecraft_cli/lerobot_robot.py
            _record_on_robot(out, robot, policy, episodes, episode_time, fps, fmt, task,
                             force, yes, as_json, bool(preset or objects or config or
                                                       snapshot or workers != 1))
            return
        if episode_time is not None or yes:
            raise BadInput("--episode-time and --yes go with --robot (a simulated episode "
                           "lasts the task's time)")
        w, h = _size(size)
        settings = R.RecordSettings(
            task=task, policy=policy, fps=fps, width=w, height=h,
            cameras=tuple(c.strip() for c in cameras.split(",") if c.strip()),
            depth=not no_depth, grasp_mode=grasp)
        configs: list[R.SceneConfig] = []
        if config is not None:
            top, from_file = R.load_config_file(config, task=task, episodes=episodes, seed=seed)
            overrides = {k: top[k] for k in ("task", "policy", "fps") if k in top}
            if "size" in top:
                overrides["width"], overrides["height"] = _size(str(top["size"]))
            if "cameras" in top:
                cams = top["cameras"]
                overrides["cameras"] = tuple(cams.split(",") if isinstance(cams, str) else cams)
            if "depth" in top:
                overrides["depth"] = bool(top["depth"])
            if "grasp" in top:
                overrides["grasp_mode"] = str(top["grasp"])
            settings = R.RecordSettings(**{**settings.__dict__, **overrides})
            configs += from_file
        configs += [R.config_from_preset(settings.task, p, episodes, seed) for p in preset]
        configs += [R.config_from_objects(o.split(","), episodes, seed) for o in objects]
        if grasp not in ("weld", "physical"):
            raise BadInput(f"--grasp must be weld or physical, not {grasp!r}")

        if snapshot:
            if len(configs) != 1:
                raise BadInput("--snapshot captures exactly one configuration (one --preset, "
                               "--objects or a config file with one entry)")
            c = configs[0]
            R.validate(settings, configs)
            snap = R.record_snapshot(out, settings.task, c.distractors, c.seed, width=w,
                                     height=h, force=force, config=c.name)
            err_console.print(f"wrote [bold]{out}[/] and its snapshot files "
                              f"({len(snap.inventory.objects)} objects, seed {c.seed})")
            if as_json:
                typer.echo(snap.model_dump_json(by_alias=True, indent=2))
            return

        report = R.run_record(out, settings, configs, fmt=fmt, workers=workers, force=force)
        from rich.table import Table

        t = Table(title=f"{settings.policy} on {settings.task} -> {out}", title_justify="left")
        for col in ("configuration", "episodes", "successes", "rate"):
            t.add_column(col, justify="left" if col == "configuration" else "right")
        for name, row in report.per_config.items():
            t.add_row(name, str(row["episodes"]), str(row["successes"]),
                      f"{row['successes'] / row['episodes']:.0%}")
        err_console.print(t)
        err_console.print(f"{report.episodes} episodes ({report.recorded_now} recorded now, "
                          f"{report.resumed} resumed, {report.redone_after_crash} redone after a "
                          f"worker crash) in {report.wall_s:.1f} s")
        if as_json:
            typer.echo(json.dumps(report.__dict__, indent=2))


def _record_on_robot(out: Path, robot: str, policy: str, episodes: int,
                     episode_time: float | None, fps: int, fmt: str, task: str, force: bool,
                     yes: bool, as_json: bool, sim_only: bool) -> None:
    from stagecraft_cli.lerobot_robot import record_on_robot
    from stagecraft_cli.util.console import err_console

    if not policy.startswith("lerobot:"):
        raise BadInput("--robot runs a LeRobot policy: give --policy lerobot:CKPT")
    if sim_only:
        raise BadInput("--preset, --objects, --config, --snapshot and --workers are for the "
                       "simulator, not --robot")
    rep = record_on_robot(out, policy=policy, robot=robot, episodes=episodes,
                          episode_time=20.0 if episode_time is None else episode_time,
                          fps=fps, task=task, fmt=fmt, force=force, yes=yes)
    err_console.print(f"wrote {rep['episodes']} episode(s) of {rep['frames_per_episode']} "
                      f"frames to [bold]{out}[/] ({rep['format']}); outcomes are unknown and "
                      "no objects are listed: label them with `stagecraft label "
                      f"{out} --interactive`, and add the objects with `label --objects` or "
                      "`label --inventory MODEL`")
    if as_json:
        typer.echo(json.dumps(rep, indent=2))
