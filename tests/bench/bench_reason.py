"""Benchmark of the reason stage. Run: ``python tests/bench/bench_reason.py [--quick]``.

1. The solver on 10,000 episodes spread over 200 object sets (goal: under 100 ms).
2. Images and bytes one query sends against buffer size (10, 100, 1000 episodes):
   - vlm mode (the paper's single call: every first frame plus the scene, in every query);
   - inventory mode with a warm cache (solver mode with --model: only the new scene is sent).
   Requests are built by the real provider code and answered by an in-process transport, so
   the byte counts are those of the JSON bodies that would go on the wire.
Images are synthetic 640x480 front + 640x480 wrist frames (smooth shading, a few objects and
sensor noise), so JPEG sizes are in the range of real camera frames, not of flat test images.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from stagecraft_cli.episodes.model import Episode, Inventory, Label, Outcome, SourceRef
from stagecraft_cli.models.gemini import GeminiProvider
from stagecraft_cli.models.openai_compat import OpenAICompatProvider
from stagecraft_cli.reason import sets
from stagecraft_cli.reason.inventory import InventoryStats, ask_objects, infer_inventories
from stagecraft_cli.reason.run import balanced_order, build_vlm_request

NAMES = [f"obj{i:02d}" for i in range(14)]


def bench_solver(n_episodes: int = 10_000, n_sets: int = 200, repeats: int = 7) -> dict:
    rng = random.Random(0)
    pool: set[frozenset[str]] = set()
    while len(pool) < n_sets:
        pool.add(frozenset(rng.sample(NAMES, rng.randint(0, 6))) | {"red_cup"})
    setlist = sorted(pool, key=sorted)
    obs = [sets.Observation(s, rng.random() < 0.9 - 0.1 * len(s), str(i))
           for i, s in enumerate(rng.choice(setlist) for _ in range(n_episodes))]
    scene = frozenset(NAMES[:8]) | {"red_cup", "unseen_toaster"}
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        d = sets.solve(obs, scene)
        times.append(time.perf_counter() - t0)
    return {"episodes": n_episodes, "sets": len(d.table), "median_ms": statistics.median(times)
            * 1e3, "max_ms": max(times) * 1e3, "removed": len(d.remove)}


class Frames:
    def __init__(self, seed: int):
        self.seed = seed

    def frame(self, camera: str, index: int) -> np.ndarray:
        img = _base_frame(self.seed % 40, camera).copy()
        img[:8, :8] = self.seed % 256  # every episode's image (and digest) is its own
        img[8:16, :8] = self.seed // 256
        return img

    def depth(self, camera, index):
        return None


@functools.lru_cache(maxsize=128)
def _base_frame(seed: int, camera: str) -> np.ndarray:
    rng = np.random.default_rng(seed * 2 + (camera == "wrist"))
    h, w = 480, 640
    y, x = np.mgrid[0:h, 0:w]
    img = np.empty((h, w, 3), np.float32)
    img[..., 0] = 120 + 60 * np.sin(x / 90.0)
    img[..., 1] = 110 + 50 * np.cos(y / 70.0)
    img[..., 2] = 100 + 0.1 * x
    for _ in range(5):
        cx, cy, r = rng.integers(60, 580), rng.integers(60, 420), rng.integers(15, 60)
        img[(x - cx) ** 2 + (y - cy) ** 2 < r * r] = rng.integers(0, 255, 3)
    img += rng.normal(0, 4, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def episodes(n: int) -> list[Episode]:
    return [Episode(id=str(i), task="pick the red cup", fps=10, length=1,
                    cameras=["front", "wrist"], source=SourceRef(format="bench", path="-"),
                    label=Label(outcome=Outcome.success if i % 3 else Outcome.failure,
                                source="sim"),
                    inventory=Inventory.from_names(["red_cup"], source="sim"),
                    access=Frames(i)) for i in range(n)]


def _compat_transport(counter: dict) -> httpx.MockTransport:
    def handler(request: httpx.Request) -> httpx.Response:
        counter["requests"] = counter.get("requests", 0) + 1
        counter["bytes"] = counter.get("bytes", 0) + len(request.content)
        body = {"choices": [{"message": {"content": json.dumps(
            {"objects": [{"name": "red_cup", "description": "a red cup"}]})}}],
            "usage": {"prompt_tokens": 1, "completion_tokens": 1}}
        return httpx.Response(200, json=body)

    return httpx.MockTransport(handler)


def bench_vlm_bytes(n: int) -> dict:
    eps = episodes(n)
    os.environ.setdefault("GEMINI_API_KEY", "bench-no-network")  # build() only, never sent
    provider = GeminiProvider("gemini-2.5-pro", base_url="http://unused")
    scene = Frames(4999).frame("front", 0)
    t0 = time.perf_counter()
    req, _, _ = build_vlm_request(balanced_order(eps), scene, "pick the red cup", "vlm", provider,
                                  None, set())
    build_s = time.perf_counter() - t0
    _, _, body = provider.build(req)
    size = len(json.dumps(body).encode())
    fits = {name: (len(req.images) <= lim[0] and size <= lim[1]) for name, lim in {
        "gemini (20 MB inline)": (3000, 20_000_000), "openai (500 images, 50 MB)": (500, 50 << 20),
        "anthropic (100 images, 32 MB)": (100, 32_000_000)}.items()}
    return {"buffer": n, "images": len(req.images), "bytes": size, "build_s": build_s,
            "fits": fits}


def bench_inventory_bytes(n: int) -> dict:
    eps = episodes(n)
    counter: dict = {}
    with tempfile.TemporaryDirectory() as cache:
        provider = OpenAICompatProvider("m", base_url="http://bench/v1",
                                        transport=_compat_transport(counter))
        t0 = time.perf_counter()
        infer_inventories(eps, provider, cache)  # cold: one query per episode
        cold = dict(counter)
        cold_s = time.perf_counter() - t0
        counter.clear()
        stats = InventoryStats()
        t0 = time.perf_counter()
        infer_inventories(eps, provider, cache, stats=stats)  # warm: all cached
        warm_buffer = dict(counter)
        warm_s = time.perf_counter() - t0
        ask_objects(Frames(4999).frame("front", 0), provider, cache)  # the new scene
    return {"buffer": n, "cold_requests": cold.get("requests", 0),
            "cold_bytes": cold.get("bytes", 0), "cold_s": cold_s,
            "warm_buffer_requests": warm_buffer.get("requests", 0), "warm_cache_hits":
            stats.cache_hits, "warm_s": warm_s,
            "query_images": 1, "query_bytes": counter.get("bytes", 0) - warm_buffer.get("bytes", 0)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="buffers of 10 and 100 only")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)
    sizes = [10, 100] if args.quick else [10, 100, 1000]
    out = {"solver": bench_solver(), "vlm": [bench_vlm_bytes(n) for n in sizes],
           "inventory": [bench_inventory_bytes(n) for n in sizes]}
    s = out["solver"]
    print(f"solver: {s['episodes']} episodes, {s['sets']} sets: median {s['median_ms']:.1f} ms, "
          f"max {s['max_ms']:.1f} ms (goal < 100 ms)")
    print("\n| buffer | vlm: images/query | vlm: MB/query | fits gemini / openai / anthropic |"
          " inventory (warm cache): images/query | MB/query | cold: requests, MB |")
    print("|---:|---:|---:|---|---:|---:|---|")
    for v, i in zip(out["vlm"], out["inventory"], strict=True):
        fits = " / ".join("yes" if f else "no" for f in v["fits"].values())
        print(f"| {v['buffer']} | {v['images']} | {v['bytes'] / 1e6:.2f} | {fits} | "
              f"{i['query_images']} | {i['query_bytes'] / 1e6:.3f} | {i['cold_requests']}, "
              f"{i['cold_bytes'] / 1e6:.1f} |")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    return 0 if s["median_ms"] < 100 else 1


if __name__ == "__main__":
    sys.exit(main())
