"""Run in .venv-lerobot: load a dataset with the real LeRobotDataset and dump what it returns.

    python lr_dump.py [--delta] ROOT OUT [ROOT OUT ...]

Writes OUT.npz (frames as uint8 HWC, keyed "<episode>/<key>/<first|last>", and the first
frame's state) and OUT.json (counts, tasks as returned, their Python type, delta-timestamp
shapes and padding). Offline: HF_HUB_OFFLINE=1 must be set by the caller.
"""

import json
import sys

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def to_uint8(t):
    a = t.numpy()
    if a.ndim == 4:  # delta timestamps: (k, C, H, W)
        return np.stack([to_uint8_chw(x) for x in a])
    return to_uint8_chw(a)


def to_uint8_chw(a):
    return np.round(np.transpose(a, (1, 2, 0)) * 255.0).astype(np.uint8)


def dump(root: str, out: str, delta: bool) -> None:
    plain = LeRobotDataset("local/test", root=root)
    meta = plain.meta
    keys = meta.video_keys + meta.image_keys
    arrays, report = {}, {"num_episodes": plain.num_episodes, "num_frames": plain.num_frames,
                          "fps": plain.fps, "camera_keys": keys, "episodes": {},
                          "tasks_index": [str(t) for t in meta.tasks.index],
                          "tasks_index_types": sorted({type(t).__name__ for t in meta.tasks.index})}
    for ep in range(meta.total_episodes):
        row = meta.episodes[ep]
        first, last = row["dataset_from_index"], row["dataset_to_index"] - 1
        a, b = plain[first], plain[last]
        for key in keys:
            arrays[f"{ep}/{key}/first"] = to_uint8(a[key])
            arrays[f"{ep}/{key}/last"] = to_uint8(b[key])
        arrays[f"{ep}/observation.state/first"] = a["observation.state"].numpy()
        report["episodes"][str(ep)] = {
            "task": a["task"], "task_type": type(a["task"]).__name__,
            "length": row["length"], "tasks": list(row["tasks"]),
            "next.success": [bool(plain[i]["next.success"]) for i in range(first, last + 1)]
            if "next.success" in meta.features else None,
        }
    if delta:
        fps = plain.fps
        dt = {keys[0]: [-1 / fps, 0.0], "observation.state": [-1 / fps, 0.0, 1 / fps],
              "action": [0.0, 1 / fps]}
        ds = LeRobotDataset("local/test", root=root, delta_timestamps=dt)
        start = meta.episodes[0]["dataset_from_index"]
        first, mid = ds[start], ds[start + 1]
        report["delta"] = {
            "frames_shape": list(mid[keys[0]].shape),
            "state_shape": list(mid["observation.state"].shape),
            "first_frame_is_pad": first[f"{keys[0]}_is_pad"].tolist(),
            "first_state_is_pad": first["observation.state_is_pad"].tolist(),
            "mid_frame_is_pad": mid[f"{keys[0]}_is_pad"].tolist(),
            "mid_state_is_pad": mid["observation.state_is_pad"].tolist(),
        }
        arrays["delta/frames"] = to_uint8(mid[keys[0]])
        arrays["delta/state"] = mid["observation.state"].numpy()
    np.savez(out + ".npz", **arrays)
    with open(out + ".json", "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--delta"]
    for root, out in zip(args[::2], args[1::2], strict=True):
        dump(root, out, "--delta" in sys.argv)
