"""SAM 3 without weights: argument handling, the missing-checkpoint error, post-processing of
outputs shaped like transformers' ``post_process_instance_segmentation``."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from test_ground_cli import OBJECTS, run, write_plan

from stagecraft_cli.errors import BadInput
from stagecraft_cli.ground.detectors import Query
from stagecraft_cli.ground.sam3 import Sam3Detector, candidates_from_results, check_checkpoint
from stagecraft_cli.ground.select import choose


def test_checkpoint_problems_are_one_line_bad_input(tmp_path):
    with pytest.raises(BadInput, match="needs --model PATH"):
        check_checkpoint(None)
    with pytest.raises(BadInput, match="not found.*never downloaded"):
        check_checkpoint(tmp_path / "sam3")
    with pytest.raises(BadInput, match="no config.json"):
        check_checkpoint(tmp_path)
    (tmp_path / "config.json").write_text("{}")
    with pytest.raises(BadInput, match="no weights"):
        check_checkpoint(tmp_path)
    (tmp_path / "model.safetensors").write_bytes(b"")
    assert check_checkpoint(tmp_path) == tmp_path


@pytest.mark.skipif(importlib.util.find_spec("transformers") is not None,
                    reason="transformers is installed")
def test_without_the_extra_the_error_says_how_to_install(tmp_path):
    (tmp_path / "config.json").write_text("{}")
    (tmp_path / "model.safetensors").write_bytes(b"")
    with pytest.raises(BadInput, match=r"stagecraft-cli\[sam3\]"):
        Sam3Detector(tmp_path)


def test_cli_missing_checkpoint_exits_2_with_one_line(scene, capsys):
    d, _, descr = scene
    plan = write_plan(d / "plan.json", d / "now.png", [("brown_box", descr["brown_box"])])
    code, _, err = run(["ground", str(plan), "--scene", str(d / "now.png"), "-o",
                        str(d / "t.json"), "--detector", "sam3", "--model",
                        str(d / "no-such-checkpoint")], capsys)
    assert code == 2 and "checkpoint not found" in err
    assert len(err.strip().splitlines()) == 1 and not (d / "t.json").exists()


def sam3_like(h, w):
    """Post-processed results for one image as transformers returns them (two instances)."""
    masks = np.zeros((2, h, w), bool)
    masks[0, 10:30, 10:40] = True
    masks[1, 50:70, 100:150] = True
    return {"masks": masks, "boxes": np.array([[10, 10, 40, 30], [100, 50, 150, 70]], float),
            "scores": np.array([0.91, 0.42])}


def test_post_processing_to_candidates_and_choice():
    q = Query("brown_box", "a brown cardboard box")
    cands = candidates_from_results(q, sam3_like(80, 160), (80, 160))
    assert [c.score for c in cands] == [0.91, 0.42]
    assert cands[0].box_xyxy == (10.0, 10.0, 40.0, 30.0) and cands[0].mask.sum() == 600
    assert cands[0].label == "a brown cardboard box"
    img = np.zeros((80, 160, 3), np.uint8)
    ch = choose(img, Query("brown_box"), cands, min_score=0.5)
    assert ch.status == "found" and ch.best.candidate.score == 0.91 and ch.below_threshold == 1
    # probabilities instead of booleans are thresholded at 0.5; no instance is fine
    probs = sam3_like(80, 160)
    probs["masks"] = probs["masks"] * 0.9
    assert candidates_from_results(q, probs, (80, 160))[1].mask.sum() == 1000
    empty = {"masks": np.zeros((0, 80, 160)), "boxes": np.zeros((0, 4)), "scores": np.zeros(0)}
    assert candidates_from_results(q, empty, (80, 160)) == []


def test_post_processing_rejects_inconsistent_outputs():
    q = Query("x")
    bad = sam3_like(80, 160)
    bad["scores"] = np.array([0.9])
    with pytest.raises(ValueError, match="disagree"):
        candidates_from_results(q, bad, (80, 160))
    with pytest.raises(ValueError, match="masks are 160x80"):
        candidates_from_results(q, sam3_like(80, 160), (240, 320))


@pytest.fixture
def scene(tmp_path):
    from stagecraft_cli.sim.workspace import Workspace

    with Workspace("red_cup", OBJECTS, seed=3) as ws:
        ws.snapshot(tmp_path / "now.png", width=320, height=240)
        descr = {n: ws.specs[n].description for n in ws.object_names}
    return tmp_path, None, descr
