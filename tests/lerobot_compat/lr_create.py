"""Run in .venv-lerobot: write a small dataset with the real lerobot (2 video cameras).

    python lr_create.py EPISODES CODEC:ROOT [CODEC:ROOT ...]

CODEC is lerobot's vcodec ("h264" or "libsvtav1"); several datasets in one process save the
torch import. Frames are smooth gradients plus a moving
square, seeded, so they compress well; tasks alternate between two strings; next.success is true
on the last frame of even episodes.
"""

import sys

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

H, W = 48, 64
TASKS = ["pick the red cup", "put the bowl away"]


def image(ep: int, cam: int, i: int) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.empty((H, W, 3), np.uint8)
    img[..., 0] = (xx * 3 + ep * 20 + i * 4) % 200
    img[..., 1] = (yy * 4 + cam * 60) % 200
    img[..., 2] = 40 + 30 * cam + 10 * ep % 150
    x0 = 4 + 5 * i
    img[8:20, x0:x0 + 12] = (250, 250, 30 + 50 * cam)
    return img


def create(root: str, vcodec: str, episodes: int) -> None:
    features = {
        "observation.state": {"dtype": "float32", "shape": (3,), "names": ["j0", "j1", "j2"]},
        "action": {"dtype": "float32", "shape": (3,), "names": ["j0", "j1", "j2"]},
        "observation.images.front": {"dtype": "video", "shape": (H, W, 3),
                                     "names": ["height", "width", "channels"]},
        "observation.images.wrist": {"dtype": "video", "shape": (H, W, 3),
                                     "names": ["height", "width", "channels"]},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    }
    ds = LeRobotDataset.create("local/compat", fps=10, features=features, root=root,
                               vcodec=vcodec)
    rng = np.random.default_rng(0)
    for ep in range(episodes):
        n = 4 + ep % 3
        for i in range(n):
            ds.add_frame({
                "observation.state": rng.random(3, dtype=np.float32),
                "action": rng.random(3, dtype=np.float32),
                "observation.images.front": image(ep, 0, i),
                "observation.images.wrist": image(ep, 1, i),
                "next.success": np.array([i == n - 1 and ep % 2 == 0]),
                "task": TASKS[ep % 2],
            })
        ds.save_episode(parallel_encoding=False)
    ds.finalize()


if __name__ == "__main__":
    for job in sys.argv[2:]:
        codec, root = job.split(":", 1)
        create(root, codec, int(sys.argv[1]))
