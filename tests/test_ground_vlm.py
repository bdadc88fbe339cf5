"""The vlm detector over a real socket: each model's box convention, converted to original pixels,
then masks from depth inside the box. Uses the providers' local test server."""

from __future__ import annotations

import base64
import json
import math

import cv2
import numpy as np
import pytest
from test_ground_cli import OBJECTS, run, write_plan
from test_models_providers import FakeServer, compat_ok, gemini_ok

from stagecraft_cli.ground.boxes import default_box_format, sent_size_for, to_original_pixels
from stagecraft_cli.ground.detectors import Query
from stagecraft_cli.ground.masks import mask_box, mask_from_box_depth
from stagecraft_cli.ground.targets import Targets
from stagecraft_cli.ground.vlm import VlmDetector, parse_answer
from stagecraft_cli.models import make_provider

W, H = 640, 480
TRUE = (100.0, 60.0, 300.0, 420.0)  # x1, y1, x2, y2 in original pixels


@pytest.fixture
def server(monkeypatch):
    monkeypatch.setenv("GEMINI_API_KEY", "test-key")
    s = FakeServer()
    yield s
    s.close()


def encode(fmt: str, box, sent) -> list[float]:
    """What a model answering in ``fmt`` would say for ``box`` (original pixels)."""
    x1, y1, x2, y2 = box
    sx, sy = sent[0] / W, sent[1] / H
    return {"yx1000": [y1 / H * 1000, x1 / W * 1000, y2 / H * 1000, x2 / W * 1000],
            "xy1000": [x1 / W * 1000, y1 / H * 1000, x2 / W * 1000, y2 / H * 1000],
            "xy1": [x1 / W, y1 / H, x2 / W, y2 / H],
            "sent_px": [x1 * sx, y1 * sy, x2 * sx, y2 * sy],
            "px": [x1 * sx, y1 * sy, x2 * sx, y2 * sy]}[fmt]


@pytest.mark.parametrize("fmt", ["yx1000", "xy1000", "xy1", "sent_px", "px"])
def test_every_convention_maps_back_to_original_pixels(fmt):
    sent = sent_size_for((W, H), 512, fmt)
    got = to_original_pixels(encode(fmt, TRUE, sent), fmt, (W, H), sent)
    assert np.allclose(got, TRUE, atol=1e-6)


def test_sent_sizes_keep_aspect_and_qwen25_gets_its_patch_grid():
    assert sent_size_for((640, 480), 1024, "yx1000") == (640, 480)
    assert sent_size_for((1920, 1080), 1024, "xy1000") == (1024, 576)
    w, h = sent_size_for((1920, 1080), 1024, "sent_px")
    assert w % 28 == 0 and h % 28 == 0 and max(w, h) <= 1024
    assert abs(w / h - 1920 / 1080) < 0.06


def test_default_formats_from_model_names():
    assert default_box_format("gemini", "gemini-2.5-pro") == "yx1000"
    assert default_box_format("openai-compat", "Qwen/Qwen2.5-VL-7B-Instruct") == "sent_px"
    assert default_box_format("openai-compat", "qwen3-vl") == "xy1000"
    assert default_box_format("openai-compat", "moondream2") == "xy1"
    assert default_box_format("openai", "gpt-5.2") == "px"


def test_malformed_boxes_and_unasked_names_are_reported_not_used():
    q = [Query("red_cup", "a red cup")]
    data = {"objects": [{"name": "red_cup", "box": [1, 2, 3], "confidence": 0.9},
                        {"name": "blue_bowl", "box": [0, 0, 10, 10], "confidence": 0.9},
                        {"name": "red_cup", "box": [5, 5, 5, 5], "confidence": 0.9},
                        {"name": "red_cup", "box": [10, 20, 110, 220], "confidence": 0.7}]}
    cands, warnings = parse_answer(data, q, "px", (W, H), (W, H))
    assert len(cands) == 1 and cands[0].box_xyxy == (10.0, 20.0, 110.0, 220.0)
    assert cands[0].score == 0.7 and len(warnings) == 3


CASES = [  # provider kind, model, expected default format
    ("gemini", "gemini-2.5-pro", "yx1000"),
    ("openai-compat", "qwen3-vl", "xy1000"),
    ("openai-compat", "qwen2.5-vl-7b", "sent_px"),
    ("openai-compat", "moondream2", "xy1"),
]


