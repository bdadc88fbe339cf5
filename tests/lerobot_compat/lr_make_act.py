"""Run in .venv-lerobot: make a small ACT checkpoint with random weights, and (optionally) the
action lerobot itself computes for one given observation.

    lr_make_act.py OUT_DIR [OBS.npz EXPECTED.npz]

The checkpoint is built offline from a config (no pretrained backbone: no download), with
normalisation stats around the Panda's home pose so that its random actions stay near it. It
has two cameras, ``observation.images.front`` and ``observation.images.wrist`` at 64x48, an
8-value ``observation.state`` and an 8-value ``action``: the simulator's layout at a quarter of
the recorded size, so the adapter must resize. Saved with ``save_pretrained`` (policy, pre- and
post-processors), as lerobot's training does.

With OBS.npz (keys ``front``, ``wrist``: RGB (192, 256, 3) uint8; ``state``: (8,) float32) the
script computes the action from lerobot's side alone: images averaged over 4x4 blocks (the
area resize of an exact quarter), lerobot's own inference steps, and writes it to EXPECTED.npz
(key ``action``).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.policies.act.processor_act import make_act_pre_post_processors
from lerobot.policies.utils import prepare_observation_for_inference

H, W = 48, 64
HOME = [0.0, -0.6, 0.0, -2.3, 0.0, 1.7, math.pi / 4, 0.08]


def make(out: Path) -> None:
    torch.manual_seed(0)
    cfg = ACTConfig(
        input_features={
            "observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, H, W)),
            "observation.images.wrist": PolicyFeature(FeatureType.VISUAL, (3, H, W)),
            "observation.state": PolicyFeature(FeatureType.STATE, (8,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (8,))},
        pretrained_backbone_weights=None, dim_model=64, n_heads=2, dim_feedforward=128,
        n_encoder_layers=1, n_decoder_layers=1, use_vae=False, chunk_size=10, n_action_steps=10,
        device="cpu", push_to_hub=False)
    policy = ACTPolicy(cfg)
    img = {"mean": torch.full((3, 1, 1), 0.45), "std": torch.full((3, 1, 1), 0.25)}
    stats = {
        "observation.images.front": img, "observation.images.wrist": dict(img),
        "observation.state": {"mean": torch.tensor(HOME), "std": torch.full((8,), 0.5)},
        "action": {"mean": torch.tensor(HOME), "std": torch.full((8,), 0.02)},
    }
    pre, post = make_act_pre_post_processors(cfg, dataset_stats=stats)
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)


def expected(ckpt: Path, obs_file: Path, out_file: Path) -> None:
    from lerobot.policies.factory import make_pre_post_processors

    policy = ACTPolicy.from_pretrained(ckpt)
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))
    z = np.load(obs_file)

    def quarter(a: np.ndarray) -> np.ndarray:
        h, w, c = a.shape
        m = a.astype(np.float64).reshape(h // 4, 4, w // 4, 4, c).mean(axis=(1, 3))
        return np.floor(m + 0.5).astype(np.uint8)

    obs = {"observation.images.front": quarter(z["front"]), "observation.images.wrist":
           quarter(z["wrist"]), "observation.state": z["state"].astype(np.float32)}
    with torch.inference_mode():
        batch = pre(prepare_observation_for_inference(obs, torch.device("cpu"), "", None))
        a = post(policy.select_action(batch))
    np.savez(out_file, action=a.numpy().reshape(-1).astype(np.float32))


if __name__ == "__main__":
    out = Path(sys.argv[1])
    make(out)
    if len(sys.argv) == 4:
        expected(out, Path(sys.argv[2]), Path(sys.argv[3]))
    print(f"wrote {out}")
