"""LeRobot v3.0: our writer -> our reader, the files lerobot needs, and every bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from lerobot_helpers import H, W, decode_all, image, keyframe_times, recording, snapshot

from stagecraft_cli.episodes import detect_format, open_episodes
from stagecraft_cli.episodes.labels import JsonLabelStore
from stagecraft_cli.episodes.lerobot_v3 import LeRobotV3Dataset, task_strings
from stagecraft_cli.episodes.lerobot_write import LeRobotV3Writer, tasks_table
from stagecraft_cli.episodes.model import Label, LabelRecord, Outcome
from stagecraft_cli.errors import EXIT_BAD_INPUT, BadInput, EpisodeError

N_EPISODES = 4
FRONT = "videos/observation.images.front/chunk-000/file-000.mp4"
WRIST = "videos/observation.images.wrist/chunk-000/file-000.mp4"
EPISODES_PARQUET = "meta/episodes/chunk-000/file-000.parquet"


def write(root: Path, n: int = N_EPISODES, codec: str = "h264", **kw) -> Path:
    with LeRobotV3Writer(root, fps=10, codec=codec, robot_type="panda") as w:
        for ep in range(n):
            w.add(recording(ep, n=4 + ep % 2, **kw))
    return root


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write(tmp_path_factory.mktemp("v3") / "ds")


@pytest.fixture
def copy(dataset, tmp_path) -> Path:
    """A private copy of the module's dataset, for tests that break it."""
    return Path(shutil.copytree(dataset, tmp_path / "ds"))


# --- round trip --------------------------------------------------------------------------------


def test_metadata_round_trip(dataset):
    assert detect_format(dataset) == "lerobot-v3"
    ds = open_episodes(dataset)
    assert isinstance(ds, LeRobotV3Dataset) and ds.format == "lerobot-v3"
    eps = ds.episodes()
    assert [e.id for e in eps] == ["0", "1", "2", "3"]
    assert ds.skipped == []
    for i, e in enumerate(eps):
        rec = recording(i, n=4 + i % 2)
        assert e.task == rec.task
        assert e.fps == 10 and e.length == rec.length
        assert e.cameras == ["front", "wrist"]
        assert e.metadata["camera_keys"] == {"front": "observation.images.front",
                                             "wrist": "observation.images.wrist"}
        assert e.metadata["recording_id"] == rec.id and e.metadata["seed"] == i
        assert e.metadata["robot_type"] == "panda"
        # Measured outcome is data (next.success + sidecar), not a label.
        assert e.recorded_outcome == rec.outcome
        assert e.label is None
        assert e.inventory.names == {"red_cup", f"block_{i}"} and e.inventory.source == "sim"
        assert e.depth_cameras == ["front"]
        assert e.calibration == rec.calibration
        assert e.source.format == "lerobot-v3"
        assert [Path(f).name for f in e.source.files] == ["file-000.parquet"] + ["file-000.mp4"] * 2
        assert all(Path(f).is_file() for f in e.source.files)


def test_first_frames_equal_bare_pyav_decode(dataset):
    ds = open_episodes(dataset)
    got = {(eid, cam): rgb for eid, cam, rgb in ds.first_frames()}
    assert len(got) == 2 * N_EPISODES
    for cam, mp4 in (("front", FRONT), ("wrist", WRIST)):
        frames = decode_all(dataset / mp4)
        start = 0
        for i in range(N_EPISODES):
            t, bare = frames[start]
            assert t == pytest.approx(start / 10, abs=1e-4)
            assert np.array_equal(got[(str(i), cam)], bare)  # exact: same decoder, same frame
            # and close to what was written (lossy codec)
            orig = image(i, ["front", "wrist"].index(cam), 0).astype(int)
            assert np.abs(got[(str(i), cam)].astype(int) - orig).mean() < 4
            start += 4 + i % 2


@pytest.mark.parametrize("codec", ["h264", "av1"])
def test_later_frames_and_codecs(tmp_path, codec):
    root = write(tmp_path / "ds", n=3, codec=codec)
    ds = open_episodes(root)
    frames = decode_all(root / FRONT)
    info = json.loads((root / "meta/info.json").read_text())
    assert info["features"]["observation.images.front"]["info"]["video.codec"] == codec
    start = 0
    for e in ds.episodes():
        for k in range(e.length):
            assert np.array_equal(e.frame("front", k), frames[start + k][1])
        assert np.array_equal(e.last_frame("front"), frames[start + e.length - 1][1])
        assert np.array_equal(e.frame("front", -1), e.last_frame("front"))
        start += e.length
    with pytest.raises(EpisodeError, match="no frame 9"):
        ds.episodes()[0].frame("front", 9)


