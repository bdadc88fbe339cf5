"""`stagecraft ground PLAN --scene now.png`: find the plan's objects in 3D (targets.json)."""

from __future__ import annotations

from pathlib import Path

import typer

from stagecraft_cli.commands.common import ForceOpt, refuse_existing
from stagecraft_cli.errors import EXIT_PROBLEM, BadInput


def register(app: typer.Typer) -> None:
    @app.command("ground")
    def ground_cmd(
        plan: str = typer.Argument(..., help="plan.json from `stagecraft reason` ('-': stdin)."),
        scene: Path = typer.Option(..., "--scene", help="The scene: now.png (with its "
                                   "now.snapshot.json beside it) or now.snapshot.json."),
        detector: str = typer.Option("sim", "--detector", help="sim (the simulator's "
                                     "segmentation), vlm (boxes from a vision-language model) "
                                     "or sam3 (SAM 3, local checkpoint)."),
        model: str | None = typer.Option(None, "--model", help="vlm: a model spec "
                                         "(gemini:gemini-2.5-pro, openai-compat:URL#qwen3-vl); "
                                         "sam3: the local checkpoint folder."),
        camera: Path | None = typer.Option(None, "--camera", help="Calibration JSON "
                                           "(intrinsics, size, depth scale, base_T_camera); "
                                           "default: the snapshot's. See docs/ground.md."),
        depth: Path | None = typer.Option(None, "--depth", help="Aligned depth (16-bit PNG or "
                                          ".npy) when the scene has no snapshot file."),
        view: str | None = typer.Option(None, "--view", help="Snapshot camera to use "
                                        "(default: its main camera)."),
        output: str = typer.Option("targets.json", "-o", "--output",
                                   help="Where to write targets.json ('-': stdout)."),
        image: Path | None = typer.Option(None, "--image", help="Also write the annotated "
                                          "scene (boxes, masks, names, grasp points) here."),
        min_score: float = typer.Option(0.5, "--min-score", help="Candidates scoring below "
                                        "this are ignored; an object with none is not_found."),
        box_format: str | None = typer.Option(None, "--box-format", help="vlm: the model's box "
                                              "convention (yx1000, xy1000, xy1, sent_px, px); "
                                              "default: from the model name."),
        allow_other_scene: bool = typer.Option(False, "--allow-other-scene",
                                               help="Ground even if the plan was made for "
                                               "another scene (digest mismatch)."),
        force: bool = ForceOpt,
    ) -> None:
        """Find each object the plan removes: its mask, a grasp point and yaw in the robot's base
        frame, and its extent. Exit 0: all found; 1: some not found, ambiguous or without
        depth (targets.json still written, per-object status); 2: bad input."""
        from stagecraft_cli.ground.run import ground
        from stagecraft_cli.util.atomic import write_bytes, write_text
        from stagecraft_cli.util.console import err_console

        outs = [Path(output)] if output != "-" else []
        if image is not None:
            if image.suffix.lower() not in (".png", ".jpg", ".jpeg"):
                raise BadInput("--image must end in .png or .jpg", path=image)
            outs.append(image)
        refuse_existing(outs, force=force)
        result = ground(plan, scene, detector=detector, model=model, camera_file=camera,
                        depth_file=depth, view=view, min_score=min_score,
                        allow_other_scene=allow_other_scene, box_format=box_format)
        tg = result.targets
        if image is not None:
            import cv2

            from stagecraft_cli.ground.annotate import annotate

            ok, buf = cv2.imencode(image.suffix.lower(),
                                   cv2.cvtColor(annotate(result.rgb, result.annotations),
                                                cv2.COLOR_RGB2BGR))
            if not ok:
                raise BadInput("could not encode the annotated image", path=image)
            write_bytes(image, buf.tobytes())
        text = tg.dump_json()
        if output == "-":
            typer.echo(text, nl=False)
        else:
            write_text(output, text)
        for w in tg.warnings:
            err_console.print(f"[yellow]warning:[/] {w}", highlight=False, soft_wrap=True)
        if tg.inputs.scene_check.startswith(("not checked", "MISMATCH")):
            err_console.print(f"[yellow]warning:[/] scene {tg.inputs.scene_check}",
                              highlight=False, soft_wrap=True)
        for t in tg.objects:
            where = (f"({t.position[0]:+.3f}, {t.position[1]:+.3f}, {t.position[2]:+.3f}) m"
                     if t.position else "-")
            why = f"  {t.reason}" if t.reason and t.status != "found" else ""
            err_console.print(f"{t.name}: {t.status.value} {where}{why}", highlight=False,
                              soft_wrap=True)
        s = tg.summary
        err_console.print(f"{s.found} found, {s.not_found} not found, {s.ambiguous} ambiguous, "
                          f"{s.no_depth} without depth"
                          + (f"; wrote {output}" if output != "-" else ""), highlight=False)
        if not result.all_found:
            raise typer.Exit(EXIT_PROBLEM)
