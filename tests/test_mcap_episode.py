"""StageCraft's own MCAP episode layout: writer -> reader round trip, Foxglove schemas, crash
recovery, label amending, bad input."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, SeekingReader

from stagecraft_cli.episodes import open_episodes
from stagecraft_cli.episodes.mcap_amend import AmendError, append_metadata, recover_file
from stagecraft_cli.episodes.mcap_episode import (
    EPISODE_METADATA,
    LABEL_METADATA,
    McapEpisodeWriter,
    McapFolderWriter,
    ProtoSchema,
    depth_to_mm,
    quaternion_to_rotation,
    rotation_to_quaternion,
    write_episode,
)
from stagecraft_cli.episodes.mcap_folder import McapEpisodes
from stagecraft_cli.episodes.mcap_index import McapIndex, McapTruncated
from stagecraft_cli.episodes.model import (
    CameraCalibration,
    Inventory,
    Label,
    LabelRecord,
    Outcome,
)
from stagecraft_cli.episodes.recording import EpisodeRecording
from stagecraft_cli.errors import BadInput, EpisodeError

H, W = 48, 64
START = 1_700_000_000_000_000_000


def _rot(axis: str, deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _pose() -> list[list[float]]:
    T = np.eye(4)
    T[:3, :3] = _rot("z", 30) @ _rot("x", -120)
    T[:3, 3] = [0.6, -0.2, 0.9]
    return T.tolist()


def _image(i: int, cam: int = 0) -> np.ndarray:
    """Smooth images (JPEG keeps them close) that change from frame to frame."""
    y, x = np.mgrid[0:H, 0:W]
    r = x * 3 + i * 2
    g = y * 4 + cam * 40
    b = np.full_like(x, i * 9 + 40)
    return np.stack([r, g, b], axis=2).astype(np.uint8)


def _depth(i: int) -> np.ndarray:
    y, x = np.mgrid[0:H, 0:W]
    d = (0.5 + 0.001 * (x + y) + 0.01 * i).astype(np.float32)
    d[0, 0] = np.nan  # invalid pixels come back as 0
    d[0, 1] = 0.0
    return d


def _recording(eid: str = "ep_000", n: int = 12, fps: float = 10.0,
               outcome: Outcome | None = Outcome.success) -> EpisodeRecording:
    cal = {
        "front": CameraCalibration(width=W, height=H, fx=55.0, fy=56.0, cx=31.5, cy=23.5,
                                   base_T_camera=_pose()),
        "wrist": CameraCalibration(width=W, height=H, fx=40.0, fy=40.0, cx=32.0, cy=24.0,
                                   distortion_model="plumb_bob",
                                   distortion=[0.1, -0.05, 0.001, 0.002, 0.0]),
    }
    return EpisodeRecording(
        id=eid, task="put the cup in the bin", fps=fps,
        images={"front": [_image(i, 0) for i in range(n)],
                "wrist": [_image(i, 1) for i in range(n)]},
        depth={"front": [_depth(i) for i in range(n)]},
        state=np.arange(n * 3, dtype=np.float32).reshape(n, 3) / 10,
        action=np.arange(n * 2, dtype=np.float32).reshape(n, 2) / 7,
        state_names=["j1", "j2", "gripper"], action_names=["dx", "grip"],
        calibration=cal, outcome=outcome, outcome_source="sim",
        inventory=Inventory.from_names(["red_cup", "bin"], "sim"),
        metadata={"seed": 7, "preset": "tabletop"})


@pytest.fixture(scope="module")
def episode_file(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("eps")
    w = McapFolderWriter(root, start_time_ns=START)
    w.add(_recording())
    w.close()
    return root / "ep_000.mcap"


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _s, c, m in
                NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False)]


# ---- round trip ---------------------------------------------------------------------------------

def test_round_trip_metadata_and_frames(episode_file):
    rec = _recording()
    eps = McapEpisodes(episode_file)
    (ep,) = eps.episodes()
    assert eps.format == "mcap" and eps.skipped == [] and eps.warnings == []
    assert ep.id == "ep_000" and ep.task == rec.task and ep.fps == 10.0 and ep.length == 12
    assert ep.cameras == ["front", "wrist"] and ep.depth_cameras == ["front"]
    assert ep.recorded_outcome == Outcome.success and ep.label is None
    assert ep.inventory.names == {"red_cup", "bin"} and ep.inventory.source == "sim"
    assert ep.metadata["seed"] == 7 and ep.metadata["preset"] == "tabletop"
    assert ep.metadata["state_names"] == ["j1", "j2", "gripper"]
    assert ep.metadata["complete"] is True
    assert ep.source.format == "mcap" and ep.source.path == str(episode_file)
    for i in (0, 5, ep.length - 1):
        for k, cam in enumerate(ep.cameras):
            got = ep.frame(cam, i).astype(int)
            assert got.shape == (H, W, 3)
            assert np.abs(got - _image(i, k)).mean() < 2.0  # JPEG q90
    np.testing.assert_allclose(ep.last_frame("front"), ep.frame("front", 11))
    assert ep.depth("wrist", 0) is None


def test_depth_round_trip_is_exact_in_millimetres(episode_file):
    (ep,) = McapEpisodes(episode_file).episodes()
    for i in (0, 11):
        got = ep.depth("front", i)
        assert got.dtype == np.float32 and got.shape == (H, W)
        want = depth_to_mm(_depth(i)).astype(np.float32) * np.float32(0.001)
        np.testing.assert_array_equal(got, want)
        assert got[0, 0] == 0 and got[0, 1] == 0  # NaN and 0 are invalid
        assert np.abs(got[1:, 1:] - _depth(i)[1:, 1:]).max() <= 0.0005 + 1e-6


def test_calibration_and_pose_round_trip(episode_file):
    rec = _recording()
    (ep,) = McapEpisodes(episode_file).episodes()
    front, wrist = ep.calibration["front"], ep.calibration["wrist"]
    src = rec.calibration["front"]
    assert (front.width, front.height, front.fx, front.fy, front.cx, front.cy) == \
        (src.width, src.height, src.fx, src.fy, src.cx, src.cy)
    assert front.distortion_model == "none" and front.distortion == []
    np.testing.assert_allclose(front.transform(), np.asarray(_pose()), atol=1e-12)
    assert front.frame_id == "front_optical_frame" and front.depth_scale == 0.001
    assert wrist.distortion_model == "plumb_bob"
    assert wrist.distortion == [0.1, -0.05, 0.001, 0.002, 0.0]
    assert wrist.base_T_camera is None  # no pose was given


@pytest.mark.parametrize("R", [
    _rot("x", 180), _rot("y", 180), _rot("z", 180),            # quaternion w = 0
    np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1]]),            # a half turn about (1,-1,0)
    np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),            # zero x/y/z components
], ids=["x180", "y180", "z180", "diag180", "x90"])
def test_camera_pose_round_trips_for_half_turns(tmp_path, R):
    """Protobuf omits zero fields: a quaternion with w = 0 must not come back as w = 1."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [0.5, 0.0, 1.0]
    rec = _recording(n=2)
    rec.calibration["front"] = rec.calibration["front"].model_copy(
        update={"base_T_camera": T.tolist()})
    path = write_episode(tmp_path / "ep.mcap", rec)
    (ep,) = McapEpisodes(path).episodes()
    np.testing.assert_allclose(ep.calibration["front"].transform(), T, atol=1e-12)


