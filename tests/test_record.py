"""`stagecraft record`: outputs, resume, worker crashes, snapshots and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

import stagecraft_cli.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

pytest.importorskip("mujoco")
pytest.importorskip("pinocchio")

from stagecraft_cli import record as R  # noqa: E402
from stagecraft_cli.cli import main  # noqa: E402

SMALL = ["--size", "64x48", "--fps", "5", "--cameras", "front,wrist"]


def run_cli(args, capsys=None):
    with pytest.raises(SystemExit) as e:
        main(args)
    return e.value.code


def test_record_lerobot_then_read_back(tmp_path, capsys):
    out = tmp_path / "buf"
    assert run_cli(["record", str(out), "--preset", "Zero", "--objects", "orange_cup",
                    "-n", "1", "--seed", "3", *SMALL]) in (0, None)
    from stagecraft_cli.episodes import open_episodes

    eps = open_episodes(out).episodes()
    assert len(eps) == 2
    names = [sorted(e.inventory.names) for e in eps]
    assert names == [["blue_bowl", "red_cup"], ["blue_bowl", "orange_cup", "red_cup"]]
    for e in eps:
        assert e.task == "pick the red cup and place it in the bowl"
        assert e.recorded_outcome is not None
        assert e.inventory.objects[0].pose is not None
        assert e.first_frame("front").shape == (48, 64, 3)
        assert "front" in e.calibration
    assert not R.staging_dir(out).exists()
    # the same output again: refused without --force, nothing changed
    before = sorted(p.name for p in out.rglob("*"))
    assert run_cli(["record", str(out), "--preset", "Zero", "-n", "1", *SMALL]) == 2
    assert "already holds data" in capsys.readouterr().err
    assert sorted(p.name for p in out.rglob("*")) == before


def test_record_mcap_with_config_file_and_crash_redo(tmp_path, monkeypatch):
    cfg = tmp_path / "scenes.yaml"
    cfg.write_text("task: red_cup\npolicy: strong\nepisodes: 1\nconfigurations:\n"
                   "  - preset: Zero\n  - {name: bottle, objects: [tall_bottle], seed: 7}\n")
    marker = tmp_path / "crashed"
    monkeypatch.setenv(R.CRASH_ENV, f"bottle:7:{marker}")
    out = tmp_path / "mcaps"
    settings_top, configs = R.load_config_file(cfg, task="red_cup", episodes=5, seed=0)
    assert settings_top["policy"] == "strong" and [c.name for c in configs] == ["Zero", "bottle"]
    settings = R.RecordSettings(policy="strong", width=64, height=48, fps=5)
    rep = R.run_record(out, settings, configs, fmt="mcap", workers=2, progress=False)
    assert marker.exists(), "the crash hook did not fire"
    assert rep.redone_after_crash == 1 and rep.episodes == 2
    files = sorted(p.name for p in out.glob("*.mcap"))
    assert files == ["Zero-seed00000.mcap", "bottle-seed00007.mcap"]
    from stagecraft_cli.episodes import open_episodes

    eps = {e.id: e for e in open_episodes(out).episodes()}
    assert "tall_bottle" in eps["bottle-seed00007"].inventory.names


def test_interrupted_run_resumes_without_duplicates(tmp_path):
    """Episodes already staged (as an interrupted run leaves them) are kept, not redone."""
    from stagecraft_cli.sim.rollout import run_episode

    out = tmp_path / "ds"
    settings = R.RecordSettings(width=64, height=48, fps=5)
    configs = [R.config_from_preset("red_cup", "Zero", 2, 0)]
    st = R._open_staging(out, settings, configs, force=False)
    r = run_episode("red_cup", (), 1, "weak", fps=5, size=(64, 48),
                    episode_id=R.episode_id("Zero", 1), metadata={"config": "Zero"})
    R.save_staged(st / "Zero-seed00001.npz", r.recording)
    (st / ".Zero-seed00000.npz.abc.tmp").write_bytes(b"half")  # a write cut short
    rep = R.run_record(out, settings, configs, progress=False)
    assert (rep.resumed, rep.recorded_now, rep.episodes) == (1, 1, 2)
    from stagecraft_cli.episodes import open_episodes

    eps = open_episodes(out).episodes()
    assert len(eps) == 2 and not st.exists()


def test_staging_roundtrip_is_exact_for_images():
    from stagecraft_cli.sim.rollout import run_episode

    r = run_episode("red_cup", (), 0, "weak", fps=5, size=(64, 48), max_time=1.0)
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "e.npz"
        R.save_staged(p, r.recording)
        back = R.load_staged(p)
    for c in r.recording.images:
        assert all(np.array_equal(a, b) for a, b in zip(r.recording.images[c], back.images[c],
                                                         strict=True))
        assert max(float(np.abs(a - b).max()) for a, b in
                   zip(r.recording.depth[c], back.depth[c], strict=True)) <= 0.0005 + 1e-6
    assert back.inventory == r.recording.inventory and back.outcome == r.recording.outcome


def test_snapshot_files_and_geometry(tmp_path, capsys):
    from stagecraft_cli.episodes.snapshot import load_snapshot, read_depth_png, read_rgb
    from stagecraft_cli.sim.camera import deproject

    png = tmp_path / "scenes" / "three.png"
    assert run_cli(["record", str(png), "--snapshot", "--preset", "Three", "--seed", "2",
                    "--size", "320x240"]) in (0, None)
    snap, folder = load_snapshot(png)
    assert read_rgb(png).shape == (240, 320, 3)
    assert snap.main_camera == "front" and set(snap.cameras) == {"front", "wrist"}
    assert snap.inventory.names == {"red_cup", "blue_bowl", "orange_cup", "tall_bottle",
                                    "brown_box"}
    cam = snap.cameras["front"]
    import cv2

    depth = read_depth_png(folder / cam.depth, cam.calibration.depth_scale)
    seg = cv2.imread(str(folder / cam.segmentation), cv2.IMREAD_UNCHANGED)
    ids = {v: int(k) for k, v in snap.segmentation.items()}
    pose = {o.name: o.pose.position for o in snap.inventory.objects}
    for name, radius in (("red_cup", 0.032), ("tall_bottle", 0.033)):
        pts = deproject(depth, cam.calibration, seg == ids[name])
        x, y, _ = pose[name]
        radial = np.hypot(pts[:, 0] - x, pts[:, 1] - y)
        # depth is stored in whole millimetres: allow 4 mm beyond the radius
        assert len(pts) > 30 and np.percentile(radial, 99) < radius + 0.004
    # a second snapshot at the same path is refused
    assert run_cli(["record", str(png), "--snapshot", "--preset", "Three"]) == 2
    assert "already exists" in capsys.readouterr().err


@pytest.mark.parametrize("args, msg", [
    (["--preset", "Seven"], "unknown preset"),
    (["--objects", "orange_cup,flying_saucer"], "unknown object"),
    (["--objects", "red_cup"], "listed twice"),
    (["--objects", ",".join(["tall_bottle", "cereal_box", "brown_box", "black_mug",
                             "white_plate", "purple_can", "teal_mug", "pink_cup", "orange_cup",
                             "red_block", "red_apple", "lemon", "green_block"])],
     "cannot place"),
    (["--preset", "Zero", "--policy", "genius"], "unknown policy"),
    (["--preset", "Zero", "--fps", "7"], "--fps"),
    (["--preset", "Zero", "--format", "hdf5"], "unknown format"),
    (["--preset", "Zero", "--cameras", "top"], "unknown camera"),
])
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, args, msg):
    out = tmp_path / "out"
    assert run_cli(["record", str(out), *args, "-n", "1"]) == 2
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_bad_config_file(tmp_path, capsys):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"configurations": [{"preset": "Zero", "colour": "red"}]}))
    assert run_cli(["record", str(tmp_path / "o"), "--config", str(cfg)]) == 2
    assert "unknown key" in capsys.readouterr().err
