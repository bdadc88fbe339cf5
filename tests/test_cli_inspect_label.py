"""`stagecraft inspect` and `stagecraft label` end to end, on datasets our writers make
(LeRobot v3 and MCAP), through the real CLI entry point."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from stagecraft_cli.cli import main
from stagecraft_cli.episodes import open_episodes
from stagecraft_cli.episodes.model import Inventory, Outcome
from stagecraft_cli.episodes.recording import EpisodeRecording

OUTCOMES = [Outcome.success, Outcome.failure, Outcome.success]
OBJECTS = [["red_cup", "bowl"], ["red_cup", "bowl", "orange_cup"], ["red_cup", "bowl", "bottle"]]


def _recording(i: int, T: int = 5) -> EpisodeRecording:
    rng = np.random.default_rng(i)
    front = [np.full((48, 64, 3), (40 * i, 120, 200), np.uint8) for _ in range(T)]
    front[-1] = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)  # last frame differs
    wrist = [np.full((48, 64, 3), (200, 30 * i, 60), np.uint8) for _ in range(T)]
    return EpisodeRecording(
        id=str(i), task="pick the red cup", fps=10.0, images={"front": front, "wrist": wrist},
        state=np.zeros((T, 8), np.float32), action=np.zeros((T, 8), np.float32),
        state_names=[f"q{k}" for k in range(8)], action_names=[f"a{k}" for k in range(8)],
        outcome=OUTCOMES[i], outcome_source="sim",
        inventory=Inventory.from_names(OBJECTS[i], source="sim"))


@pytest.fixture(params=["lerobot", "mcap"])
def dataset(request, tmp_path):
    root = tmp_path / "episodes"
    if request.param == "lerobot":
        from stagecraft_cli.episodes.lerobot_write import LeRobotV3Writer

        writer = LeRobotV3Writer(root, fps=10)
    else:
        from stagecraft_cli.episodes.mcap_episode import McapFolderWriter

        writer = McapFolderWriter(root)
    for i in range(3):
        writer.add(_recording(i))
    writer.close()
    return root


def run(capsys, *args) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        main([str(a) for a in args])
        code = 0
    except SystemExit as e:
        code = int(e.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def snapshot_files(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_inspect_json_lists_episodes(dataset, capsys):
    code, out, _ = run(capsys, "inspect", dataset, "--json")
    assert code == 0
    doc = json.loads(out)
    eps = {e["id"]: e for e in doc["episodes"]}
    assert sorted(eps) == ["0", "1", "2"]
    assert eps["1"]["frames"] == 5
    assert eps["1"]["cameras"] == ["front", "wrist"]
    assert eps["1"]["objects"] == sorted(OBJECTS[1])
    assert eps["1"]["recorded_outcome"] == "failure"
    assert eps["1"]["label"] is None


def test_inspect_table_on_stdout(dataset, capsys):
    code, out, _ = run(capsys, "inspect", dataset)
    assert code == 0
    assert "3 episodes" in out and "orange_cup" in out


def test_inspect_frames_and_sheet(dataset, tmp_path, capsys):
    frames, sheet = tmp_path / "frames", tmp_path / "sheet.png"
    code, _, _ = run(capsys, "inspect", dataset, "--frames", frames, "--sheet", sheet)
    assert code == 0
    names = sorted(p.name for p in frames.iterdir())
    assert names == [f"{i}_{c}.png" for i in range(3) for c in ("front", "wrist")]
    img = cv2.cvtColor(cv2.imread(str(frames / "2_front.png")), cv2.COLOR_BGR2RGB)
    assert img.shape == (48, 64, 3)
    # The first frame, not the last (random) one: a flat colour up to codec error.
    assert np.abs(img.astype(int) - np.array([80, 120, 200])).mean() < 6
    s = cv2.imread(str(sheet))
    assert s is not None and s.shape[0] >= 2 * 160 and s.shape[1] >= 2 * 2 * 160
    # A second run refuses to overwrite, and writes nothing.
    before = sheet.stat().st_mtime_ns
    code, _, err = run(capsys, "inspect", dataset, "--sheet", sheet)
    assert code == 2 and "already exists" in err and "--force" in err
    assert sheet.stat().st_mtime_ns == before
    code, _, _ = run(capsys, "inspect", dataset, "--sheet", sheet, "--force")
    assert code == 0


def _labels(path) -> dict[str, tuple[str | None, str | None]]:
    eps = open_episodes(path).episodes()
    return {e.id: (e.label.outcome.value if e.label else None,
                   e.label.source if e.label else None) for e in eps}


def test_label_from_data_then_refuse_overwrite(dataset, capsys):
    code, _, err = run(capsys, "label", dataset, "--from-data")
    assert code == 0, err
    labels = _labels(dataset)
    assert [labels[k][0] for k in "012"] == ["success", "failure", "success"]
    assert all(src.startswith("data:") for _, src in labels.values())

    before = snapshot_files(dataset)
    code, _, err = run(capsys, "label", dataset, "--episode", "1", "--success")
    assert code == 2
    assert "episode 1 is already labelled failure" in err and "--force" in err
    assert snapshot_files(dataset) == before  # nothing written

    code, _, _ = run(capsys, "label", dataset, "--episode", "1", "--success", "--force",
                     "--by", "alice")
    assert code == 0
    assert _labels(dataset)["1"] == ("success", "human:alice")
    assert _labels(dataset)["0"][0] == "success"  # others kept


def test_label_objects_keep_other_fields(dataset, capsys):
    code, _, err = run(capsys, "label", dataset, "--episode", "0", "--objects", "red_cup, bowl",
                       "--success")
    assert code == 0, err
    e = {e.id: e for e in open_episodes(dataset).episodes()}["0"]
    assert e.inventory.names == {"red_cup", "bowl"}  # same set: unchanged, no --force needed
    assert e.label.outcome == Outcome.success
    code, _, err = run(capsys, "label", dataset, "--episode", "0", "--objects", "red_cup")
    assert code == 2 and "already has objects" in err
    code, _, _ = run(capsys, "label", dataset, "--episode", "0", "--objects", "red_cup",
                     "--force")
    assert code == 0
    e = {e.id: e for e in open_episodes(dataset).episodes()}["0"]
    assert e.inventory.names == {"red_cup"} and e.inventory.source.startswith("human:")


def test_label_import_csv_and_unknown_episode(dataset, tmp_path, capsys):
    good = tmp_path / "labels.csv"
    good.write_text("episode,outcome,objects\n0,failure,\n2,yes,\n")
    code, _, err = run(capsys, "label", dataset, "--import", good)
    assert code == 0, err
    labels = _labels(dataset)
    assert labels["0"] == ("failure", "import:labels.csv")
    assert labels["2"] == ("success", "import:labels.csv")
    assert labels["1"] == (None, None)

    bad = tmp_path / "bad.csv"
    bad.write_text("episode,outcome\n1,success\n99,failure\n")
    before = snapshot_files(dataset)
    code, _, err = run(capsys, "label", dataset, "--import", bad)
    assert code == 2 and "no such episode(s): 99" in err and "bad.csv" in err
    assert snapshot_files(dataset) == before


def test_label_interactive_is_resumable(dataset, tmp_path, capsys, monkeypatch):
    import io

    review = tmp_path / "review"
    monkeypatch.setattr("sys.stdin", io.StringIO("y\nq\n"))
    code, _, err = run(capsys, "label", dataset, "-i", "--review-dir", review, "--by", "bob")
    assert code == 0, err
    assert (review / "0_front_first.png").is_file() and (review / "0_wrist_last.png").is_file()
    assert "look at:" in err
    labels = _labels(dataset)
    assert labels["0"] == ("success", "human:bob") and labels["1"] == (None, None)
    # Second session: episode 0 is done, so the first question is about episode 1.
    monkeypatch.setattr("sys.stdin", io.StringIO("maybe\nn\ns\n"))
    code, _, err = run(capsys, "label", dataset, "-i", "--review-dir", review, "--by", "bob")
    assert code == 0, err
    assert "1 episode(s) already labelled" in err and "please answer" in err
    labels = _labels(dataset)
    assert labels["1"] == ("failure", "human:bob") and labels["2"] == (None, None)


def test_label_needs_one_mode(dataset, capsys):
    code, _, err = run(capsys, "label", dataset)
    assert code == 2 and "choose one of" in err
    code, _, err = run(capsys, "label", dataset, "--success")
    assert code == 2


def test_empty_and_unknown_inputs(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = run(capsys, "inspect", empty)
    assert code == 2 and "empty folder" in err and str(empty) in err
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"not episodes")
    code, _, err = run(capsys, "inspect", junk)
    assert code == 2 and "unknown format" in err
    code, _, err = run(capsys, "inspect", tmp_path / "missing")
    assert code == 2 and "no such file" in err


def test_label_inventory_from_model_is_cached(dataset, tmp_path, capsys):
    """`label --inventory` over a real socket to an OpenAI-compatible server: episodes that
    have an inventory keep it unless --force; a rerun finds every answer in the cache."""
    from test_models_providers import FakeServer, compat_ok

    answer = json.dumps({"objects": [{"name": "red_cup", "description": "a red cup"},
                                     {"name": "green_bottle", "description": "tall green"}]})
    srv = FakeServer()
    try:
        spec = f"openai-compat:{srv.url}/v1#qwen3-vl"
        cache = tmp_path / "cache"
        code, _, err = run(capsys, "label", dataset, "--inventory", spec, "--cache", cache)
        assert code == 0, err
        assert srv.requests == [] and "3 kept their inventory" in err  # all have sim ones

        srv.script = [(200, {}, compat_ok(answer)) for _ in range(3)]
        code, _, err = run(capsys, "label", dataset, "--inventory", spec, "--cache", cache,
                           "--force")
        assert code == 0, err
        assert len(srv.requests) == 3
        sent = srv.requests[0]["json"]
        assert sent["model"] == "qwen3-vl"
        eps = {e.id: e for e in open_episodes(dataset).episodes()}
        assert eps["1"].inventory.names == {"red_cup", "green_bottle"}
        assert eps["1"].inventory.source == f"model:{spec}"
        desc = {o.name: o.description for o in eps["2"].inventory.objects}
        assert desc["green_bottle"] == "tall green"

        code, _, err = run(capsys, "label", dataset, "--inventory", spec, "--cache", cache,
                           "--force")
        assert code == 0, err
        assert len(srv.requests) == 3 and "3 from the cache" in err
    finally:
        srv.close()


def test_inspect_truncated_mcap_offers_recovery(tmp_path, capsys):
    from stagecraft_cli.episodes.mcap_episode import McapEpisodeWriter

    path = tmp_path / "ep.mcap"
    w = McapEpisodeWriter(path, episode_id="ep", task="t", fps=10.0, chunk_size=4096)
    rng = np.random.default_rng(1)
    for k in range(40):
        w.write_frame(k / 10, images={"front": rng.integers(0, 255, (48, 64, 3), np.uint8)})
    w.finish()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # a crash mid-write
    code, _, err = run(capsys, "inspect", path)
    assert code == 2 and str(path) in err and "recoverable" in err and "--recover" in err
    code, out, err = run(capsys, "inspect", path, "--recover", "--json")
    assert code == 0, err
    ep = json.loads(out)["episodes"][0]
    assert 0 < ep["frames"] < 40 and "warning" in err


def test_scene_from_a_recorded_episode_feeds_reason(tmp_path, capsys):
    """`stagecraft scene`: an MCAP episode with depth and calibration becomes a snapshot whose
    images, depth and calibration are the episode's own, and `reason --scene` reads it."""
    from stagecraft_cli.episodes.mcap_episode import McapFolderWriter
    from stagecraft_cli.episodes.model import CameraCalibration
    from stagecraft_cli.episodes.snapshot import load_snapshot, read_depth_png, read_rgb

    calib = CameraCalibration(width=64, height=48, fx=50.0, fy=50.0, cx=31.5, cy=23.5,
                              base_T_camera=[[0, -1, 0, 0.5], [-1, 0, 0, 0.0],
                                             [0, 0, -1, 1.0], [0, 0, 0, 1]])
    rec = _recording(0)
    rec.depth = {"front": [np.full((48, 64), 0.75, np.float32)] * rec.length}
    rec.calibration = {"front": calib}
    root = tmp_path / "real"
    w = McapFolderWriter(root)
    w.add(rec)
    w.close()
    out = tmp_path / "scene" / "now.png"
    code, _, err = run(capsys, "scene", root, "-o", out)
    assert code == 0, err
    snap, d = load_snapshot(out)
    assert snap.main_camera == "front" and set(snap.cameras) == {"front", "wrist"}
    assert snap.inventory.names == set(OBJECTS[0])
    ep = open_episodes(root).episodes()[0]
    assert np.array_equal(read_rgb(out), ep.first_frame("front"))
    assert np.allclose(read_depth_png(d / snap.cameras["front"].depth), 0.75, atol=5e-4)
    got = snap.cameras["front"].calibration
    assert (got.fx, got.cx) == (50.0, 31.5)
    # a half turn (quaternion w = 0, which protobuf leaves off the wire) survives the MCAP trip
    assert np.allclose(got.base_T_camera, calib.base_T_camera, atol=1e-12)
    assert snap.cameras["wrist"].depth is None and snap.cameras["wrist"].calibration is None
    # again: refused without --force
    code, _, err = run(capsys, "scene", root, "-o", out)
    assert code == 2 and "already exists" in err
    # the scene is what reason reads (objects from the sidecar, no model)
    code, out_json, err = run(capsys, "reason", root, "--scene", out, "-o", "-")
    assert code == 0, err
    plan = json.loads(out_json)
    assert sorted(plan["scene"]["objects"]) == sorted(OBJECTS[0])
    assert plan["remove"] == []  # the scene is the one successful episode's own set