def test_joint_states_and_actions_round_trip(episode_file):
    rec = _recording()
    (ep,) = McapEpisodes(episode_file).episodes()
    s = ep.access.states()
    assert s.names == rec.state_names
    np.testing.assert_allclose(s.values, rec.state, rtol=1e-6)
    np.testing.assert_array_equal(s.t_ns, np.arange(12) * 100_000_000)
    a = ep.access.actions()
    assert a.names == rec.action_names
    np.testing.assert_allclose(a.values, rec.action, rtol=1e-6)


def test_first_frames_matches_frame_zero(episode_file):
    eps = McapEpisodes(episode_file)
    got = {(e, c): img for e, c, img in eps.first_frames()}
    assert set(got) == {("ep_000", "front"), ("ep_000", "wrist")}
    (ep,) = eps.episodes()
    np.testing.assert_array_equal(got["ep_000", "front"], ep.first_frame("front"))
    assert [c for _e, c, _i in eps.first_frames(["wrist"])] == ["wrist"]


def test_open_episodes_dispatches_folder_and_file(episode_file):
    for p in (episode_file, episode_file.parent):
        s = open_episodes(p)
        assert [e.id for e in s.episodes()] == ["ep_000"]


# ---- Foxglove conventions -----------------------------------------------------------------------

