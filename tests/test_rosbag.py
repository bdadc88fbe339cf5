"""ROS 2 bags in MCAP storage: the real bags in shared/testdata (no cameras), and camera bags
written here with mcap-ros2-support, their schemas built from the real .msg definitions."""

from __future__ import annotations

import hashlib
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.writer import Writer

from stagecraft_cli.episodes import open_episodes
from stagecraft_cli.episodes.mcap_episode import decode_compressed, encode_jpeg
from stagecraft_cli.episodes.mcap_folder import McapEpisodes
from stagecraft_cli.episodes.model import Label, LabelRecord, Outcome
from stagecraft_cli.episodes.rosbag import camera_name
from stagecraft_cli.errors import BadInput

TESTDATA = Path(__file__).resolve().parents[2] / "shared" / "testdata"
if not TESTDATA.is_dir():
    TESTDATA = Path("/work/shared/testdata")
BAGS = TESTDATA / "rosbag2"
MSGS = TESTDATA / "ros2_msgs"

_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
               "int32", "uint32", "int64", "uint64", "string", "wstring"}
_BUILTIN = {"builtin_interfaces/Time", "builtin_interfaces/Duration"}
TF_MESSAGE = "geometry_msgs/TransformStamped[] transforms\n"  # tf2_msgs/TFMessage


def _deps(pkg: str, text: str) -> list[str]:
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        ftype = re.split(r"[\[<]", line.split()[0], maxsplit=1)[0]
        if ftype in _PRIMITIVES:  # constants have primitive types too
            continue
        full = ftype if "/" in ftype else f"{pkg}/{ftype}"
        if full not in _BUILTIN:
            out.append(full)
    return out


def ros2_schema(full_type: str, text: str | None = None) -> str:
    """The ros2msg schema text for ``pkg/msg/Type``: its .msg text, then each dependency after a
    line of 80 '=' and ``MSG: pkg/Type`` (what rosbag2 writes)."""
    pkg, _, name = full_type.split("/")
    main = text if text is not None else (MSGS / pkg / "msg" / f"{name}.msg").read_text()
    seen: list[str] = []
    todo = _deps(pkg, main)
    while todo:
        dep = todo.pop(0)
        if dep in seen:
            continue
        seen.append(dep)
        dpkg, dname = dep.split("/")
        todo.extend(_deps(dpkg, (MSGS / dpkg / "msg" / f"{dname}.msg").read_text()))
    parts = [main]
    for dep in seen:
        dpkg, dname = dep.split("/")
        parts.append("=" * 80 + f"\nMSG: {dep}\n" + (MSGS / dpkg / "msg" / f"{dname}.msg")
                     .read_text())
    return "\n".join(parts)


H, W = 24, 32
T0 = 1_700_000_000_000_000_000
DT = 100_000_000  # 10 Hz


def _rgb(i: int, k: int = 0) -> np.ndarray:
    """Smooth, no wrap-around (JPEG keeps it close); ``k`` tells cameras apart."""
    y, x = np.mgrid[0:H, 0:W]
    return np.stack([x * 5 + i * 3, y * 6 + k * 50, np.full_like(x, 30 + 10 * i)],
                    axis=2).astype(np.uint8)


def _depth_mm(i: int) -> np.ndarray:
    y, x = np.mgrid[0:H, 0:W]
    return (600 + 3 * x + 2 * y + 10 * i).astype(np.uint16)


