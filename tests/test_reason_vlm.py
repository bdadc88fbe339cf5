"""Model-backed reasoning over a real socket: inventory mode with its cache, the paper's single
call (vlm) with its audit, and the naive prompt."""

from __future__ import annotations

import base64
import json

import cv2
import numpy as np
import pytest
from test_models_providers import FakeServer, compat_ok
from test_reason_run import CUP, dataset, run, weak_buffer, write_snapshot  # noqa: F401

from stagecraft_cli.episodes.model import Outcome


@pytest.fixture
def server():
    s = FakeServer()
    yield s
    s.close()


def model(server):
    return f"openai-compat:{server.url}/v1#qwen3-vl"


def inventory_reply(names):
    return (200, {}, compat_ok(json.dumps({"objects": [
        {"name": n, "description": f"a {n.replace('_', ' ')}"} for n in names]})))


def images_of(req):
    out = []
    for part in req["json"]["messages"][-1]["content"]:
        if part["type"] == "image_url":
            data = base64.b64decode(part["image_url"]["url"].split(",", 1)[1])
            out.append(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR))
    return out


def texts_of(req):
    return [p["text"] for p in req["json"]["messages"][-1]["content"] if p["type"] == "text"]


def test_inventory_mode_asks_once_per_image_and_caches(dataset, server, tmp_path, capsys):  # noqa: F811
    eps = weak_buffer()[:4]  # inventories come from the model: 3 successes, 1 failure
    for e in eps:
        e.inventory = None
    eps[3].label = eps[3].label.model_copy(update={"outcome": Outcome.failure})
    dataset["eps"] = eps
    server.script = [inventory_reply([CUP])] * 3 + [inventory_reply([CUP, "Green Mug"])] + [
        inventory_reply([CUP, "green_mug", "[plush_toy]"])]
    png = write_snapshot(tmp_path, [CUP, "mug"])
    args = ["reason", dataset["path"], "--scene", png, "--model", model(server),
            "--scene-source", "model", "--cache-dir", tmp_path / "cache", "-o", "-"]
    code, out, err = run(args, capsys)
    assert code == 0, err
    plan = json.loads(out)
    assert plan["inventory_source"] == f"model:openai-compat:{server.url}/v1#qwen3-vl"
    assert plan["scene"]["source"].startswith("model:")
    assert [r["name"] for r in plan["remove"]] == ["green_mug", "plush_toy"]
    assert plan["remove"][0]["description"] == "a green mug"
    assert plan["usage"]["requests"] == 5 and plan["usage"]["images_sent"] == 5
    assert len(server.requests) == 5
    # front + wrist side by side at a common height: 64x48 and (32x24 -> 64x48) = 128x48
    img = images_of(server.requests[0])[0]
    assert img.shape[:2] == (48, 128)
    # the vocabulary so far travels with later queries
    assert "red_cup" in " ".join(texts_of(server.requests[1]))
    # a second run sends nothing: every image is answered from the cache
    code, out, err = run(args, capsys)
    assert code == 0 and len(server.requests) == 5
    assert json.loads(out)["usage"]["cache_hits"] == 5


def stagecraft_answer(labels, actions, scene=(CUP, "mug", "plush"), rate_fix=None):
    """A correct-format answer built from the request's labels (v1..): episodes whose frame
    colour says which inventory they have."""
    cats = {}
    for v, objs, ok in labels:
        cats.setdefault(tuple(sorted(objs)), []).append((v, ok))
    categories = []
    for objs, members in cats.items():
        rate = sum(ok for _, ok in members) / len(members)
        if rate_fix and objs in rate_fix:
            rate = rate_fix[objs]
        categories.append({"objects": list(objs), "episodes": [v for v, _ in members],
                           "success_rate": rate})
    return {"policy_execution_analysis": {
        "object_list": sorted({o for _, objs, _ in labels for o in objs} | set(scene)),
        "episodes": [{"id": v, "objects": sorted(objs)} for v, objs, _ in labels],
        "unique_environment_categories": categories,
        "new_initial_state_image_environment_category": list(scene),
        "deduced_actions": [{"action": "remove", "object": a, "description": f"the {a}"}
                            for a in actions],
        "rationale": "counted"}}


def buffer_labels(req, eps):
    """Recover (v, objects, success) from the request: frame red channel = episode id."""
    by_id = {int(e.id): e for e in eps}
    texts = [t for t in texts_of(req) if t.startswith("v")]
    imgs = images_of(req)[:-1]
    out = []
    for t, img in zip(texts, imgs, strict=True):
        v, label = t.split(": ")
        e = by_id[round(int(img[0, 0, 2]) / 16)]  # BGR: red is channel 2
        assert label == ("SUCCESS" if e.outcome is Outcome.success else "FAILURE")
        out.append((v, sorted(e.inventory.names), label == "SUCCESS"))
    return out