def test_topics_and_schemas_are_what_foxglove_expects(episode_file):
    with open(episode_file, "rb") as f:
        r = SeekingReader(f)
        summary = r.get_summary()
        header = r.get_header()
        topics = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name,
                            summary.schemas[c.schema_id].encoding)
                  for c in summary.channels.values()}
        names = [m.name for m in r.iter_metadata()]
    assert header.profile == ""
    assert topics == {
        "/camera/front/image": ("protobuf", "foxglove.CompressedImage", "protobuf"),
        "/camera/wrist/image": ("protobuf", "foxglove.CompressedImage", "protobuf"),
        "/camera/front/depth": ("protobuf", "foxglove.RawImage", "protobuf"),
        "/camera/front/calibration": ("protobuf", "foxglove.CameraCalibration", "protobuf"),
        "/camera/wrist/calibration": ("protobuf", "foxglove.CameraCalibration", "protobuf"),
        "/tf": ("protobuf", "foxglove.FrameTransforms", "protobuf"),
        "/joint_states": ("json", "stagecraft.JointState", "jsonschema"),
        "/action": ("json", "stagecraft.Action", "jsonschema"),
    }
    assert names == [EPISODE_METADATA, EPISODE_METADATA]
    idx = McapIndex.open(episode_file)
    for c in idx.channels.values():
        s = idx.schema_for(c)
        if s.encoding == "jsonschema":
            schema = json.loads(s.data)
            assert schema["type"] == "object" and schema["title"] == s.name


