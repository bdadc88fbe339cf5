"""`stagecraft scene EPISODES --episode ID -o now.png`: a recorded episode's first frame as the
new scene that `reason`, `ground` and `execute` take."""

from __future__ import annotations

from pathlib import Path

import typer

from stagecraft_cli.commands.common import CameraTopicsOpt, ForceOpt, RecoverOpt, load_episodes
from stagecraft_cli.errors import BadInput


def register(app: typer.Typer) -> None:
    @app.command("scene")
    def scene_cmd(
        path: Path = typer.Argument(..., help="Episodes: a LeRobot dataset, .mcap file(s) or a "
                                    "ROS 2 bag."),
        episode: str | None = typer.Option(None, "--episode", "-e",
                                           help="Which episode (default: the only one)."),
        out: Path = typer.Option(..., "--out", "-o", metavar="NOW.png",
                                 help="The snapshot to write (NOW.png, NOW.snapshot.json and "
                                 "per-camera NOW.<camera>.rgb|depth.png)."),
        camera: str | None = typer.Option(None, "--camera",
                                          help="The main camera (default: the first)."),
        camera_topics: list[str] | None = CameraTopicsOpt,
        recover: bool = RecoverOpt,
        force: bool = ForceOpt,
    ) -> None:
        """Write an episode's first frame as a scene snapshot: every camera's RGB, its depth
        and calibration where the recording has them (our MCAP layout, ROS 2 CameraInfo + tf,
        LeRobot with our sidecar), and the episode's inventory. This is how a real robot's
        recording of the new scene becomes `--scene NOW.png`."""
        from stagecraft_cli.episodes.snapshot import snapshot_from_episode
        from stagecraft_cli.util.console import err_console

        _, episodes = load_episodes(path, camera_topics=camera_topics, recover=recover)
        if episode is None:
            if len(episodes) != 1:
                raise BadInput(f"holds {len(episodes)} episodes: choose one with --episode "
                               f"({', '.join(e.id for e in episodes[:5])}"
                               f"{' ...' if len(episodes) > 5 else ''})", path=path)
            ep = episodes[0]
        else:
            found = [e for e in episodes if e.id == episode]
            if not found:
                raise BadInput(f"no episode {episode!r}", path=path)
            ep = found[0]
        snap = snapshot_from_episode(ep, out, main_camera=camera, force=force)
        cams = ", ".join(f"{c}{' +depth' if v.depth else ''}"
                         f"{' +calibration' if v.calibration else ''}"
                         for c, v in snap.cameras.items())
        objects = ", ".join(sorted(snap.inventory.names)) if snap.inventory else "none recorded"
        err_console.print(f"wrote {out} from episode {ep.id}: {cams}; objects: {objects}",
                          highlight=False)