class Answering(FakeServer):
    """Builds the vlm answer from the request it receives."""

    def __init__(self, eps, make):
        super().__init__()
        self.eps, self.make = eps, make
        orig = self.httpd.RequestHandlerClass.do_POST
        server = self

        def do_post(handler):
            n = int(handler.headers.get("content-length", 0))
            raw = handler.rfile.read(n)
            req = {"json": json.loads(raw), "path": handler.path}
            answer = server.make(buffer_labels(req, server.eps))
            server.script = [(200, {}, compat_ok("Sure.\n" + json.dumps(answer)))]
            handler.rfile = __import__("io").BytesIO(raw)
            orig(handler)

        self.httpd.RequestHandlerClass.do_POST = do_post


@pytest.mark.parametrize("answer,code,problem", [
    (lambda labels: stagecraft_answer(labels, ["mug", "plush"]), 0, None),
    (lambda labels: stagecraft_answer(labels, ["plush"]), 1, "prompt-following"),
    (lambda labels: stagecraft_answer(labels, ["mug", "plush", "toaster"]), 1, "not-in-scene"),
    (lambda labels: stagecraft_answer(labels, ["mug", "plush"],
                                      rate_fix={(CUP,): 1.0}), 1, "rate-arithmetic"),
])
def test_vlm_mode_single_call_is_audited(answer, code, problem, dataset, tmp_path, capsys):  # noqa: F811
    eps = dataset["eps"]
    srv = Answering(eps, answer)
    try:
        png = write_snapshot(tmp_path, [CUP, "mug", "plush"])
        plan_path = tmp_path / "plan.json"
        rc, _, err = run(["reason", dataset["path"], "--scene", png, "--mode", "vlm", "--model",
                          model(srv), "-o", plan_path, "--seed", "3"], capsys)
        assert rc == code, err
        plan = json.loads(plan_path.read_text())
        req = srv.requests[0]
    finally:
        srv.close()
    assert len(images_of(req)) == len(eps) + 1
    outcomes = [b["outcome"] for b in plan["buffer"]]
    assert outcomes != sorted(outcomes, reverse=True)  # not all successes first
    assert [b["label"] for b in plan["buffer"]] == [f"v{i}" for i in range(1, len(eps) + 1)]
    assert plan["audit"]["agrees"] is (problem is None)
    if problem:
        assert problem in {p["kind"] for p in plan["audit"]["problems"]}
        assert "prompt-following failure" in " ".join(plan["warnings"])
    assert "toaster" not in [r["name"] for r in plan["remove"]]
    assert plan["prompt"] == "reason_stagecraft" and plan["prompt_digest"].startswith("sha256:")
    # the audit command re-finds the same problems offline from the stored answer
    rc2, _, _ = run(["audit", plan_path], capsys)
    assert rc2 == (0 if problem is None else 1)


def test_vlm_order_is_seeded_and_balanced():
    from stagecraft_cli.reason.run import balanced_order

    eps = weak_buffer()  # 6 successes, 9 failures
    a = [e.id for e in balanced_order(eps, seed=1)]
    assert a == [e.id for e in balanced_order(eps, seed=1)]
    assert a != [e.id for e in balanced_order(eps, seed=2)]
    wins = [e.outcome is Outcome.success for e in balanced_order(eps, seed=1)]
    for k in range(1, len(wins) + 1):  # every prefix holds about its share of successes
        assert abs(sum(wins[:k]) - k * 6 / 15) <= 1
    assert len(balanced_order(eps, seed=1, limit=5)) == 5


def test_naive_mode_keeps_only_scene_objects(dataset, server, tmp_path, capsys):  # noqa: F811
    answer = {"policy execution analysis": {"object_list": [CUP, "mug"],
              "new_initial_state_image_environment_category": [CUP, "mug"],
              "deduced_actions": [{"action": "remove", "object": "[mug]", "description": "mug"},
                                  {"action": "remove", "object": "ghost", "description": "?"}],
              "rationale": "fewest"}}
    server.script = [(200, {}, compat_ok("```json\n" + json.dumps(answer) + "\n```"))]
    png = write_snapshot(tmp_path, [CUP, "mug"])
    code, out, err = run(["reason", dataset["path"], "--scene", png, "--mode", "naive",
                          "--model", model(server), "-o", "-"], capsys)
    assert code == 0, err
    plan = json.loads(out)
    assert [r["name"] for r in plan["remove"]] == ["mug"]
    assert any("ghost" in w for w in plan["warnings"])
    assert "Decide which objects" in " ".join(texts_of(server.requests[0]))


def test_vlm_mode_respects_the_provider_image_limit(dataset, tmp_path, capsys, monkeypatch):  # noqa: F811
    monkeypatch.setenv("ANTHROPIC_API_KEY", "k")
    dataset["eps"] = weak_buffer() * 7  # 105 episodes + the scene > 100 images
    png = write_snapshot(tmp_path, [CUP])
    code, _, err = run(["reason", dataset["path"], "--scene", png, "--mode", "vlm",
                        "--model", "anthropic:claude-x", "-o", tmp_path / "p.json"], capsys)
    assert code == 2 and "at most 100 images" in err