def test_message_fields_follow_foxglove_conventions(episode_file):
    from stagecraft_cli.episodes.mcap_episode import decode_message

    idx = McapIndex.open(episode_file)
    ch = idx.channels_by_topic()
    first = idx.first_messages([ch[t].id for t in ch])
    msg = {t: decode_message(idx, ch[t].id, first[ch[t].id].data) for t in ch}
    img, depth = msg["/camera/front/image"], msg["/camera/front/depth"]
    cal, tf = msg["/camera/front/calibration"], msg["/tf"]
    assert img["format"] == "jpeg" and img["data"][:2] == b"\xff\xd8"
    # image, depth and calibration share the camera's optical frame, which /tf places in base
    assert img["frame_id"] == depth["frame_id"] == cal["frame_id"] == "front_optical_frame"
    assert depth["encoding"] == "16UC1" and depth["step"] == 2 * W
    assert (depth["width"], depth["height"]) == (W, H)
    assert cal["K"] == [55.0, 0.0, 31.5, 0.0, 56.0, 23.5, 0.0, 0.0, 1.0]  # row-major
    assert cal["P"] == [55.0, 0.0, 31.5, 0.0, 0.0, 56.0, 23.5, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert cal["R"] == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    assert (cal["width"], cal["height"]) == (W, H)
    (tr,) = tf["transforms"]
    assert tr["parent_frame_id"] == "base" and tr["child_frame_id"] == "front_optical_frame"
    # translation = the camera origin in base; rotation maps camera axes into base
    assert [tr["translation"][k] for k in "xyz"] == pytest.approx([0.6, -0.2, 0.9])
    q = tr["rotation"]
    R = quaternion_to_rotation(q["x"], q["y"], q["z"], q["w"])
    np.testing.assert_allclose(R, np.asarray(_pose())[:3, :3], atol=1e-12)
    # times: header timestamps equal log times
    m = first[ch["/camera/front/image"].id]
    assert m.log_time == START
    assert img.get("timestamp", {}).get("seconds", 0) * 10**9 + \
        img.get("timestamp", {}).get("nanos", 0) == START


def test_proto_decoder_reads_foxglove_sdk_encodings():
    """Our minimal protobuf decoder against messages encoded by foxglove-sdk itself."""
    from foxglove.messages import (
        CameraCalibration as FgCal,
    )
    from foxglove.messages import (
        FrameTransform,
        FrameTransforms,
        Quaternion,
        RawImage,
        Timestamp,
        Vector3,
    )

    cal = FgCal(timestamp=Timestamp(5, 7), frame_id="cam", width=640, height=480,
                distortion_model="plumb_bob", D=[0.1, 0.2, 0.0, 0.0, -0.3],
                K=[1.0, 0.0, 2.0, 0.0, 3.0, 4.0, 0.0, 0.0, 1.0])
    got = ProtoSchema(FgCal.get_schema().data).decode("foxglove.CameraCalibration", cal.encode())
    assert got["frame_id"] == "cam" and got["width"] == 640 and got["height"] == 480
    assert got["D"] == [0.1, 0.2, 0.0, 0.0, -0.3] and got["K"][4] == 3.0
    assert got["timestamp"] == {"seconds": 5, "nanos": 7}
    tf = FrameTransforms(transforms=[FrameTransform(
        parent_frame_id="a", child_frame_id="b", translation=Vector3(x=1.0, y=-2.0, z=3.5),
        rotation=Quaternion(x=0.0, y=0.0, z=0.6, w=0.8))])
    got = ProtoSchema(FrameTransforms.get_schema().data).decode("foxglove.FrameTransforms",
                                                               tf.encode())
    assert got["transforms"][0]["translation"] == {"x": 1.0, "y": -2.0, "z": 3.5}
    assert got["transforms"][0]["rotation"]["w"] == 0.8
    raw = RawImage(width=3, height=2, encoding="16UC1", step=6, data=bytes(range(12)))
    got = ProtoSchema(RawImage.get_schema().data).decode("foxglove.RawImage", raw.encode())
    assert got["data"] == bytes(range(12)) and got["step"] == 6


def test_quaternion_conversion_round_trips():
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = quaternion_to_rotation(*q)
        np.testing.assert_allclose(quaternion_to_rotation(*rotation_to_quaternion(R)), R,
                                   atol=1e-12)
    for R in (_rot("x", 180), _rot("y", 180), _rot("z", 180), np.eye(3)):
        np.testing.assert_allclose(quaternion_to_rotation(*rotation_to_quaternion(R)), R,
                                   atol=1e-12)


# ---- crash safety -------------------------------------------------------------------------------

CRASH_SCRIPT = textwrap.dedent("""
    import os, sys
    import numpy as np
    from stagecraft_cli.episodes.mcap_episode import McapEpisodeWriter
    w = McapEpisodeWriter(sys.argv[1], task="t", fps=10.0, start_time_ns=0)
    img = np.zeros((32, 32, 3), np.uint8)
    for i in range(int(sys.argv[2])):
        w.write_frame(i / 10.0, images={"cam": img + i}, state=[float(i)])
    os._exit(3)  # killed: no finish, no close
""")


def test_killed_writer_loses_at_most_the_last_second(tmp_path):
    out = tmp_path / "crash.mcap"
    r = subprocess.run([sys.executable, "-c", CRASH_SCRIPT, str(out), "45"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 3, r.stderr
    partial = tmp_path / "crash.mcap.partial"
    assert partial.exists() and not out.exists()
    with pytest.raises(EpisodeError) as e:
        McapEpisodes(partial).episodes()
    msg = str(e.value)
    assert str(partial) in msg and "not finished" in msg and "--recover" in msg
    assert "41 frames" in msg
    eps = McapEpisodes(partial, recover=True)
    (ep,) = eps.episodes()
    # frames at 0.0 .. 4.4 s, flushed each second: frames up to 4.0 s are on disk
    assert 45 - 10 <= ep.length < 45 and ep.length == 41
    assert any("recovered" in w for w in eps.warnings)
    assert ep.last_frame("cam")[0, 0, 0] == pytest.approx(40, abs=3)
    assert ep.metadata["complete"] is False and ep.metadata["recovered"]["chunks"] >= 4


def test_cut_file_recovers_complete_chunks(episode_file, tmp_path):
    data = episode_file.read_bytes()
    previous = None
    for cut in (len(data) - 5, len(data) - 400, len(data) // 2, len(data) // 4):
        p = tmp_path / "cut.mcap"
        p.write_bytes(data[:cut])
        with pytest.raises(McapTruncated):
            McapIndex.open(p)
        (ep,) = McapEpisodes(p, recover=True).episodes()
        assert ep.length <= 12
        if previous is not None:
            assert ep.length <= previous
        previous = ep.length
        if ep.length:
            np.testing.assert_array_equal(ep.first_frame("front"),
                                          McapEpisodes(episode_file).episodes()[0]
                                          .first_frame("front"))
            ep.last_frame("wrist")
    # a finished copy of a cut file reads without --recover
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: len(data) // 2])
    rec = recover_file(p, tmp_path / "fixed.mcap")
    (ep,) = McapEpisodes(tmp_path / "fixed.mcap").episodes()
    assert ep.length == min(rec.message_counts["/camera/front/image"],
                            rec.message_counts["/camera/wrist/image"])
    with open(tmp_path / "fixed.mcap", "rb") as f:
        assert len(list(SeekingReader(f).iter_messages())) == rec.messages


def test_summary_damage_only_loses_the_index(episode_file, tmp_path):
    data = bytearray(episode_file.read_bytes())
    p = tmp_path / "tail.mcap"
    p.write_bytes(bytes(data[:-3]))  # footer magic damaged: data section is whole
    (ep,) = McapEpisodes(p, recover=True).episodes()
    assert ep.length == 12 and ep.recorded_outcome == Outcome.success


# ---- labels amended into the file ---------------------------------------------------------------

def test_amend_labels_last_wins_and_every_message_is_kept(episode_file, tmp_path):
    p = tmp_path / "ep.mcap"
    shutil.copy(episode_file, p)
    before = _messages(p)
    mode = os.stat(p).st_mode
    store = McapEpisodes(p).label_store()
    assert store.read() == {}
    first = LabelRecord(label=Label(outcome=Outcome.failure, source="human:ann"))
    second = LabelRecord(label=Label(outcome=Outcome.success, source="human:bob", note="ok"),
                         inventory=Inventory.from_names(["red_cup"], "human:bob"))
    store.write({"ep_000": first})
    store.write({"ep_000": second})
    assert _messages(p) == before
    assert os.stat(p).st_mode == mode
    eps = McapEpisodes(p)
    assert eps.label_store().read() == {"ep_000": second}
    (ep,) = eps.episodes()
    assert ep.label == second.label and ep.inventory.names == {"red_cup"}
    assert ep.recorded_outcome == Outcome.success
    with open(p, "rb") as f:
        r = SeekingReader(f, validate_crcs=True)
        labels = [m for m in r.iter_metadata() if m.name == LABEL_METADATA]
        assert len(labels) == 2 and r.get_summary().statistics.metadata_count == 4
        assert len(list(r.iter_messages())) == len(before)
    with open(p, "rb") as f:
        streamed = [m.name for m in NonSeekingReader(f, validate_crcs=True).iter_metadata()]
    assert streamed == [EPISODE_METADATA, EPISODE_METADATA, LABEL_METADATA, LABEL_METADATA]
    assert [x.name for x in tmp_path.iterdir()] == ["ep.mcap"]  # no temp file left


def test_amend_keeps_summary_crc_and_offsets_valid(episode_file, tmp_path):
    import struct
    import zlib

    p = tmp_path / "ep.mcap"
    shutil.copy(episode_file, p)
    append_metadata(p, "x.test", {"k": "v"}, full_check=True)
    data = p.read_bytes()
    footer = data[-8 - 29:-8]
    summary_start, offsets_start, crc = struct.unpack_from("<QQI", footer, 9)
    assert zlib.crc32(data[summary_start:len(data) - 8 - 4]) == crc
    # every SummaryOffset points at a group of records with its opcode
    pos = offsets_start
    while data[pos] == 0x0E:
        op, start, length = struct.unpack_from("<BQQ", data, pos + 9)
        assert data[start] == op
        end = start
        while end < start + length:
            end += 9 + struct.unpack_from("<Q", data, end + 1)[0]
        assert end == start + length
        pos += 9 + 17
    with open(p, "rb") as f:
        r = SeekingReader(f)
        assert [m.metadata for m in r.iter_metadata() if m.name == "x.test"] == [{"k": "v"}]


def test_failed_amend_leaves_the_file_untouched(episode_file, tmp_path, monkeypatch):
    import stagecraft_cli.episodes.mcap_amend as amend

    p = tmp_path / "ep.mcap"
    shutil.copy(episode_file, p)
    before = p.read_bytes()

    def broken(*a, **k):
        raise amend.McapError("simulated failure")

    monkeypatch.setattr(amend, "_verify", broken)
    with pytest.raises(AmendError, match="unchanged"):
        append_metadata(p, LABEL_METADATA, {"record": "{}"})
    assert p.read_bytes() == before
    assert [x.name for x in tmp_path.iterdir()] == ["ep.mcap"]


def test_amend_refuses_an_unfinished_file(episode_file, tmp_path):
    p = tmp_path / "cut.mcap"
    data = episode_file.read_bytes()[:-200]
    p.write_bytes(data)
    with pytest.raises(AmendError, match="not finished"):
        append_metadata(p, LABEL_METADATA, {"record": "{}"})
    assert p.read_bytes() == data
    eps = McapEpisodes(p, recover=True)
    with pytest.raises(BadInput, match="unfinished"):
        eps.label_store().write({"ep_000": LabelRecord()})


def test_label_store_with_many_files(tmp_path):
    w = McapFolderWriter(tmp_path / "eps", start_time_ns=START)
    for i in range(3):
        w.add(_recording(f"ep_{i:03d}", n=3))
    w.close()
    eps = McapEpisodes(tmp_path / "eps")
    store = eps.label_store()
    rec = LabelRecord(label=Label(outcome=Outcome.failure, source="human:x"))
    with pytest.raises(BadInput, match="no episode 'nope'"):
        store.write({"ep_001": rec, "nope": rec})
    assert store.read() == {}  # nothing written
    store.write({"ep_001": rec, "ep_002": rec})
    assert set(McapEpisodes(tmp_path / "eps").label_store().read()) == {"ep_001", "ep_002"}
    labels = {e.id: e.outcome for e in eps.episodes()}
    assert labels == {"ep_000": Outcome.unknown, "ep_001": Outcome.failure,
                      "ep_002": Outcome.failure}


# ---- writers refuse to overwrite ----------------------------------------------------------------

def test_writers_refuse_to_overwrite(tmp_path):
    root = tmp_path / "eps"
    w = McapFolderWriter(root, start_time_ns=START)
    w.add(_recording("a", n=2))
    w.add(_recording("b", n=2))
    with pytest.raises(BadInput, match="already written"):
        w.add(_recording("a", n=2))
    w.close()
    with pytest.raises(BadInput, match="already holds 2"):
        McapFolderWriter(root)
    with pytest.raises(BadInput, match="already exists"):
        write_episode(root / "a.mcap", _recording("a", n=2))
    (root / "notes.mcap").write_bytes(b"not mine")
    w = McapFolderWriter(root, force=True, start_time_ns=START)
    w.add(_recording("a", n=3))
    w.close()
    # with force the folder holds exactly the new episodes; foreign files stay
    assert sorted(p.name for p in root.iterdir()) == ["a.mcap", "notes.mcap"]
    with pytest.raises(BadInput, match="cannot name a file"):
        McapFolderWriter(tmp_path / "other").add(_recording("../evil", n=2))


def test_writer_validates_frames(tmp_path):
    w = McapEpisodeWriter(tmp_path / "x.mcap", fps=10)
    with pytest.raises(BadInput, match="RGB uint8"):
        w.write_frame(0.0, images={"cam": np.zeros((4, 4), np.float32)})
    w.abort()
    assert list(tmp_path.iterdir()) == []
    w = McapEpisodeWriter(tmp_path / "x.mcap", fps=10)
    w.write_frame(0.1, images={"cam": np.zeros((4, 4, 3), np.uint8)})
    with pytest.raises(BadInput, match="backwards"):
        w.write_frame(0.05, images={"cam": np.zeros((4, 4, 3), np.uint8)})
    w.finish(outcome="failure")
    (ep,) = McapEpisodes(tmp_path / "x.mcap").episodes()
    assert ep.length == 1 and ep.recorded_outcome == Outcome.failure and ep.calibration == {}


# ---- bad input ----------------------------------------------------------------------------------

def test_bad_files_are_skipped_or_raise(episode_file, tmp_path):
    root = tmp_path / "mixed"
    root.mkdir()
    shutil.copy(episode_file, root / "good.mcap")
    (root / "fake.mcap").write_text("hello, I am not MCAP\n")
    (root / "cut.mcap").write_bytes(episode_file.read_bytes()[:3000])
    (root / "old.mcap.partial").write_bytes(episode_file.read_bytes()[:3000])
    eps = McapEpisodes(root)
    assert [e.id for e in eps.episodes()] == ["ep_000"]
    msgs = sorted(str(e) for e in eps.skipped)
    assert len(msgs) == 2
    assert msgs[0].startswith(str(root / "cut.mcap")) and "recoverable" in msgs[0]
    assert msgs[1].startswith(str(root / "fake.mcap")) and "not an MCAP file" in msgs[1]
    assert any("old.mcap.partial" in w and "unfinished" in w for w in eps.warnings)
    assert [x[0] for x in eps.first_frames()] == ["ep_000", "ep_000"]
    with pytest.raises(EpisodeError, match="cut.mcap: MCAP file is not finished"):
        McapEpisodes(root, strict=True).episodes()
    with pytest.raises(EpisodeError, match="not an MCAP file") as e:
        McapEpisodes(root / "fake.mcap").episodes()
    assert e.value.exit_code == 2 and "\n" not in str(e.value)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(BadInput, match="no .mcap files"):
        McapEpisodes(empty)
    with pytest.raises(BadInput, match="empty folder"):
        open_episodes(empty)
    (tmp_path / "zero.mcap").write_bytes(b"")
    with pytest.raises(EpisodeError, match="not an MCAP file"):
        McapEpisodes(tmp_path / "zero.mcap").episodes()


def test_duplicate_ids_are_made_unique(episode_file, tmp_path):
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        shutil.copy(episode_file, tmp_path / sub / "x.mcap")
    eps = McapEpisodes(tmp_path)
    assert [e.id for e in eps.episodes()] == ["ep_000", "b/x"]
    assert any("taken" in w for w in eps.warnings)


def test_amend_files_from_other_writers(tmp_path):
    """mcap's own Python writer, indexed and unindexed (no summary at all)."""
    from mcap.writer import IndexType, Writer

    for name, kw in (("indexed", {}),
                     ("bare", dict(use_chunking=False, use_statistics=False,
                                   index_types=IndexType.NONE, repeat_channels=False,
                                   repeat_schemas=False, use_summary_offsets=False))):
        p = tmp_path / f"{name}.mcap"
        with open(p, "wb") as f:
            w = Writer(f, **kw)
            w.start("", "test")
            sid = w.register_schema("s", "jsonschema", b"{}")
            cid = w.register_channel("/a", "json", sid)
            for i in range(5):
                w.add_message(cid, log_time=i, data=json.dumps({"i": i}).encode(),
                              publish_time=i)
            w.add_metadata("theirs", {"k": "v"})
            w.finish()
        before = _messages(p)
        append_metadata(p, "ours", {"a": "1"}, full_check=True)
        append_metadata(p, "ours", {"a": "2"}, full_check=True)
        assert _messages(p) == before
        idx = McapIndex.open(p)
        assert idx.last_metadata("ours") == {"a": "2"} and idx.last_metadata("theirs") == {"k": "v"}
        assert [json.loads(idx.message(cid, i).data)["i"] for i in (0, 4, -1)] == [0, 4, 4]
