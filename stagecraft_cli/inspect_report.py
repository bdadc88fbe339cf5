"""What `inspect` shows: the episode table, first-frame PNGs and a captioned contact sheet."""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from stagecraft_cli.episodes.model import Episode, Outcome
from stagecraft_cli.util.atomic import write_bytes

OUTCOME_STYLE = {Outcome.success: "green", Outcome.failure: "red", Outcome.unknown: "dim"}
OUTCOME_BGR = {Outcome.success: (60, 170, 60), Outcome.failure: (50, 50, 210),
               Outcome.unknown: (140, 140, 140)}


def label_text(e: Episode) -> str:
    if e.label is None:
        rec = f" (data: {e.recorded_outcome.value})" if e.recorded_outcome else ""
        return "unlabelled" + rec
    return f"{e.label.outcome.value} ({e.label.source})"


def episode_table(eset, episodes: list[Episode], console: Console | None = None) -> None:
    console = console or Console()
    table = Table(title=f"{len(episodes)} episodes in {eset.path} ({eset.format})",
                  title_justify="left")
    for col in ("id", "frames", "cameras", "label", "objects", "source"):
        table.add_column(col, overflow="fold")
    for e in episodes:
        style = OUTCOME_STYLE[e.outcome]
        objects = ", ".join(sorted(e.inventory.names)) if e.inventory else "-"
        source = Path(e.source.files[0]).name if e.source.files else Path(e.source.path).name
        cams = ", ".join(c + ("+d" if c in e.depth_cameras else "") for c in e.cameras) or "-"
        table.add_row(e.id, str(e.length), cams, f"[{style}]{label_text(e)}[/]", objects, source)
    console.print(table)
    if eset.skipped:
        console.print(f"[yellow]{len(eset.skipped)} episode(s) skipped[/] (see warnings above)")


def _png(rgb: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _first_frames(eset, episodes: list[Episode], cameras: list[str] | None):
    wanted = {e.id for e in episodes}
    for eid, cam, rgb in eset.first_frames(cameras or None):
        if eid in wanted:
            yield eid, cam, rgb


def export_frames(eset, episodes: list[Episode], out_dir: Path,
                  cameras: list[str] | None = None) -> int:
    out_dir.mkdir(parents=True, exist_ok=True)
    n = 0
    for eid, cam, rgb in _first_frames(eset, episodes, cameras):
        write_bytes(out_dir / f"{eid}_{cam}.png", _png(rgb))
        n += 1
    return n


def _fit_height(img: np.ndarray, h: int) -> np.ndarray:
    import cv2

    w = max(1, round(img.shape[1] * h / img.shape[0]))
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)


def _wrap(text: str, width: int) -> list[str]:
    lines, cur = [], ""
    for word in text.split(" "):
        if cur and len(cur) + 1 + len(word) > width:
            lines.append(cur)
            cur = word
        else:
            cur = f"{cur} {word}" if cur else word
    if cur:
        lines.append(cur)
    return lines


def render_sheet(tiles: list[tuple[np.ndarray, list[str], Outcome]], *, tile_h: int = 160,
                 max_cols: int = 6) -> np.ndarray:
    """Grid of images (RGB), each captioned underneath; a coloured bar shows the outcome."""
    import cv2

    if not tiles:
        raise ValueError("no tiles")
    imgs = [_fit_height(img, tile_h) for img, _, _ in tiles]
    tile_w = max(i.shape[1] for i in imgs)
    font, scale, line_h = cv2.FONT_HERSHEY_SIMPLEX, 0.42, 15
    chars = max(10, int(tile_w / 7.5))
    captions = [sum((_wrap(line, chars) for line in lines), []) for _, lines, _ in tiles]
    cap_lines = max(len(c) for c in captions)
    cell_h, cell_w = tile_h + 6 + cap_lines * line_h + 8, tile_w + 8
    cols = min(max_cols, math.ceil(math.sqrt(len(tiles))) or 1)
    rows = math.ceil(len(tiles) / cols)
    sheet = np.full((rows * cell_h, cols * cell_w, 3), 255, np.uint8)  # BGR, white
    for k, (img, caption, (_, _, outcome)) in enumerate(zip(imgs, captions, tiles, strict=True)):
        r, c = divmod(k, cols)
        y0, x0 = r * cell_h + 4, c * cell_w + 4
        sheet[y0:y0 + tile_h, x0:x0 + img.shape[1]] = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        sheet[y0 + tile_h:y0 + tile_h + 4, x0:x0 + tile_w] = OUTCOME_BGR[outcome]
        for i, line in enumerate(caption):
            y = y0 + tile_h + 6 + (i + 1) * line_h - 3
            cv2.putText(sheet, line, (x0, y), font, scale, (20, 20, 20), 1, cv2.LINE_AA)
    return cv2.cvtColor(sheet, cv2.COLOR_BGR2RGB)


def contact_sheet(eset, episodes: list[Episode], out: Path,
                  cameras: list[str] | None = None) -> None:
    """One image: per episode its cameras' first frames side by side, captioned."""
    by_ep: dict[str, list[np.ndarray]] = defaultdict(list)
    for eid, _cam, rgb in _first_frames(eset, episodes, cameras):
        by_ep[eid].append(rgb)
    tiles = []
    for e in episodes:
        frames = by_ep.get(e.id)
        if not frames:
            continue
        h = max(f.shape[0] for f in frames)
        row = np.concatenate([_fit_height(f, h) for f in frames], axis=1)
        objects = ", ".join(sorted(e.inventory.names)) if e.inventory else "objects: ?"
        tiles.append((row, [f"{e.id}  {e.outcome.value.upper()}", objects], e.outcome))
    if not tiles:
        from stagecraft_cli.errors import BadInput

        raise BadInput("no episode has a camera frame to put on a contact sheet", path=eset.path)
    write_bytes(out, _png(render_sheet(tiles)))
