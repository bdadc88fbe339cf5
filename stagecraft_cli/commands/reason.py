"""`stagecraft reason`: decide which objects to remove from a new scene (plan.json)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

HELP = """Decide which objects to remove from a new scene before the policy runs (plan.json).

Modes: [bold]solver[/] (default) applies the object-set rule exactly to the episodes'
inventories; [bold]vlm[/] is the paper's single model call (audited by the solver);
[bold]naive[/] is the paper's ablation prompt, for comparison.

Exit codes: 0 plan written; 1 plan written but its audit found a prompt-following failure,
or the model call failed; 2 bad input (nothing written)."""


def register(app: typer.Typer) -> None:
    @app.command("reason", help=HELP)
    def reason_cmd(
        episodes: Path = typer.Argument(None, help="episodes: a LeRobot dataset folder or MCAP "
                                        "episodes", show_default=False),
        scene: str = typer.Option(None, "--scene", help="the new scene: now.png (with its "
                                  "now.snapshot.json beside it, if any) or a snapshot JSON"),
        scene_objects: str = typer.Option(None, "--scene-objects",
                                          help="the new scene's objects, comma-separated"),
        mode: str = typer.Option("solver", "--mode", help="solver | vlm | naive"),
        model: str = typer.Option(None, "--model", help="e.g. gemini:gemini-2.5-pro, "
                                  "openai:gpt-5.2, anthropic:MODEL, openai-compat:URL#MODEL"),
        output: str = typer.Option("plan.json", "-o", "--output", help="plan file, or - for "
                                   "stdout"),
        min_episodes: int = typer.Option(1, "--min-episodes", min=1, help="object sets seen "
                                         "fewer times cannot be a best set (paper: 1)"),
        ranking: str = typer.Option("rate", "--ranking", help="rate (paper) | wilson-lower"),
        tolerance: float = typer.Option(0.0, "--tolerance", min=0.0, max=1.0,
                                        help="sets this close to the best score also count "
                                        "as best (paper: 0)"),
        fallback: str = typer.Option("most-shared", "--fallback",
                                     help="when no best set fits the scene: most-shared | "
                                     "refuse"),
        task_objects: str = typer.Option(None, "--task-objects", help="override the "
                                         "task-relevant objects (never removed); '' for none"),
        scene_source: str = typer.Option("auto", "--scene-source", help="auto | snapshot | "
                                         "model: where the scene's objects come from"),
        cameras: str = typer.Option(None, "--cameras", help="cameras to show, comma-separated "
                                    "(default: all of an episode's, side by side)"),
        cache_dir: Path = typer.Option(Path(".cache/stagecraft/inventory"), "--cache-dir",
                                       help="model answers cached by image digest"),
        seed: int = typer.Option(0, "--seed", help="shuffle seed of the vlm buffer order"),
        max_buffer: int = typer.Option(None, "--max-buffer", min=1,
                                       help="vlm/naive: at most this many episodes (balanced)"),
        max_side: int = typer.Option(None, "--max-side", min=64, help="longest image side sent"),
        log_requests: Path = typer.Option(None, "--log-requests", help="append every model "
                                          "request and response (secrets redacted) to this "
                                          "JSONL file"),
        timeout: float = typer.Option(180.0, "--timeout", help="seconds per model request"),
        schema: bool = typer.Option(False, "--schema", help="print the plan JSON Schema, exit"),
    ) -> None:
        from stagecraft_cli.errors import BadInput
        from stagecraft_cli.reason.plan import plan_json_schema

        if schema:
            sys.stdout.write(json.dumps(plan_json_schema(), indent=2) + "\n")
            return
        if episodes is None:
            raise BadInput("give the episodes to reason from: stagecraft reason EPISODES "
                           "--scene now.png")
        from stagecraft_cli.episodes import open_episodes
        from stagecraft_cli.models import make_provider
        from stagecraft_cli.reason import sets
        from stagecraft_cli.reason.plan import PlanInput
        from stagecraft_cli.reason.run import ReasonOptions, load_scene, reason
        from stagecraft_cli.reason.summary import print_summary
        from stagecraft_cli.util.atomic import write_json
        from stagecraft_cli.util.console import err_console
        from stagecraft_cli.util.digest import file_digest, files_digest

        try:
            rule = sets.Rule(ranking=sets.Ranking(ranking), min_episodes=min_episodes,
                             tolerance=tolerance, fallback=sets.Fallback(fallback))
        except ValueError as e:
            raise BadInput(f"bad option: {e}") from None
        if mode not in ("solver", "vlm", "naive"):
            raise BadInput(f"--mode {mode!r}: use solver, vlm or naive")
        if scene_source not in ("auto", "snapshot", "model"):
            raise BadInput(f"--scene-source {scene_source!r}: use auto, snapshot or model")
        provider = make_provider(model, timeout_s=timeout, log_path=log_requests) if model \
            else None
        cams = [c.strip() for c in cameras.split(",") if c.strip()] if cameras else None
        scene_in = load_scene(scene, scene_objects, cams)
        es = open_episodes(episodes)
        eps = es.episodes()
        root = Path(episodes)
        files = sorted(x for x in root.rglob("*") if x.is_file()) if root.is_dir() else [root]
        inputs = [PlanInput(role="episodes", path=str(root), digest=(
            files_digest(files) if root.is_dir() else file_digest(root)))]
        opts = ReasonOptions(
            mode=mode, rule=rule, scene_source=scene_source, cameras=cams, seed=seed,
            task_relevant=None if task_objects is None else
            [n.strip() for n in task_objects.split(",") if n.strip()],
            cache_dir=cache_dir, max_buffer=max_buffer, max_side=max_side)
        if err_console.is_terminal:
            with err_console.status("reasoning", spinner="dots"):
                plan = reason(eps, scene_in, opts, model=provider, inputs=inputs)
        else:
            plan = reason(eps, scene_in, opts, model=provider, inputs=inputs)
        doc = plan.to_json()
        if output == "-":
            sys.stdout.write(json.dumps(doc, indent=2, ensure_ascii=False) + "\n")
        else:
            write_json(output, doc)
        print_summary(plan, None if output == "-" else output)
        if plan.audit is not None and not plan.audit.agrees:
            raise typer.Exit(1)