def _header(t: int, frame: str) -> dict:
    return {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": frame}


def write_camera_bag(path: Path, *, n: int = 6, extra: bool = True) -> Path:
    """A ROS 2 bag with colour (rgb8), depth (16UC1), a JPEG wrist camera at half rate,
    CameraInfo, JointState, /tf_static and (with ``extra``) a channel that does not decode."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        w = Writer(f)
        image = w.register_msgdef("sensor_msgs/msg/Image", ros2_schema("sensor_msgs/msg/Image"))
        comp = w.register_msgdef("sensor_msgs/msg/CompressedImage",
                                 ros2_schema("sensor_msgs/msg/CompressedImage"))
        info = w.register_msgdef("sensor_msgs/msg/CameraInfo",
                                 ros2_schema("sensor_msgs/msg/CameraInfo"))
        joints = w.register_msgdef("sensor_msgs/msg/JointState",
                                   ros2_schema("sensor_msgs/msg/JointState"))
        tf = w.register_msgdef("tf2_msgs/msg/TFMessage",
                               ros2_schema("tf2_msgs/msg/TFMessage", TF_MESSAGE))
        T = np.eye(4)
        T[:3, 3] = [0.1, 0.2, 0.3]
        w.write_message("/tf_static", tf, {"transforms": [
            {"header": _header(T0, "base_link"), "child_frame_id": "cam_link",
             "transform": {"translation": {"x": 0.1, "y": 0.2, "z": 0.3},
                           "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}},
            {"header": _header(T0, "cam_link"), "child_frame_id": "cam_color_optical_frame",
             "transform": {"translation": {"x": 0.0, "y": 0.0, "z": 0.05},
                           # optical frame: z forward = cam_link's x, x right = -y
                           "rotation": {"x": -0.5, "y": 0.5, "z": -0.5, "w": 0.5}}},
        ]}, log_time=T0, publish_time=T0)
        if extra:
            bad = w.register_msgdef("example_interfaces/srv/AddTwoInts_Event",
                                    "int64 a\nint64 b\n---\nint64 sum\n")
            # a raw channel through the mcap writer underneath (the ROS writer would not encode)
            cid = w._writer.register_channel(topic="/add_two_ints/_service_event",
                                             message_encoding="cdr", schema_id=bad.id)
            w._writer.add_message(channel_id=cid, log_time=T0, publish_time=T0, sequence=0,
                                  data=b"\x00\x01\x00\x00" + bytes(24))
        for i in range(n):
            t = T0 + i * DT
            w.write_message("/cam/color/image_raw", image, {
                "header": _header(t, "cam_color_optical_frame"), "height": H, "width": W,
                "encoding": "rgb8", "is_bigendian": 0, "step": W * 3,
                "data": _rgb(i).tobytes()}, log_time=t, publish_time=t)
            w.write_message("/cam/aligned_depth_to_color/image_raw", image, {
                "header": _header(t, "cam_color_optical_frame"), "height": H, "width": W,
                "encoding": "16UC1", "is_bigendian": 0, "step": W * 2,
                "data": _depth_mm(i).tobytes()}, log_time=t + 1000, publish_time=t)
            w.write_message("/cam/color/camera_info", info, {
                "header": _header(t, "cam_color_optical_frame"), "height": H, "width": W,
                "distortion_model": "plumb_bob", "d": [0.01, -0.02, 0.0, 0.0, 0.003],
                "k": [30.0, 0.0, 16.0, 0.0, 31.0, 12.0, 0.0, 0.0, 1.0],
                "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                "p": [30.0, 0, 16.0, 0, 0, 31.0, 12.0, 0, 0, 0, 1.0, 0],
                "binning_x": 0, "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0,
                        "do_rectify": False}}, log_time=t, publish_time=t)
            if i % 2 == 0:
                w.write_message("/wrist/image_raw/compressed", comp, {
                    "header": _header(t, "wrist_optical"), "format": "jpeg",
                    "data": encode_jpeg(_rgb(i, 1), 95)}, log_time=t + 2000, publish_time=t)
            w.write_message("/joint_states", joints, {
                "header": _header(t, ""), "name": ["j1", "j2"], "position": [0.1 * i, -0.1 * i],
                "velocity": [], "effort": []}, log_time=t, publish_time=t)
        w.finish()
    return path


# ---- naming ---------------------------------------------------------------------------------

@pytest.mark.parametrize("topic, depth, name", [
    ("/cam/color/image_raw", False, "cam"),
    ("/cam/aligned_depth_to_color/image_raw", True, "cam"),
    ("/cam/depth/image_rect_raw", True, "cam"),
    ("/wrist/image_raw/compressed", False, "wrist"),
    ("/robot/front_camera/rgb/image", False, "robot_front_camera"),
    ("/image_raw", False, "camera"),
    ("/camera/image", False, "camera"),
])
def test_camera_names(topic, depth, name):
    assert camera_name(topic, depth=depth) == name


# ---- the real bags --------------------------------------------------------------------------

def _tree_digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        h.update(str(p.relative_to(root)).encode())
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()


def test_real_bags_list_topics_and_say_there_is_no_camera():
    before = _tree_digest(BAGS)
    eps = open_episodes(BAGS)
    got = {e.id: e for e in eps.episodes()}
    assert set(got) == {"bag_with_topics_and_service_events", "topics_and_services", "cdr_test",
                        "talker"}
    assert eps.skipped == []
    for ep in got.values():
        assert ep.cameras == [] and ep.length == 0 and ep.source.format == "ros2-mcap"
        assert ep.metadata["profile"] == "ros2" and ep.metadata["topics"]
    talker = {t["topic"]: t for t in got["talker"].metadata["topics"]}
    assert talker["/topic"] == {"topic": "/topic", "type": "std_msgs/msg/String",
                                "messages": 10, "decodes": True, "error": None}
    svc = {t["topic"]: t for t in got["topics_and_services"].metadata["topics"]}
    assert svc["/add_two_ints/_service_event"]["decodes"] is False
    assert svc["/parameter_events"]["decodes"] is True
    no_cam = [w for w in eps.warnings if "no camera topic" in w]
    assert len(no_cam) == 4 and any("/topic (std_msgs/msg/String, 10 msgs)" in w for w in no_cam)
    skipped = [w for w in eps.warnings if "skipped" in w]
    assert any("/add_two_ints/_service_event" in w and "does not parse" in w for w in skipped)
    assert any("/test_service1/_service_event" in w for w in skipped)
    assert list(eps.first_frames()) == []
    assert eps.label_store().read() == {}
    assert _tree_digest(BAGS) == before  # read-only: nothing written there


def test_real_bag_folder_without_and_with_metadata_yaml():
    (ep,) = open_episodes(BAGS / "talker").episodes()
    assert ep.id == "talker" and len(ep.source.files) == 1
    (ep,) = open_episodes(BAGS / "talker" / "talker.mcap").episodes()
    assert ep.id == "talker"  # a file of a rosbag2 folder is that bag
    (ep,) = open_episodes(BAGS / "bags" / "topics_and_services.mcap").episodes()
    assert ep.id == "topics_and_services"  # no metadata.yaml: the file is the bag


def test_labels_of_a_real_bag_go_to_a_sidecar(tmp_path):
    bag = tmp_path / "talker"
    shutil.copytree(BAGS / "talker", bag)
    for p in bag.iterdir():
        p.chmod(0o644)
    data = (bag / "talker.mcap").read_bytes()
    rec = LabelRecord(label=Label(outcome=Outcome.failure, source="human:t"))
    open_episodes(bag).label_store().write({"talker": rec})
    assert (bag / "talker.mcap").read_bytes() == data  # the user's bag is not rewritten
    assert (bag / "stagecraft_labels.json").is_file()
    eps = open_episodes(bag)
    assert eps.label_store().read() == {"talker": rec}
    assert eps.episodes()[0].label == rec.label


# ---- generated camera bags ------------------------------------------------------------------

@pytest.fixture(scope="module")
def camera_bag(tmp_path_factory) -> Path:
    return write_camera_bag(tmp_path_factory.mktemp("bags") / "run1.mcap")


def test_camera_bag_auto_choice(camera_bag):
    eps = McapEpisodes(camera_bag)
    (ep,) = eps.episodes()
    assert ep.id == "run1" and ep.cameras == ["cam", "wrist"] and ep.depth_cameras == ["cam"]
    assert ep.length == 6 and ep.fps == pytest.approx(10.0)
    assert ep.metadata["camera_topics"] == {"cam": "/cam/color/image_raw",
                                            "wrist": "/wrist/image_raw/compressed"}
    assert ep.metadata["depth_topics"] == {"cam": "/cam/aligned_depth_to_color/image_raw"}
    assert any("/add_two_ints/_service_event" in w and "skipped" in w for w in eps.warnings)
    for i in (0, 3, 5):
        np.testing.assert_array_equal(ep.frame("cam", i), _rgb(i))
        d = ep.depth("cam", i)
        assert d.dtype == np.float32
        np.testing.assert_array_equal(d, _depth_mm(i).astype(np.float32) * np.float32(0.001))
    # the wrist camera runs at 5 Hz: frame i is its message nearest in time
    for i, j in ((0, 0), (1, 0), (2, 2), (3, 2), (5, 4)):
        got = ep.frame("wrist", i).astype(int)
        assert np.abs(got - _rgb(j, 1)).mean() < 2.0
    np.testing.assert_array_equal(ep.last_frame("cam"), _rgb(5))


def test_camera_bag_calibration_and_pose(camera_bag):
    (ep,) = McapEpisodes(camera_bag).episodes()
    cal = ep.calibration["cam"]
    assert (cal.width, cal.height, cal.fx, cal.fy, cal.cx, cal.cy) == (W, H, 30, 31, 16, 12)
    assert cal.distortion_model == "plumb_bob" and cal.distortion == [0.01, -0.02, 0, 0, 0.003]
    assert cal.frame_id == "cam_color_optical_frame"
    assert cal.depth_scale == 0.001  # its depth topic stores millimetres (16UC1)
    T = cal.transform()
    # base_link -> cam_link (translation) -> optical frame (z forward along cam_link's x)
    np.testing.assert_allclose(T[:3, 3], [0.1, 0.2, 0.35], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [1, 0, 0], atol=1e-12)  # optical z = base x
    np.testing.assert_allclose(T[:3, 0], [0, -1, 0], atol=1e-12)  # optical x = base -y
    assert "wrist" not in ep.calibration


def test_camera_bag_joint_states(camera_bag):
    (ep,) = McapEpisodes(camera_bag).episodes()
    s = ep.access.states()
    assert s.names == ["j1", "j2"]
    np.testing.assert_allclose(s.values[:, 0], 0.1 * np.arange(6))
    np.testing.assert_array_equal(s.t_ns, np.arange(6) * DT)


def test_camera_topics_option(camera_bag):
    (ep,) = McapEpisodes(camera_bag, camera_topics=["/wrist/image_raw/compressed"]).episodes()
    assert ep.cameras == ["wrist"] and ep.depth_cameras == [] and ep.length == 3
    assert np.abs(ep.frame("wrist", 1).astype(int) - _rgb(2, 1)).mean() < 2.0
    (ep,) = McapEpisodes(camera_bag, camera_topics=[
        "front=/cam/color/image_raw", "front=/cam/aligned_depth_to_color/image_raw"]).episodes()
    assert ep.cameras == ["front"] and ep.depth_cameras == ["front"]
    assert "front" in ep.calibration
    with pytest.raises(BadInput, match=r"'/nope'.*image topics: /cam/aligned_depth"):
        McapEpisodes(camera_bag, camera_topics=["/nope"]).episodes()


def test_first_frames_of_camera_bags(camera_bag, tmp_path):
    root = tmp_path / "many"
    root.mkdir()
    shutil.copy(camera_bag, root / "a.mcap")
    write_camera_bag(root / "b" / "b.mcap", n=2, extra=False)
    got = [(e, c) for e, c, _img in McapEpisodes(root).first_frames()]
    assert got == [("a", "cam"), ("a", "wrist"), ("b", "cam"), ("b", "wrist")]
    frames = {(e, c): img for e, c, img in McapEpisodes(root).first_frames(["wrist"])}
    assert set(frames) == {("a", "wrist"), ("b", "wrist")}
    np.testing.assert_array_equal(frames["a", "wrist"],
                                  decode_compressed(encode_jpeg(_rgb(0, 1), 95)))


def test_more_encodings(tmp_path):
    """bgr8, mono8 colour; 32FC1 depth; an image topic whose encoding is unsupported."""
    path = tmp_path / "enc.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        image = w.register_msgdef("sensor_msgs/msg/Image", ros2_schema("sensor_msgs/msg/Image"))
        rgb = _rgb(1)
        depth_m = (_depth_mm(1).astype(np.float32) / 1000).astype("<f4")
        msgs = {
            "/bgr/image_raw": ("bgr8", rgb[..., ::-1].tobytes(), W * 3),
            "/mono/image_raw": ("mono8", rgb[..., 0].tobytes(), W),
            "/bgr/depth/image_raw": ("32FC1", depth_m.tobytes(), W * 4),
            "/yuv/image_raw": ("yuv422", bytes(W * H * 2), W * 2),
        }
        for topic, (enc, data, step) in msgs.items():
            w.write_message(topic, image, {
                "header": _header(T0, "f"), "height": H, "width": W, "encoding": enc,
                "is_bigendian": 0, "step": step, "data": data}, log_time=T0, publish_time=T0)
        w.finish()
    eps = McapEpisodes(path)
    (ep,) = eps.episodes()
    assert ep.cameras == ["bgr", "mono"] and ep.depth_cameras == ["bgr"]
    np.testing.assert_array_equal(ep.first_frame("bgr"), rgb)
    np.testing.assert_array_equal(ep.first_frame("mono"), np.repeat(rgb[..., :1], 3, axis=2))
    np.testing.assert_array_equal(ep.depth("bgr", 0), depth_m)
    assert any("/yuv/image_raw" in w and "yuv422" in w for w in eps.warnings)


def test_truncated_bag_offers_recovery(camera_bag, tmp_path):
    p = tmp_path / "cut.mcap"
    p.write_bytes(camera_bag.read_bytes()[:-300])
    with pytest.raises(BadInput, match="not finished.*recoverable.*--recover"):
        McapEpisodes(p).episodes()
    (ep,) = McapEpisodes(p, recover=True).episodes()
    assert ep.cameras == ["cam", "wrist"] and ep.length == 6