def test_slow_path_and_seek_retry(dataset, monkeypatch):
    """Without the keyframe fast path, and with a demuxer that lands past the frame at first."""
    from stagecraft_cli.episodes import lerobot_v3

    class LateSeeks:  # lands 2.5 frames late on every other seek
        def __init__(self, container, late):
            self._c, self._late, self.seeks = container, late, 0

        def seek(self, offset, **kw):
            self.seeks += 1
            return self._c.seek(offset + (self._late if self.seeks % 2 else 0), **kw)

        def __getattr__(self, name):
            return getattr(self._c, name)

    real_open = lerobot_v3.VideoFile.open

    def open_late(self):
        if self._container is None:
            real_open(self)
            self._container = LateSeeks(self._container, int(0.25 / self._tb))

    monkeypatch.setattr(lerobot_v3.VideoFile, "_keyframe_at", lambda self, t, tol: None)
    monkeypatch.setattr(lerobot_v3.VideoFile, "open", open_late)
    frames = decode_all(dataset / FRONT)
    ds = open_episodes(dataset)
    k = 0
    for e in ds.episodes():
        for i in range(e.length):
            assert np.array_equal(e.frame("front", i), frames[k][1])
            k += 1
    assert k == len(frames)


def test_every_episode_starts_on_a_keyframe(dataset):
    starts, t = set(), 0
    for i in range(N_EPISODES):
        starts.add(round(t / 10, 4))
        t += 4 + i % 2
    for mp4 in (FRONT, WRIST):
        assert starts <= keyframe_times(dataset / mp4)


def test_depth_from_sidecar(dataset):
    e = open_episodes(dataset).episodes()[2]
    d = e.depth("front")
    assert d.dtype == np.float32 and d.shape == (H, W)
    assert d[0, 0] == 0 and d[0, 1] == 0  # NaN and 0 stay invalid
    assert np.allclose(d[1:, 2:], 0.82, atol=0.0005)  # millimetre PNG
    assert e.depth("front", 1) is None  # only the first frame's depth is kept
    assert e.depth("wrist") is None


def test_labels_merge_and_store_location(copy):
    ds = open_episodes(copy)
    store = ds.label_store()
    assert store.path == copy / "meta" / "stagecraft_labels.json"
    record = store.read()["1"]
    store.write({"1": LabelRecord(label=Label(outcome=Outcome.failure, source="human:test"),
                                  inventory=record.inventory)})
    e = open_episodes(copy).episodes()[1]
    assert e.label.outcome is Outcome.failure and e.label.source == "human:test"
    assert e.inventory.names == {"red_cup", "block_1"}


def test_reading_writes_nothing(dataset):
    before = snapshot(dataset)
    ds = open_episodes(dataset)
    for e in ds.episodes():
        e.last_frame("wrist")
        e.depth("front")
    list(ds.first_frames())
    list(ds.first_frames(["wrist"]))
    ds.close()
    assert snapshot(dataset) == before


def test_first_frames_one_camera(dataset):
    ds = open_episodes(dataset)
    got = list(ds.first_frames(["wrist"]))
    assert [(e, c) for e, c, _ in got] == [(str(i), "wrist") for i in range(N_EPISODES)]
    with pytest.raises(BadInput, match="no camera 'top'"):
        list(ds.first_frames(["top"]))


# --- the files lerobot needs ---------------------------------------------------------------------


