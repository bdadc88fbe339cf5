"""`stagecraft inspect PATH`: list episodes; export first frames and a contact sheet."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from stagecraft_cli.commands.common import (
    CameraTopicsOpt,
    ForceOpt,
    RecoverOpt,
    StrictOpt,
    load_episodes,
    refuse_existing,
)


def register(app: typer.Typer) -> None:
    @app.command("inspect")
    def inspect_cmd(
        path: Path = typer.Argument(..., help="A LeRobot dataset folder, an .mcap file, a "
                                    "folder of .mcap episodes, or a ROS 2 bag."),
        as_json: bool = typer.Option(False, "--json", help="Print the episodes as JSON on stdout."),
        frames: Path | None = typer.Option(None, "--frames", metavar="DIR",
                                           help="Write each episode's first frame per camera as "
                                           "DIR/<episode>_<camera>.png."),
        sheet: Path | None = typer.Option(None, "--sheet", metavar="FILE.png",
                                          help="Write a contact sheet of first frames."),
        camera: list[str] | None = typer.Option(None, "--camera",
                                                help="Only these cameras (repeatable)."),
        strict: bool = StrictOpt,
        camera_topics: list[str] | None = CameraTopicsOpt,
        recover: bool = RecoverOpt,
        force: bool = ForceOpt,
    ) -> None:
        """List episodes: frames, cameras, outcome label, objects, source."""
        from stagecraft_cli.inspect_report import contact_sheet, episode_table, export_frames

        eset, episodes = load_episodes(path, strict=strict, camera_topics=camera_topics,
                                       recover=recover)
        if frames is not None or sheet is not None:
            # Check every output before writing any, so a refusal leaves nothing behind.
            targets = []
            if frames is not None:
                targets += [frames / f"{e.id}_{c}.png" for e in episodes for c in e.cameras
                            if not camera or c in camera]
            if sheet is not None:
                targets.append(sheet)
            refuse_existing(targets, force=force)
        if frames is not None:
            n = export_frames(eset, episodes, frames, cameras=camera)
            _say(f"wrote {n} first frames to {frames}")
        if sheet is not None:
            contact_sheet(eset, episodes, sheet, cameras=camera)
            _say(f"wrote contact sheet {sheet}")
        if as_json:
            doc = {"path": str(path), "format": eset.format,
                   "episodes": [e.summary() for e in episodes],
                   "skipped": [{"episode": getattr(s, "episode", None), "error": s.message}
                               for s in eset.skipped]}
            sys.stdout.write(json.dumps(doc, indent=2) + "\n")
        else:
            episode_table(eset, episodes)


def _say(msg: str) -> None:
    from stagecraft_cli.util.console import err_console

    err_console.print(msg, highlight=False)
