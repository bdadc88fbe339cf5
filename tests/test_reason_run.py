"""`stagecraft reason` and `stagecraft audit` end to end on in-memory episodes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from stagecraft_cli.cli import main
from stagecraft_cli.episodes.model import Episode, Inventory, Label, Outcome, SourceRef

CUP = "red_cup"


class Frames:
    """Frame access: a 4:3 front image and a 4:3 wrist image whose colour encodes the episode."""

    def __init__(self, seed: int):
        self.seed = seed

    def frame(self, camera, index):
        h, w = (48, 64) if camera == "front" else (24, 32)
        img = np.zeros((h, w, 3), np.uint8)
        img[..., 0] = (self.seed * 16) % 256  # survives JPEG: id = round(red / 16)
        img[..., 1] = 100 if camera == "front" else 200
        return img

    def depth(self, camera, index):
        return None


def make_episode(i: int, objects: set[str] | None, outcome: Outcome | None,
                 recorded: Outcome | None = None) -> Episode:
    return Episode(id=str(i), task="pick the red cup", fps=10, length=5, cameras=["front", "wrist"],
                   source=SourceRef(format="test", path="mem"),
                   label=Label(outcome=outcome, source="human:test") if outcome else None,
                   recorded_outcome=recorded,
                   inventory=(Inventory.from_names(sorted(objects | {CUP}), source="sim")
                              if objects is not None else None),
                   access=Frames(i))


def weak_buffer() -> list[Episode]:
    eps, i = [], 0
    for objs, wins, losses in [(set(), 4, 1), ({"mug"}, 2, 3), ({"mug", "bowl"}, 0, 5)]:
        for k in range(wins + losses):
            eps.append(make_episode(i, objs, Outcome.success if k < wins else Outcome.failure))
            i += 1
    return eps


class FakeSet:
    def __init__(self, eps, path):
        self._eps = eps
        self.path = Path(path)
        self.format = "test"

    def episodes(self):
        return self._eps


@pytest.fixture
def dataset(tmp_path, monkeypatch):
    """A folder standing for the episodes; open_episodes returns what the test put in it."""
    folder = tmp_path / "episodes"
    folder.mkdir()
    (folder / "marker.txt").write_text("x")
    holder = {"eps": weak_buffer()}
    import stagecraft_cli.episodes as episodes_pkg

    monkeypatch.setattr(episodes_pkg, "open_episodes",
                        lambda path, **kw: FakeSet(holder["eps"], path))
    holder["path"] = folder
    return holder


def run(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return e.value.code, out, err


def write_snapshot(tmp_path, objects, task="pick the red cup"):
    import cv2

    from stagecraft_cli.episodes.snapshot import Snapshot, SnapshotCamera

    for cam, (h, w) in {"front": (48, 64), "wrist": (24, 32)}.items():
        cv2.imwrite(str(tmp_path / f"now.{cam}.rgb.png"), np.full((h, w, 3), 90, np.uint8))
    cv2.imwrite(str(tmp_path / "now.png"), np.full((48, 64, 3), 90, np.uint8))
    snap = Snapshot(tool_version="0.1.0", task=task, main_camera="front",
                    cameras={c: SnapshotCamera(rgb=f"now.{c}.rgb.png") for c in ("front", "wrist")},
                    inventory=Inventory.from_names(objects, source="sim"))
    (tmp_path / "now.snapshot.json").write_text(snap.model_dump_json(by_alias=True))
    return tmp_path / "now.png"


def test_solver_with_scene_objects_writes_an_auditable_plan(dataset, tmp_path, capsys):
    plan_path = tmp_path / "plan.json"
    code, out, err = run(["reason", dataset["path"], "--scene-objects", "red_cup,mug,plush",
                          "-o", plan_path], capsys)
    assert code == 0, err
    plan = json.loads(plan_path.read_text())
    assert plan["schema"] == {"name": "stagecraft.plan", "version": 1}
    assert plan["mode"] == "solver" and plan["rule"]["name"] == "paper"
    assert [r["name"] for r in plan["remove"]] == ["mug", "plush"]
    assert plan["remove"][1]["reason"] == "never seen in any episode"
    assert plan["remove"][0]["description"] == "mug"
    assert [(k["name"], k["task_relevant"]) for k in plan["keep"]] == [(CUP, True)]
    chosen = [r for r in plan["set_table"] if r["chosen"]]
    assert chosen[0]["objects"] == [CUP] and chosen[0]["rate"] == 0.8
    assert plan["inputs"][0]["role"] == "episodes" and plan["inputs"][0]["digest"]
    assert "remove" in err and "mug" in err  # human summary on stderr
    assert out == ""
    code, _, err = run(["audit", plan_path], capsys)
    assert code == 0, err
    # a hand-edited plan that keeps the mug is caught
    plan["remove"] = plan["remove"][1:]
    plan["keep"].append({"name": "mug", "task_relevant": False, "reason": "edited"})
    plan_path.write_text(json.dumps(plan))
    code, _, err = run(["audit", plan_path], capsys)
    assert code == 1 and "its table and rule remove" in err


def test_plan_to_stdout_and_stale_input_detected(dataset, tmp_path, capsys):
    code, out, _ = run(["reason", dataset["path"], "--scene-objects", "red_cup,mug", "-o", "-"],
                       capsys)
    assert code == 0
    plan = json.loads(out)
    assert [r["name"] for r in plan["remove"]] == ["mug"]
    p = tmp_path / "p.json"
    p.write_text(out)
    (dataset["path"] / "marker.txt").write_text("changed")
    code, _, err = run(["audit", p], capsys)
    assert code == 1 and "changed since the plan" in err


def test_scene_png_uses_snapshot_ground_truth_offline(dataset, tmp_path, capsys):
    png = write_snapshot(tmp_path, [CUP, "mug", "bowl"])
    code, _, err = run(["reason", dataset["path"], "--scene", png, "-o", tmp_path / "plan.json"],
                       capsys)
    assert code == 0, err
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert plan["scene"] == {"objects": ["bowl", "mug", CUP], "source": "snapshot"}
    assert {i["role"] for i in plan["inputs"]} == {"episodes", "scene-image", "scene-snapshot"}


def test_rule_options_reach_the_plan(dataset, tmp_path, capsys):
    dataset["eps"] = weak_buffer() + [make_episode(99, {"mug", "bowl", "plush"}, Outcome.success)]
    args = ["reason", dataset["path"], "--scene-objects", "red_cup,mug,bowl,plush", "-o", "-"]
    _, out, _ = run(args, capsys)
    assert json.loads(out)["remove"] == []  # one lucky success: the paper's rule keeps all
    _, out, _ = run(args + ["--min-episodes", "2"], capsys)
    plan = json.loads(out)
    assert [r["name"] for r in plan["remove"]] == ["bowl", "mug", "plush"]
    assert plan["rule"]["name"] == "modified" and plan["rule"]["min_episodes"] == 2
    _, out, _ = run(args + ["--ranking", "wilson-lower", "--task-objects", "red_cup,mug"], capsys)
    plan = json.loads(out)
    assert [r["name"] for r in plan["remove"]] == ["bowl", "plush"]
    assert plan["rule"]["task_relevant_source"] == "given"


def test_recorded_outcomes_are_used_when_unlabelled_with_a_warning(dataset, tmp_path, capsys):
    dataset["eps"] = [make_episode(int(e.id), set(e.inventory.names) - {CUP}, None,
                                   recorded=e.outcome) for e in weak_buffer()]
    code, out, err = run(["reason", dataset["path"], "--scene-objects", "red_cup,mug", "-o", "-"],
                         capsys)
    assert code == 0
    assert "outcome recorded in the data" in " ".join(json.loads(out)["warnings"])


@pytest.mark.parametrize("case,message", [
    ("no-labels", "has a success/failure label"),
    ("no-success", "succeeded"),
    ("no-inventory", "have no object inventory (3, 4); add one with `stagecraft label --objects`"),
    ("bad-image", "image is unreadable"),
    ("bad-model", "unknown model spec"),
    ("no-key", "needs an API key: set OPENAI_API_KEY"),
    ("no-scene", "no new scene"),
    ("png-without-truth", "no snapshot ground truth"),
])
def test_bad_input_is_one_line_exit_2_and_no_plan(case, message, dataset, tmp_path, capsys,
                                                  monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    args = ["reason", dataset["path"], "--scene-objects", "red_cup,mug"]
    if case == "no-labels":
        dataset["eps"] = [make_episode(i, set(), None) for i in range(3)]
    elif case == "no-success":
        dataset["eps"] = [make_episode(i, set(), Outcome.failure) for i in range(3)]
    elif case == "no-inventory":
        dataset["eps"] = weak_buffer()
        for i in (3, 4):
            dataset["eps"][i].inventory = None
    elif case == "bad-image":
        (tmp_path / "now.png").write_bytes(b"not a png")
        args = ["reason", dataset["path"], "--scene", tmp_path / "now.png"]
    elif case == "bad-model":
        args += ["--model", "bogus:thing"]
    elif case == "no-key":
        args += ["--model", "openai:gpt-5.2"]
    elif case == "no-scene":
        args = ["reason", dataset["path"]]
    elif case == "png-without-truth":
        import cv2

        cv2.imwrite(str(tmp_path / "now.png"), np.zeros((8, 8, 3), np.uint8))
        args = ["reason", dataset["path"], "--scene", tmp_path / "now.png"]
    plan_path = tmp_path / "plan.json"
    code, out, err = run(args + ["-o", plan_path], capsys)
    assert code == 2
    assert message in err and err.count("\n") == 1, err
    assert not plan_path.exists()


REFERENCE_OK = {"policy execution analysis": {
    "object_list": "[red_cup], [mug], [plush]",
    "unique_environment_categories": "< red_cup >, < red_cup, mug >",
    "success_rates": "80%, 40%",
    "new_initial_state_image_environment_category": "< red_cup, mug, plush >",
    "deduced_actions": "@remove([mug]), @remove(plush)",
    "rationale": "Only the cup alone reaches the best rate."}}


def test_audit_reads_reference_answers(tmp_path, capsys):
    good = tmp_path / "good.json"
    good.write_text(json.dumps(REFERENCE_OK))
    code, out, err = run(["audit", good, "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)[0]["detail"]["rule_remove"] == ["mug", "plush"]
    bad = json.loads(json.dumps(REFERENCE_OK))
    inner = bad["policy execution analysis"]
    inner["deduced_actions"] = "@remove(plush), @remove(red_cup), @remove(toaster)"
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    code, out, err = run(["audit", tmp_path / "bad.json", "--json"], capsys)
    assert code == 1
    kinds = {p["kind"] for p in json.loads(out)[0]["problems"]}
    assert kinds == {"not-in-scene", "prompt-following", "task-relevant-removed"}
    (tmp_path / "junk.json").write_text('{"hello": 1}')
    code, _, err = run(["audit", tmp_path / "junk.json"], capsys)
    assert code == 2 and "neither" in err
