"""LeRobot v2.1 (one parquet and one mp4 per episode): reading, and every bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from lerobot_helpers import H, W, decode_all, image, recording, snapshot

from stagecraft_cli.episodes import detect_format, open_episodes
from stagecraft_cli.episodes.lerobot_v21 import LeRobotV21Dataset
from stagecraft_cli.episodes.lerobot_write import write_lerobot_v21
from stagecraft_cli.episodes.model import Outcome
from stagecraft_cli.errors import EXIT_BAD_INPUT, BadInput, EpisodeError

N = 3


def mp4(root: Path, ep: int, cam: str = "front") -> Path:
    return root / f"videos/chunk-000/observation.images.{cam}/episode_{ep:06d}.mp4"


def parquet(root: Path, ep: int) -> Path:
    return root / f"data/chunk-000/episode_{ep:06d}.parquet"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("v21") / "ds"
    return write_lerobot_v21(root, [recording(i, n=4 + i) for i in range(N)], fps=10)


@pytest.fixture
def copy(dataset, tmp_path) -> Path:
    return Path(shutil.copytree(dataset, tmp_path / "ds"))


def test_metadata(dataset):
    assert detect_format(dataset) == "lerobot-v2.1"
    ds = open_episodes(dataset)
    assert isinstance(ds, LeRobotV21Dataset) and ds.format == "lerobot-v2.1"
    eps = ds.episodes()
    assert [e.id for e in eps] == ["0", "1", "2"]
    assert [e.length for e in eps] == [4, 5, 6]
    assert [e.task for e in eps] == ["pick the red cup", "clear the table", "pick the red cup"]
    assert all(e.cameras == ["front", "wrist"] and e.fps == 10 for e in eps)
    # write_lerobot_v21 marks success on the last frame; no sidecar, so no outcome is unknown
    assert [e.recorded_outcome for e in eps] == [Outcome.success, Outcome.failure,
                                                 Outcome.failure]
    assert eps[1].source.files == [str(parquet(dataset, 1)), str(mp4(dataset, 1)),
                                   str(mp4(dataset, 1, "wrist"))]
    assert ds.label_store().path == dataset / "meta/stagecraft_labels.json"


def test_first_and_later_frames_equal_bare_decode(dataset):
    ds = open_episodes(dataset)
    got = {(e, c): rgb for e, c, rgb in ds.first_frames()}
    assert len(got) == 2 * N
    for e in ds.episodes():
        i = int(e.id)
        for k, cam in enumerate(["front", "wrist"]):
            frames = decode_all(mp4(dataset, i, cam))
            assert len(frames) == e.length
            assert np.array_equal(got[(e.id, cam)], frames[0][1])
            assert np.array_equal(e.frame(cam, 2), frames[2][1])
            assert np.array_equal(e.last_frame(cam), frames[-1][1])
            assert np.abs(frames[0][1].astype(int) - image(i, k, 0)).mean() < 4


def test_reading_writes_nothing(dataset):
    before = snapshot(dataset)
    ds = open_episodes(dataset)
    list(ds.first_frames())
    for e in ds.episodes():
        e.last_frame("front")
    ds.close()
    assert snapshot(dataset) == before


def test_image_features_in_parquet(copy):
    import cv2

    info = json.loads((copy / "meta/info.json").read_text())
    info["features"]["observation.images.top"] = {"dtype": "image", "shape": [H, W, 3],
                                                  "names": ["height", "width", "channels"]}
    (copy / "meta/info.json").write_text(json.dumps(info))
    struct = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    for i in range(N):
        t = pq.read_table(parquet(copy, i))
        cells = [{"bytes": cv2.imencode(".png", cv2.cvtColor(image(i, 3, k), cv2.COLOR_RGB2BGR))[1]
                  .tobytes(), "path": None} for k in range(t.num_rows)]
        pq.write_table(t.append_column("observation.images.top", pa.array(cells, struct)),
                       parquet(copy, i))
    ds = open_episodes(copy)
    e = ds.episodes()[2]
    assert "top" in e.cameras
    assert np.array_equal(e.first_frame("top"), image(2, 3, 0))
    assert np.array_equal(e.last_frame("top"), image(2, 3, 5))
    assert [c for _, c, _ in ds.first_frames()].count("top") == N


# --- bad input -----------------------------------------------------------------------------------


def one_line(err: BaseException) -> str:
    assert "\n" not in str(err) and err.exit_code == EXIT_BAD_INPUT
    return str(err)


@pytest.mark.parametrize("name", ["episodes.jsonl", "tasks.jsonl"])
def test_missing_meta_file(copy, name):
    (copy / "meta" / name).unlink()
    with pytest.raises(BadInput) as e:
        open_episodes(copy).episodes()
    assert name in one_line(e.value) and "missing" in str(e.value)


def test_bad_jsonl_line(copy):
    with open(copy / "meta/episodes.jsonl", "a") as f:
        f.write("{broken\n")
    with pytest.raises(BadInput) as e:
        open_episodes(copy).episodes()
    assert "episodes.jsonl" in one_line(e.value) and "line 4" in str(e.value)


def test_missing_mp4_skips_that_episode(copy):
    mp4(copy, 1, "wrist").unlink()
    ds = open_episodes(copy)
    assert [e.id for e in ds.episodes()] == ["0", "2"]
    assert len(ds.skipped) == 1
    msg = one_line(ds.skipped[0])
    assert str(mp4(copy, 1, "wrist")) in msg and "missing video" in msg
    with pytest.raises(EpisodeError, match="episode 1: missing video"):
        open_episodes(copy, strict=True).episodes()


def test_missing_parquet_skips_that_episode(copy):
    parquet(copy, 0).unlink()
    ds = open_episodes(copy)
    assert [e.id for e in ds.episodes()] == ["1", "2"]
    assert str(parquet(copy, 0)) in one_line(ds.skipped[0])


def test_every_episode_bad_is_an_error(copy):
    for i in range(N):
        mp4(copy, i).unlink()
    with pytest.raises(BadInput) as e:
        open_episodes(copy).episodes()
    assert "missing video file" in one_line(e.value) and "2 more" in str(e.value)


def test_metadata_promises_absent_episodes(copy):
    info = json.loads((copy / "meta/info.json").read_text())
    info["total_episodes"] = 5
    (copy / "meta/info.json").write_text(json.dumps(info))
    ds = open_episodes(copy)
    assert len(ds.episodes()) == N
    assert [e.episode for e in ds.skipped] == ["3", "4"]
    with pytest.raises(EpisodeError, match="promises 5 episodes"):
        open_episodes(copy, strict=True).episodes()


def test_unreadable_video_is_skipped_in_first_frames(copy):
    mp4(copy, 1).write_bytes(b"\x00garbage" * 500)
    ds = open_episodes(copy)
    assert len(ds.episodes()) == N  # only existence is checked up front
    got = [e for e, _, _ in ds.first_frames()]
    assert got == ["0", "0", "2", "2"]
    assert "unreadable video" in one_line(ds.skipped[0]) and ds.skipped[0].episode == "1"
    with pytest.raises(EpisodeError, match="episode 1: .*unreadable video"):
        list(open_episodes(copy, strict=True).first_frames())
    with pytest.raises(EpisodeError, match="unreadable video"):
        open_episodes(copy).episodes()[1].first_frame("front")


def test_truncated_video(copy):
    data = mp4(copy, 2).read_bytes()
    mp4(copy, 2).write_bytes(data[: len(data) // 3])
    ds = open_episodes(copy)
    assert [e for e, _, _ in ds.first_frames()] == ["0", "0", "1", "1"]
    assert str(mp4(copy, 2)) in one_line(ds.skipped[0])


def test_wrong_version_for_the_class(dataset):
    from stagecraft_cli.episodes.lerobot_v3 import LeRobotV3Dataset

    with pytest.raises(BadInput, match="not v3"):
        LeRobotV3Dataset(dataset)