def test_lerobot_layout(dataset):
    info = json.loads((dataset / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["total_episodes"] == N_EPISODES and info["fps"] == 10
    assert info["total_frames"] == sum(4 + i % 2 for i in range(N_EPISODES))
    feats = info["features"]
    for name in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert name in feats
    assert feats["observation.state"]["names"] == ["j0", "j1", "j2"]
    assert feats["action"]["names"] == ["dx", "dy"]
    assert feats["observation.images.front"]["shape"] == [H, W, 3]
    assert feats["next.success"]["dtype"] == "bool"
    data = pq.read_table(dataset / "data/chunk-000/file-000.parquet")
    video = {k for k, f in feats.items() if f["dtype"] == "video"}
    assert set(data.column_names) == set(feats) - video  # every column declared, and no more
    tasks = pq.read_table(dataset / "meta/tasks.parquet")
    assert task_strings(tasks) == {0: "pick the red cup", 1: "clear the table"}
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]
    eps = pq.read_table(dataset / EPISODES_PARQUET)
    for col in ("episode_index", "tasks", "length", "dataset_from_index", "dataset_to_index",
                "videos/observation.images.front/from_timestamp",
                "stats/observation.images.front/mean", "stats/observation.state/q99"):
        assert col in eps.column_names
    stats = json.loads((dataset / "meta/stats.json").read_text())
    assert np.asarray(stats["observation.images.front"]["mean"]).shape == (3, 1, 1)
    assert stats["observation.state"]["count"] == [info["total_frames"]]
    success = data.column("next.success").to_pylist()
    assert sum(success) == 2  # the last frames of episodes 0 and 3


def test_no_next_success_without_outcomes(tmp_path):
    root = write(tmp_path / "ds", n=2, outcome=None)
    info = json.loads((root / "meta/info.json").read_text())
    assert "next.success" not in info["features"]
    assert "next.success" not in pq.read_schema(root / "data/chunk-000/file-000.parquet").names
    assert [e.recorded_outcome for e in open_episodes(root).episodes()] == [None, None]


def test_several_data_files(copy):
    """Episodes 2 and 3 moved to data/chunk-000/file-001.parquet, as lerobot does past 100 MB."""
    data_path = copy / "data/chunk-000/file-000.parquet"
    data = pq.read_table(data_path)
    eps = pq.read_table(copy / EPISODES_PARQUET).to_pydict()
    split = eps["dataset_from_index"][2]
    pq.write_table(data.slice(0, split), data_path)
    pq.write_table(data.slice(split), copy / "data/chunk-000/file-001.parquet")
    eps["data/file_index"] = [0, 0, 1, 1]
    t = pq.read_table(copy / EPISODES_PARQUET)
    pq.write_table(pa.table(eps, schema=t.schema), copy / EPISODES_PARQUET)
    ds = open_episodes(copy)
    got = ds.episodes()
    assert [Path(e.source.files[0]).name for e in got] == ["file-000.parquet"] * 2 + [
        "file-001.parquet"] * 2
    frames = decode_all(copy / FRONT)
    k = 0
    for e in got:
        for i in range(e.length):
            assert np.array_equal(e.frame("front", i), frames[k][1])
            k += 1
    assert [e.recorded_outcome for e in got] == [recording(i).outcome for i in range(4)]


def test_tasks_plain_task_column(copy):
    pq.write_table(pa.table({"task_index": [0, 1], "task": ["a", "b"]}),
                   copy / "meta/tasks.parquet")
    assert task_strings(pq.read_table(copy / "meta/tasks.parquet")) == {0: "a", 1: "b"}
    # the episodes parquet's own task strings win; without them the frames' task_index is used
    t = pq.read_table(copy / EPISODES_PARQUET).drop_columns(["tasks"])
    pq.write_table(t, copy / EPISODES_PARQUET)
    assert [e.task for e in open_episodes(copy).episodes()] == ["a", "b", "a", "b"]


def test_tasks_table_round_trips_through_our_reader():
    assert task_strings(tasks_table(["x y", "z"])) == {0: "x y", 1: "z"}


def test_outcome_from_next_success_without_sidecar(copy):
    (copy / "meta/stagecraft/episodes.json").unlink()
    eps = open_episodes(copy).episodes()
    # without the sidecar, episodes with no true next.success read as failures
    assert [e.recorded_outcome for e in eps] == [Outcome.success, Outcome.failure,
                                                 Outcome.failure, Outcome.success]
    assert eps[0].calibration == {} and eps[0].depth_cameras == []


def test_outcome_from_episodes_parquet_column(copy):
    (copy / "meta/stagecraft/episodes.json").unlink()
    t = pq.read_table(copy / EPISODES_PARQUET)
    t = t.append_column("success", pa.array([False, True, True, False]))
    pq.write_table(t, copy / EPISODES_PARQUET)
    assert [e.recorded_outcome for e in open_episodes(copy).episodes()] == [
        Outcome.failure, Outcome.success, Outcome.success, Outcome.failure]


def test_image_features_in_parquet(copy):
    import cv2

    data_path = copy / "data/chunk-000/file-000.parquet"
    data = pq.read_table(data_path)
    frames = [image(int(e), 2, int(f)) for e, f in zip(data.column("episode_index").to_pylist(),
                                                        data.column("frame_index").to_pylist(),
                                                        strict=True)]
    pngs = [cv2.imencode(".png", cv2.cvtColor(f, cv2.COLOR_RGB2BGR))[1].tobytes() for f in frames]
    col = pa.array([{"bytes": b, "path": None} for b in pngs],
                   pa.struct([("bytes", pa.binary()), ("path", pa.string())]))
    pq.write_table(data.append_column("observation.images.top", col), data_path)
    info = json.loads((copy / "meta/info.json").read_text())
    info["features"]["observation.images.top"] = {"dtype": "image", "shape": [H, W, 3],
                                                  "names": ["height", "width", "channels"]}
    (copy / "meta/info.json").write_text(json.dumps(info))
    ds = open_episodes(copy)
    e = ds.episodes()[1]
    assert e.cameras == ["front", "wrist", "top"]
    assert np.array_equal(e.first_frame("top"), image(1, 2, 0))  # PNG: lossless
    assert np.array_equal(e.last_frame("top"), image(1, 2, e.length - 1))
    tops = [rgb for _, cam, rgb in ds.first_frames(["top"])]
    assert all(np.array_equal(t, image(i, 2, 0)) for i, t in enumerate(tops))


# --- the writer's rules --------------------------------------------------------------------------


def test_writer_refuses_a_non_empty_folder(dataset, tmp_path):
    with pytest.raises(BadInput, match="not empty"):
        LeRobotV3Writer(dataset, fps=10)
    (tmp_path / "empty").mkdir()
    write(tmp_path / "empty", n=1)  # an empty folder is fine
    assert open_episodes(tmp_path / "empty").episodes()[0].id == "0"


def test_writer_force_replaces(tmp_path):
    root = write(tmp_path / "ds", n=3)
    with LeRobotV3Writer(root, fps=10, force=True) as w:
        w.add(recording(7))
    eps = open_episodes(root).episodes()
    assert len(eps) == 1 and eps[0].metadata["recording_id"] == "rec-7"
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # no temp or old folder left


def test_writer_crash_leaves_nothing(tmp_path):
    root = tmp_path / "ds"
    with pytest.raises(RuntimeError), LeRobotV3Writer(root, fps=10) as w:
        w.add(recording(0))
        raise RuntimeError("simulated crash")
    assert list(tmp_path.iterdir()) == []


def test_writer_without_episodes(tmp_path):
    w = LeRobotV3Writer(tmp_path / "ds", fps=10)
    with pytest.raises(BadInput, match="no episodes"):
        w.close()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("change, message", [
    (lambda r: setattr(r, "fps", 15), "15 fps"),
    (lambda r: r.images.pop("wrist"), "differ from the first"),
    (lambda r: r.images.update(wrist=[np.zeros((H + 2, W, 3), np.uint8)] * r.length),
     "differ from the first"),
    (lambda r: setattr(r, "state_names", ["a"]), "state names"),
    (lambda r: r.images["front"].pop(), "frames, state has"),
])
def test_writer_rejects_inconsistent_episodes(tmp_path, change, message):
    w = LeRobotV3Writer(tmp_path / "ds", fps=10)
    w.add(recording(0))
    bad = recording(1)
    change(bad)
    with pytest.raises(BadInput, match=message):
        w.add(bad)
    assert list(tmp_path.iterdir()) == []  # a failed add throws the partial dataset away


def test_writer_rejects_odd_sizes_and_codecs(tmp_path):
    with pytest.raises(BadInput, match="even"), LeRobotV3Writer(tmp_path / "a", fps=10) as w:
        w.add(recording(0, h=31))
    with pytest.raises(BadInput, match="codec"):
        LeRobotV3Writer(tmp_path / "b", fps=10, codec="mjpeg")
    with pytest.raises(BadInput, match="whole number"):
        LeRobotV3Writer(tmp_path / "c", fps=7.5)


# --- bad input -----------------------------------------------------------------------------------


def one_line(err: BaseException) -> str:
    msg = str(err)
    assert "\n" not in msg
    assert getattr(err, "exit_code", None) == EXIT_BAD_INPUT
    return msg


def test_empty_folder(tmp_path):
    with pytest.raises(BadInput) as e:
        open_episodes(tmp_path)
    assert "empty folder" in one_line(e.value)


def test_missing_info_json(copy):
    (copy / "meta/info.json").unlink()
    with pytest.raises(BadInput) as e:
        LeRobotV3Dataset(copy)
    assert "meta/info.json" in one_line(e.value)


@pytest.mark.parametrize("rel", ["meta/tasks.parquet", EPISODES_PARQUET])
def test_missing_meta_files(copy, rel):
    (copy / rel).unlink()
    with pytest.raises(BadInput) as e:
        open_episodes(copy).episodes()
    msg = one_line(e.value)
    assert ("tasks.parquet" in msg) if "tasks" in rel else ("meta/episodes" in msg)


@pytest.mark.parametrize("rel, problem", [
    (FRONT, "missing video file"),
    ("data/chunk-000/file-000.parquet", "missing parquet file"),
])
def test_missing_mp4_or_parquet(copy, rel, problem):
    (copy / rel).unlink()
    with pytest.raises(BadInput) as e:
        open_episodes(copy).episodes()
    msg = one_line(e.value)
    assert str(copy / rel) in msg and problem in msg and "3 more" in msg


def test_unreadable_video(copy):
    (copy / WRIST).write_bytes(b"this is not an mp4 file" * 100)
    with pytest.raises(BadInput) as e:
        open_episodes(copy).episodes()
    msg = one_line(e.value)
    assert str(copy / WRIST) in msg and "unreadable video" in msg


def test_metadata_promises_absent_episodes(copy):
    info = json.loads((copy / "meta/info.json").read_text())
    info["total_episodes"] = 6
    (copy / "meta/info.json").write_text(json.dumps(info))
    ds = open_episodes(copy)
    assert [e.id for e in ds.episodes()] == ["0", "1", "2", "3"]
    assert [err.episode for err in ds.skipped] == ["4", "5"]
    assert "promises 6 episodes" in one_line(ds.skipped[0])
    with pytest.raises(EpisodeError, match="episode 4: .*promises 6"):
        open_episodes(copy, strict=True).episodes()


def _shift_episode(copy: Path, episode: int, seconds: float) -> None:
    t = pq.read_table(copy / EPISODES_PARQUET)
    cols = t.to_pydict()
    for key in ("observation.images.front", "observation.images.wrist"):
        for end in ("from", "to"):
            cols[f"videos/{key}/{end}_timestamp"][episode] += seconds
    pq.write_table(pa.table(cols, schema=t.schema), copy / EPISODES_PARQUET)


def test_episode_beyond_the_video_is_skipped_or_strict(copy):
    _shift_episode(copy, 2, 100.0)
    ds = open_episodes(copy)
    assert [e.id for e in ds.episodes()] == ["0", "1", "3"]
    assert [e for e, _, _ in ds.first_frames()] == ["0", "0", "1", "1", "3", "3"]
    assert len(ds.skipped) == 1 and ds.skipped[0].episode == "2"
    assert "video ends" in one_line(ds.skipped[0]) and FRONT in str(ds.skipped[0])
    with pytest.raises(EpisodeError, match="episode 2: .*video ends"):
        open_episodes(copy, strict=True).episodes()


def test_episode_without_a_frame_at_its_time_is_skipped_in_first_frames(copy):
    # Half a frame off: the file is long enough, but no frame sits at the promised time.
    _shift_episode(copy, 1, 0.05)
    ds = open_episodes(copy)
    assert len(ds.episodes()) == 4
    got = [e for e, _, _ in ds.first_frames()]
    assert "1" not in got and len(got) == 6
    assert ds.skipped[0].episode == "1" and "no frame at" in one_line(ds.skipped[0])
    with pytest.raises(EpisodeError, match="episode 1: .*no frame at"):
        list(open_episodes(copy, strict=True).first_frames())


def test_data_rows_missing(copy):
    data_path = copy / "data/chunk-000/file-000.parquet"
    t = pq.read_table(data_path)
    pq.write_table(t.slice(0, t.num_rows - 2), data_path)  # the last episode loses two rows
    ds = open_episodes(copy)
    assert [e.id for e in ds.episodes()] == ["0", "1", "2"]
    assert "rows" in one_line(ds.skipped[0]) and ds.skipped[0].episode == "3"


def test_bad_info_json(copy):
    (copy / "meta/info.json").write_text("{not json")
    with pytest.raises(BadInput) as e:
        open_episodes(copy)
    assert "info.json" in one_line(e.value)
    (copy / "meta/info.json").write_text(json.dumps({"codebase_version": "v3.0", "fps": 10}))
    with pytest.raises(BadInput, match="has no 'features'"):
        LeRobotV3Dataset(copy)


def test_unreadable_label_file(copy):
    (copy / "meta/stagecraft_labels.json").write_text("garbage")
    with pytest.raises(BadInput) as e:
        open_episodes(copy).episodes()
    assert "stagecraft_labels.json" in one_line(e.value)


def test_store_written_labels_are_ours_alone(copy):
    """Writing labels touches only the label file."""
    before = snapshot(copy)
    JsonLabelStore(copy / "meta/stagecraft_labels.json").write(
        {"0": LabelRecord(label=Label(outcome=Outcome.success, source="human:t"))})
    after = snapshot(copy)
    changed = {k for k in after if before.get(k) != after[k]}
    assert changed <= {"meta", "meta/stagecraft_labels.json"}
