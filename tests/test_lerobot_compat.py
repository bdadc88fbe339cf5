"""Two-way compatibility with the real lerobot 0.4.4, run in its own venv (.venv-lerobot).

(a) lerobot writes a dataset (LeRobotDataset.create, add_frame, save_episode; two video cameras)
    and our reader's first (and last) frames equal LeRobotDataset[...] pixel for pixel, with the
    task strings lerobot returns;
(b) our writer's dataset, with labels written by our JsonLabelStore, loads in LeRobotDataset
    offline, with delta_timestamps, its frames equal to ours, and the labels are intact.

Both for h264 and AV1. Two lerobot processes in all (torch takes seconds to import).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from lerobot_compat.env import missing_reason, run_script
from lerobot_helpers import image, recording

from stagecraft_cli.episodes import open_episodes
from stagecraft_cli.episodes.lerobot_write import LeRobotV3Writer
from stagecraft_cli.episodes.model import Label, LabelRecord, Outcome

pytestmark = [
    pytest.mark.lerobot,
    pytest.mark.slow,
    pytest.mark.skipif(missing_reason() is not None, reason=str(missing_reason())),
]

CODECS = {"h264": "h264", "av1": "libsvtav1"}  # ours -> lerobot's vcodec
N = 3


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> dict[str, Path]:
    """Both kinds of dataset for both codecs, and one lerobot dump of each."""
    tmp = tmp_path_factory.mktemp("compat")
    hf_home = tmp / "hf"
    roots = {}
    run_script("lr_create.py", N,
               *[f"{vc}:{tmp / ('lerobot-' + c)}" for c, vc in CODECS.items()], hf_home=hf_home)
    for c in CODECS:
        roots[f"lerobot-{c}"] = tmp / f"lerobot-{c}"
        root = roots[f"ours-{c}"] = tmp / f"ours-{c}"
        with LeRobotV3Writer(root, fps=10, codec=c) as w:
            for ep in range(N):
                w.add(recording(ep, n=4 + ep))
        store = open_episodes(root).label_store()
        records = store.read()
        records["1"] = LabelRecord(label=Label(outcome=Outcome.failure, source="human:compat"),
                                   inventory=records["1"].inventory)
        store.write({"1": records["1"]})
    args = []
    for name, root in roots.items():
        args += [root, tmp / f"dump-{name}"]
    run_script("lr_dump.py", "--delta", *args, hf_home=hf_home, timeout=600)
    return {"tmp": tmp, **roots}


def load_dump(work, name):
    base = work["tmp"] / f"dump-{name}"
    return json.loads(Path(f"{base}.json").read_text()), np.load(f"{base}.npz")


@pytest.mark.parametrize("codec", list(CODECS))
def test_lerobot_written_dataset_reads_pixel_for_pixel(work, codec):
    report, frames = load_dump(work, f"lerobot-{codec}")
    ds = open_episodes(work[f"lerobot-{codec}"])
    assert ds.format == "lerobot-v3"
    eps = {e.id: e for e in ds.episodes()}
    assert len(eps) == report["num_episodes"] == N
    n = 0
    for eid, cam, rgb in ds.first_frames():
        key = eps[eid].metadata["camera_keys"][cam]
        assert np.array_equal(rgb, frames[f"{eid}/{key}/first"]), (eid, cam)
        assert np.array_equal(eps[eid].last_frame(cam), frames[f"{eid}/{key}/last"]), (eid, cam)
        n += 1
    assert n == 2 * N
    for eid, e in eps.items():
        rep = report["episodes"][eid]
        assert rep["task_type"] == "str"
        assert e.task == rep["task"] == ["pick the red cup", "put the bowl away"][int(eid) % 2]
        assert e.length == rep["length"]
        expected = Outcome.success if any(rep["next.success"]) else Outcome.failure
        assert e.recorded_outcome == expected
    assert report["tasks_index_types"] == ["str"]


@pytest.mark.parametrize("codec", list(CODECS))
def test_our_dataset_loads_in_lerobot(work, codec):
    report, frames = load_dump(work, f"ours-{codec}")
    root = work[f"ours-{codec}"]
    ds = open_episodes(root)
    eps = ds.episodes()
    assert report["num_episodes"] == N
    assert report["num_frames"] == sum(4 + i for i in range(N))
    assert report["camera_keys"] == ["observation.images.front", "observation.images.wrist"]
    for e in eps:
        i = int(e.id)
        rec = recording(i, n=4 + i)
        rep = report["episodes"][e.id]
        assert rep["task"] == rec.task and rep["task_type"] == "str"
        assert rep["next.success"] == [False] * (e.length - 1) + [rec.outcome is Outcome.success]
        np.testing.assert_array_equal(frames[f"{e.id}/observation.state/first"], rec.state[0])
        for k, cam in enumerate(e.cameras):
            key = f"observation.images.{cam}"
            first, last = frames[f"{e.id}/{key}/first"], frames[f"{e.id}/{key}/last"]
            assert np.array_equal(first, e.first_frame(cam))  # lerobot decodes what we decode
            assert np.array_equal(last, e.last_frame(cam))
            assert np.abs(first.astype(int) - image(i, k, 0)).mean() < 4  # and what we wrote
    delta = report["delta"]
    assert delta["frames_shape"] == [2, 3, 32, 48] and delta["state_shape"] == [3, 3]
    assert delta["first_frame_is_pad"] == [True, False]
    assert delta["first_state_is_pad"] == [True, False, False]
    assert delta["mid_frame_is_pad"] == [False, False]
    e0 = eps[0]
    assert np.array_equal(frames["delta/frames"][0], e0.frame("front", 0))
    assert np.array_equal(frames["delta/frames"][1], e0.frame("front", 1))
    np.testing.assert_array_equal(frames["delta/state"], recording(0, n=4).state[0:3])
    # The labels we wrote before lerobot loaded the dataset are intact.
    assert eps[1].label.outcome is Outcome.failure and eps[1].label.source == "human:compat"
    assert eps[1].inventory.names == {"red_cup", "block_1"}
    assert eps[0].label is None and eps[0].inventory.source == "sim"
