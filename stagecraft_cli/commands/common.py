"""Options and helpers shared by several commands."""

from __future__ import annotations

from pathlib import Path

import typer

from stagecraft_cli.errors import BadInput

StrictOpt = typer.Option(False, "--strict",
                         help="Fail on the first bad episode instead of reporting and skipping it.")
ForceOpt = typer.Option(False, "--force", help="Overwrite existing outputs or labels.")
CameraTopicsOpt = typer.Option(None, "--camera-topic",
                               help="ROS 2 bags: image topics to use as cameras (repeatable); "
                               "default: chosen automatically.")


RecoverOpt = typer.Option(False, "--recover",
                          help="Read MCAP files cut short by a crash: keep every complete chunk.")


def load_episodes(path: Path, *, strict: bool = False, camera_topics: list[str] | None = None,
                  recover: bool = False):
    """Open the episodes at ``path``; warn about skipped ones on stderr. Returns (set, episodes)."""
    from stagecraft_cli.episodes import open_episodes
    from stagecraft_cli.util.console import err_console

    eset = open_episodes(path, strict=strict, camera_topics=camera_topics or None,
                         recover=recover)
    episodes = eset.episodes()
    for w in getattr(eset, "warnings", []) or []:
        err_console.print(f"[yellow]warning:[/] {w}", highlight=False, soft_wrap=True)
    for bad in eset.skipped:
        err_console.print(f"[yellow]skipped:[/] {bad.message}", highlight=False, soft_wrap=True)
    if not episodes:
        raise BadInput("no readable episodes" + (f" ({len(eset.skipped)} skipped)"
                                                  if eset.skipped else ""), path=path)
    return eset, episodes


def refuse_existing(paths: list[Path], *, force: bool) -> None:
    """Refuse to overwrite any existing output unless --force (checked before writing anything)."""
    if force:
        return
    existing = [p for p in paths if Path(p).exists()]
    if existing:
        more = f" and {len(existing) - 1} more" if len(existing) > 1 else ""
        raise BadInput(f"already exists{more}; pass --force to overwrite", path=existing[0])


def split_names(text: str | None) -> list[str]:
    """'red_cup, blue_bowl' -> ['red_cup', 'blue_bowl'] (empties dropped, order kept, unique)."""
    if not text:
        return []
    seen: dict[str, None] = {}
    for part in text.replace(";", ",").split(","):
        part = part.strip()
        if part:
            seen.setdefault(part, None)
    return list(seen)
