"""`stagecraft label PATH`: set outcomes and object inventories of episodes."""

from __future__ import annotations

from pathlib import Path

import typer

from stagecraft_cli.commands.common import (
    CameraTopicsOpt,
    ForceOpt,
    StrictOpt,
    load_episodes,
    split_names,
)
from stagecraft_cli.errors import BadInput


def register(app: typer.Typer) -> None:
    @app.command("label")
    def label_cmd(
        path: Path = typer.Argument(..., help="Episodes: a LeRobot dataset, .mcap file(s) or a "
                                    "ROS 2 bag."),
        episode: list[str] | None = typer.Option(None, "--episode", "-e",
                                                 help="Episode id to label (repeatable)."),
        success: bool | None = typer.Option(None, "--success/--failure",
                                            help="The outcome of --episode."),
        objects: str | None = typer.Option(None, "--objects",
                                           help="Objects in --episode's initial scene, "
                                           "comma-separated: \"red_cup,blue_bowl\"."),
        import_file: Path | None = typer.Option(None, "--import", metavar="FILE",
                                                help="CSV (episode,outcome,objects) or JSONL "
                                                "({\"episode\":..,\"outcome\":..,\"objects\":[..]})."),
        from_data: bool = typer.Option(False, "--from-data",
                                       help="Take outcomes recorded in the data itself "
                                       "(LeRobot next.success, MCAP episode metadata)."),
        inventory: str | None = typer.Option(None, "--inventory", metavar="MODEL",
                                             help="Ask a vision-language model for each "
                                             "episode's objects (first frames), e.g. "
                                             "gemini:gemini-2.5-pro or "
                                             "openai-compat:http://localhost:8000/v1#qwen3-vl. "
                                             "Episodes that have an inventory are kept unless "
                                             "--force."),
        cache: Path | None = typer.Option(None, "--cache", metavar="DIR",
                                          help="Where --inventory caches answers by image digest "
                                          "(default: $XDG_CACHE_HOME/stagecraft/inventory)."),
        interactive: bool = typer.Option(False, "--interactive", "-i",
                                         help="Ask at the terminal, episode by episode "
                                         "(resumable)."),
        review_dir: Path | None = typer.Option(None, "--review-dir",
                                               help="Where --interactive writes the first and "
                                               "last frames to look at (default: a temp folder)."),
        by: str | None = typer.Option(None, "--by", help="Who is labelling (default: $USER)."),
        strict: bool = StrictOpt,
        camera_topics: list[str] | None = CameraTopicsOpt,
        force: bool = ForceOpt,
    ) -> None:
        """Set outcomes and inventories. Labels are stored with the episodes and record who or
        what set them and when; an existing label is never overwritten without --force."""
        from stagecraft_cli import labeling
        from stagecraft_cli.util.console import err_console

        modes = sum([bool(episode), import_file is not None, from_data, interactive,
                     inventory is not None])
        if modes != 1:
            raise BadInput("choose one of --episode, --import, --from-data, --inventory, "
                           "--interactive")
        if not episode and (success is not None or objects is not None):
            raise BadInput("--success/--failure and --objects need --episode")
        eset, episodes = load_episodes(path, strict=strict, camera_topics=camera_topics)

        if interactive:
            import tempfile

            rdir = review_dir or Path(tempfile.mkdtemp(prefix="stagecraft-review-"))
            rdir.mkdir(parents=True, exist_ok=True)
            counts = labeling.interactive(
                eset, episodes, source=labeling.human_source(by), force=force, review_dir=rdir,
                ask=lambda prompt: err_console.input(prompt),
                say=lambda text: err_console.print(text, highlight=False))
            err_console.print(f"labelled {counts['labelled']}, skipped {counts['skipped']}, "
                              f"already labelled {counts['already']}")
            return

        if inventory is not None:
            from stagecraft_cli.models import make_provider
            from stagecraft_cli.reason.inventory import InventoryStats, infer_inventories

            provider = make_provider(inventory)
            todo = [e for e in episodes if force or e.inventory is None]
            stats = InventoryStats()
            vocab = {n for e in episodes if e.inventory for n in e.inventory.names}
            with err_console.status("asking the model for objects...") as status:
                found = infer_inventories(
                    todo, provider, cache or default_cache_dir(), vocabulary=vocab, stats=stats,
                    on_progress=lambda eid: status.update(f"objects of episode {eid} done"))
            updates = [labeling.Update(eid, None, sorted(inv.names),
                                       {o.name: o.description for o in inv.objects
                                        if o.description})
                       for eid, inv in found.items()]
            source, where = f"model:{provider.spec}", None
            err_console.print(f"{stats.queries} episode(s): {stats.cache_hits} from the cache, "
                              f"{stats.images_sent} image(s) sent; "
                              f"{len(episodes) - len(todo)} kept their inventory",
                              highlight=False)
        elif episode:
            if success is None and objects is None:
                raise BadInput("--episode needs --success/--failure and/or --objects")
            outcome = None if success is None else (labeling.Outcome.success if success
                                                    else labeling.Outcome.failure)
            names = split_names(objects) if objects is not None else None
            if objects is not None and not names:
                raise BadInput("--objects is empty")
            updates = [labeling.Update(ep, outcome, names) for ep in episode]
            source, where = labeling.human_source(by), None
        elif import_file is not None:
            updates = labeling.read_import(import_file)
            source, where = f"import:{import_file.name}", import_file
        else:
            updates = labeling.from_data(episodes)
            if not updates:
                raise BadInput("no outcome is recorded in the data (no next.success feature "
                               "or MCAP outcome metadata)", path=path)
            source, where = labeling.data_source(eset, episodes), None

        counts = labeling.apply_updates(eset, episodes, updates, source=source, force=force,
                                        where=where)
        err_console.print(f"{counts['labelled']} outcome(s) and {counts['inventories']} "
                          f"inventor{'y' if counts['inventories'] == 1 else 'ies'} written, "
                          f"{counts['unchanged']} unchanged ({source})", highlight=False)


def default_cache_dir() -> Path:
    import os

    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "stagecraft" / "inventory"