@pytest.mark.parametrize("kind,model,fmt", CASES)
def test_boxes_from_each_provider_over_a_socket(kind, model, fmt, server):
    spec = (f"gemini:{model}" if kind == "gemini"
            else f"openai-compat:{server.url}/v1#{model}")
    provider = make_provider(spec, base_url=server.url if kind == "gemini" else None,
                             timeout_s=5, backoff_s=0.01, sleep=lambda s: None)
    det = VlmDetector(provider, max_side=512)
    assert det.box_format == fmt
    sent = sent_size_for((W, H), 512, fmt)
    answer = {"objects": [{"name": "red_cup", "box": encode(fmt, TRUE, sent),
                           "confidence": 0.8, "label": "red cup"}]}
    text = json.dumps(answer)
    server.script.append((200, {}, gemini_ok(text) if kind == "gemini" else compat_ok(text)))
    image = np.zeros((H, W, 3), np.uint8)
    cands = det.detect(image, [Query("red_cup", "a red plastic cup")])
    assert len(cands) == 1
    assert np.allclose(cands[0].box_xyxy, TRUE, atol=1e-6)
    assert cands[0].mask is None and cands[0].score == 0.8
    # the image really went out at the size the prompt states
    body = server.requests[0]["json"]
    if kind == "gemini":
        parts = body["contents"][0]["parts"]
        b64 = next(p["inlineData"]["data"] for p in parts if "inlineData" in p)
        prompt = next(p["text"] for p in parts if "text" in p)
    else:
        content = body["messages"][-1]["content"]
        b64 = next(c["image_url"]["url"] for c in content
                   if c["type"] == "image_url").split(",", 1)[1]
        prompt = next(c["text"] for c in content if c["type"] == "text")
    img = cv2.imdecode(np.frombuffer(base64.b64decode(b64), np.uint8), cv2.IMREAD_COLOR)
    assert (img.shape[1], img.shape[0]) == sent
    assert f"{sent[0]} x {sent[1]} pixels" in prompt and "red_cup: a red plastic cup" in prompt


def test_mask_from_depth_inside_a_box_finds_the_object_not_the_table():
    from test_geometry import table_scene

    K, base_T_camera, depth = table_scene(w=200, h=150)
    truth = np.zeros(depth.shape, bool)
    truth[60:100, 80:120] = True
    depth = depth.copy()
    depth[truth] -= 0.05  # a block standing up from the table, toward the camera
    box = (70.0, 50.0, 130.0, 110.0)  # a loose box: table pixels inside it too
    mask, how = mask_from_box_depth(depth, box, K, base_T_camera)
    assert how == "depth-above-plane"
    iou = (mask & truth).sum() / (mask | truth).sum()
    assert iou > 0.9
    assert mask_box(mask) is not None


def test_vlm_end_to_end_grounds_sim_objects_from_boxes(scene, server, capsys):
    """Boxes only (from the snapshot's own segmentation, in Qwen3-VL's convention): the masks
    are rebuilt from depth and the grasp points land near the true positions."""
    d, truth, descr = scene
    snap = json.loads((d / "now.snapshot.json").read_text())
    seg = cv2.imread(str(d / "now.front.seg.png"), cv2.IMREAD_UNCHANGED)
    h, w = seg.shape
    objs = []
    for sid, name in snap["segmentation"].items():
        if name in OBJECTS:
            x1, y1, x2, y2 = mask_box(seg == int(sid))
            objs.append({"name": name, "box": [x1 / w * 1000, y1 / h * 1000, x2 / w * 1000,
                                               y2 / h * 1000],
                         "confidence": 0.9, "label": name})
    server.script.append((200, {}, compat_ok(json.dumps({"objects": objs}))))
    plan = write_plan(d / "plan.json", d / "now.png", [(n, descr[n]) for n in OBJECTS])
    code, _, err = run(["ground", str(plan), "--scene", str(d / "now.png"), "-o",
                        str(d / "t.json"), "--detector", "vlm", "--model",
                        f"openai-compat:{server.url}/v1#qwen3-vl"], capsys)
    assert code == 0, err
    tg = Targets.model_validate_json((d / "t.json").read_text())
    assert tg.detector["box_format"] == "xy1000"
    for t in tg.objects:
        assert t.status == "found" and t.mask_source.startswith("depth")
        assert math.dist(t.position[:2], truth[t.name][:2]) < 0.025, t.name


@pytest.fixture
def scene(tmp_path):
    from stagecraft_cli.sim.workspace import Workspace

    with Workspace("red_cup", OBJECTS, seed=3) as ws:
        ws.snapshot(tmp_path / "now.png", width=320, height=240)
        truth = {n: ws.object_pose(n).position for n in ws.object_names}
        descr = {n: ws.specs[n].description for n in ws.object_names}
    return tmp_path, truth, descr
