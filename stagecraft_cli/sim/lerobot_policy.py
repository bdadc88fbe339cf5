"""LeRobot policies in the simulator: ``stagecraft record --policy lerobot:PATH``.

Why a second process: lerobot needs torch, and lerobot 0.4.4 pins a torch that the simulator's
environment does not have (see docs/api.md, "LeRobot policies"). So the policy runs where
lerobot is installed: this file, run as a script by that environment's Python
(``python lerobot_policy.py serve CHECKPOINT``), loads the checkpoint with lerobot's own
classes and answers over its stdin and stdout; the simulator's process (``LeRobotPolicy``)
sends observations and gets actions back.
The script half imports nothing of StageCraft (it runs where StageCraft is not installed), so
the wire format below is the one definition both halves share.

Wire format, both ways: a 4-byte big-endian length, a JSON header of that length, then the raw
bytes (C order) of each array the header lists under ``arrays`` as ``[name, dtype, shape]``.

Feature mapping (the LeRobot names): ``observation.images.<name>`` is the simulator camera
``<name>`` (or the one mapped to it with ``lerobot:PATH::<name>=<camera>``), centre-cropped to
the policy's aspect ratio and resized to its (H, W); ``observation.state`` is the 7 arm joint
angles (rad) and the gripper width (m), as ``record`` stores it; ``action`` is 7 arm joint
targets (rad) and the gripper width target (m). The policy is queried once per recorded frame
(``--fps``) and its action held until the next one; an episode lasts its whole ``max_time``, as
a learned policy does not say when it is done, and success is measured at the end.
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

import numpy as np

if TYPE_CHECKING:
    from stagecraft_cli.sim.rollout import EpisodeResult

PREFIX = "lerobot:"
STATE_DIM = 8  # 7 arm joints + gripper width
ACTION_DIM = 8
IMAGE_PREFIX = "observation.images."
STATE_KEY = "observation.state"
ACTION_KEY = "action"
PYTHON_ENV = "STAGECRAFT_LEROBOT_PYTHON"
READY_TIMEOUT_S = 300.0


# ---------------------------------------------------------------------------- wire format
def send(stream: BinaryIO, header: dict[str, Any],
         arrays: dict[str, np.ndarray] | None = None) -> None:
    arrays = {k: np.asarray(v, order="C") for k, v in (arrays or {}).items()}  # keeps 0-d
    head = dict(header)
    head["arrays"] = [[k, v.dtype.str, list(v.shape)] for k, v in arrays.items()]
    raw = json.dumps(head).encode()
    stream.write(struct.pack(">I", len(raw)) + raw)
    for v in arrays.values():
        stream.write(v.tobytes())
    stream.flush()


def _read_exact(stream: BinaryIO, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = stream.read(n - len(buf))
        if not chunk:
            raise EOFError(f"the other side closed the pipe ({len(buf)} of {n} bytes read)")
        buf += chunk
    return bytes(buf)


def receive(stream: BinaryIO) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    (n,) = struct.unpack(">I", _read_exact(stream, 4))
    header = json.loads(_read_exact(stream, n))
    arrays: dict[str, np.ndarray] = {}
    for name, dtype, shape in header.pop("arrays", []):
        dt = np.dtype(dtype)
        count = int(np.prod(shape)) if shape else 1
        arrays[name] = np.frombuffer(_read_exact(stream, count * dt.itemsize),
                                     dtype=dt).reshape(shape)
    return header, arrays


# ---------------------------------------------------------------------------- server half
def serve(checkpoint: str, device: str | None = None) -> int:
    """Run in the lerobot environment: load the checkpoint, answer requests until ``close``."""
    out = os.fdopen(os.dup(1), "wb")  # the protocol's own stdout ...
    os.dup2(2, 1)  # ... and everything lerobot prints goes to stderr
    inp = sys.stdin.buffer
    try:
        policy, pre, post, info, run = _load(checkpoint, device)
    except Exception as e:  # reported to the client, which raises it as BadInput
        send(out, {"ok": False, "error": f"{type(e).__name__}: {e}"})
        return 2
    send(out, {"ok": True, **info})
    while True:
        try:
            header, arrays = receive(inp)
        except EOFError:
            return 0
        op = header.get("op")
        try:
            if op == "close":
                send(out, {"ok": True})
                return 0
            if op == "reset":
                policy.reset()
                send(out, {"ok": True})
            elif op == "act":
                action, seen = run(arrays, header.get("task") or "")
                send(out, {"ok": True, "seen": seen}, {"action": action})
            else:
                send(out, {"ok": False, "error": f"unknown request {op!r}"})
        except Exception as e:
            send(out, {"ok": False, "error": f"{type(e).__name__}: {e}"})


def _load(checkpoint: str, device: str | None) -> tuple[Any, Any, Any, dict[str, Any], Any]:
    import torch
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.policies.utils import prepare_observation_for_inference

    path = Path(checkpoint)
    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
    policy.eval()
    pre, post = make_pre_post_processors(
        cfg, pretrained_path=str(path),
        preprocessor_overrides={"device_processor": {"device": cfg.device}})
    dev = torch.device(cfg.device)

    def feats(d: dict[str, Any]) -> dict[str, dict[str, Any]]:
        return {k: {"type": str(getattr(f.type, "value", f.type)), "shape": list(f.shape)}
                for k, f in d.items()}

    def run(arrays: dict[str, np.ndarray], task: str) -> tuple[np.ndarray, dict[str, Any]]:
        # lerobot's own inference sequence (lerobot.utils.control_utils.predict_action)
        obs = {k: np.array(v) for k, v in arrays.items()}
        with torch.inference_mode():
            batch = prepare_observation_for_inference(obs, dev, task, None)
            batch = pre(batch)
            seen = {k: list(v.shape) for k, v in batch.items() if hasattr(v, "shape")}
            action = post(policy.select_action(batch))
        a = action.detach().to("cpu").float().numpy().reshape(-1)
        return a.astype(np.float32), seen

    import lerobot

    info = {"type": cfg.type, "input_features": feats(cfg.input_features),
            "output_features": feats(cfg.output_features), "device": cfg.device,
            "lerobot": getattr(lerobot, "__version__", "?"), "torch": torch.__version__}
    return policy, pre, post, info, run


# ---------------------------------------------------------------------------- client half
def parse_spec(spec: str) -> tuple[Path, dict[str, str]]:
    """``lerobot:PATH`` or ``lerobot:PATH::top=front,side=wrist`` -> (folder, camera map)."""
    from stagecraft_cli.errors import BadInput

    if not spec.startswith(PREFIX):
        raise BadInput(f"not a LeRobot policy spec: {spec!r} (use lerobot:PATH)")
    body = spec[len(PREFIX):]
    path_s, _, mapping = body.partition("::")
    if not path_s:
        raise BadInput("--policy lerobot: needs the checkpoint folder, e.g. lerobot:outputs/act")
    cams: dict[str, str] = {}
    for part in filter(None, (p.strip() for p in mapping.split(","))):
        k, eq, v = part.partition("=")
        if not eq or not k.strip() or not v.strip():
            raise BadInput(f"camera map {part!r} in {spec!r}: use POLICY_CAMERA=SIM_CAMERA")
        cams[k.strip()] = v.strip()
    return Path(path_s), cams


def check_checkpoint(path: Path) -> None:
    from stagecraft_cli.errors import BadInput

    if not path.is_dir():
        raise BadInput("no LeRobot checkpoint folder here", path=path)
    missing = [n for n in ("config.json", "model.safetensors") if not (path / n).is_file()]
    if missing:
        raise BadInput(f"not a LeRobot checkpoint: no {' or '.join(missing)} (a folder written "
                       "by the policy's save_pretrained, e.g. outputs/train/.../pretrained_model)",
                       path=path)


def lerobot_python() -> Path:
    """The Python that has lerobot: ``$STAGECRAFT_LEROBOT_PYTHON``; this one, when lerobot is
    importable here; else ``.venv-lerobot`` in the working folder or beside this checkout."""
    import importlib.util

    from stagecraft_cli.errors import BadInput

    env = os.environ.get(PYTHON_ENV)
    if env:
        if not Path(env).is_file():
            raise BadInput(f"{PYTHON_ENV} names no file", path=env)
        return Path(env)
    if importlib.util.find_spec("lerobot") is not None:
        return Path(sys.executable)
    for root in (Path.cwd(), Path(__file__).resolve().parents[2]):
        p = root / ".venv-lerobot" / "bin" / "python"
        if p.is_file():
            return p
    raise BadInput("lerobot is not installed here and no lerobot environment was found: set "
                   f"{PYTHON_ENV} to the Python of a virtualenv with lerobot 0.4.4 (see "
                   "docs/api.md; `make lerobot-venv` builds .venv-lerobot)")


def _server_env(python: Path) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    env.setdefault("HF_HUB_OFFLINE", "1")  # a local checkpoint: nothing to ask the Hub for
    libs = python.parent.parent / "ffmpeg-libs"  # .ci/setup-lerobot.sh's FFmpeg sonames
    if libs.is_dir():
        env["LD_LIBRARY_PATH"] = os.pathsep.join(
            p for p in (str(libs), env.get("LD_LIBRARY_PATH", "")) if p)
    return env


def _crop_resize(img: np.ndarray, h: int, w: int) -> np.ndarray:
    """Centre-crop to the aspect ratio of (h, w), then resize (area when shrinking)."""
    import cv2

    H, W = img.shape[:2]
    if (h, w) == (H, W):
        return img
    if abs(W * h - H * w) > max(W, H):  # aspect ratios differ by more than a pixel
        if W * h > H * w:
            cw = int(round(H * w / h))
            x0 = (W - cw) // 2
            img = img[:, x0:x0 + cw]
        else:
            ch = int(round(W * h / w))
            y0 = (H - ch) // 2
            img = img[y0:y0 + ch]
    shrink = img.shape[0] >= h and img.shape[1] >= w
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def map_policy_cameras(ins: dict[str, dict[str, Any]], cameras: dict[str, str],
                       available: Sequence[str], *, where: Any, source: str
                       ) -> dict[str, tuple[str, int, int]]:
    """The policy's image features -> (camera of ``source``, H, W), through the camera map
    (``lerobot:CKPT::name=CAMERA``); a missing camera, a non-RGB feature or a map entry the
    policy does not use is a one-line BadInput."""
    from stagecraft_cli.errors import BadInput

    images: dict[str, tuple[str, int, int]] = {}
    for key, f in ins.items():
        if f["type"] != "VISUAL":
            continue
        name = key[len(IMAGE_PREFIX):] if key.startswith(IMAGE_PREFIX) else key
        cam = cameras.get(name, name)
        if cam not in available:
            raise BadInput(f"the policy expects camera {name!r} ({key}); {source} has "
                           f"{', '.join(available) or 'no cameras'}: map it with "
                           f"lerobot:CKPT::{name}=CAMERA", path=where)
        shape = f["shape"]
        if len(shape) != 3 or shape[0] != 3:
            raise BadInput(f"{key}: expected an RGB image (3, H, W), not {shape}", path=where)
        images[key] = (cam, int(shape[1]), int(shape[2]))
    unused = sorted(set(cameras) - {k[len(IMAGE_PREFIX):] for k in images})
    if unused:
        raise BadInput(f"the camera map names {', '.join(unused)}, which the policy does not "
                       "use", path=where)
    return images


class LeRobotPolicy:
    """A LeRobot checkpoint behind a pipe. ``act(frames, state)`` -> action (8,) float32."""

    def __init__(self, checkpoint: str | Path, *, cameras: dict[str, str] | None = None,
                 python: str | Path | None = None, device: str | None = None,
                 sim_cameras: tuple[str, ...] = ("front", "wrist")):
        import subprocess
        import tempfile

        from stagecraft_cli.errors import BadInput

        self.checkpoint = Path(checkpoint)
        check_checkpoint(self.checkpoint)
        self.python = Path(python) if python else lerobot_python()
        self._log = tempfile.TemporaryFile()  # noqa: SIM115 (closed in close())
        args = [str(self.python), "-I", str(Path(__file__).resolve()), "serve",
                str(self.checkpoint.resolve())] + (["--device", device] if device else [])
        self._proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=self._log, env=_server_env(self.python))
        self.calls = 0
        self.last_seen: dict[str, list[int]] = {}
        try:
            hello, _ = self._receive("loading the policy")
        except BaseException:
            self.close()
            raise
        if not hello.get("ok"):
            self.close()
            raise BadInput(f"lerobot could not load it: {hello.get('error')}",
                           path=self.checkpoint)
        self.info = hello
        try:
            self._map_features(hello, cameras or {}, sim_cameras)
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ features
    def _map_features(self, hello: dict[str, Any], cameras: dict[str, str],
                      sim_cameras: tuple[str, ...]) -> None:
        from stagecraft_cli.errors import BadInput

        where = self.checkpoint
        ins: dict[str, dict[str, Any]] = hello["input_features"]
        outs: dict[str, dict[str, Any]] = hello["output_features"]
        # feature -> (camera, H, W)
        self.images = map_policy_cameras(ins, cameras, sim_cameras, where=where,
                                         source="the simulator")
        for key, f in ins.items():
            if f["type"] == "VISUAL":
                continue
            if key == STATE_KEY:
                if f["shape"] != [STATE_DIM]:
                    raise BadInput(f"the policy expects {STATE_KEY} of shape {f['shape']}; the "
                                   f"simulator's state is ({STATE_DIM},): 7 joint angles and the "
                                   "gripper width", path=where)
            else:
                raise BadInput(f"the policy expects {key} ({f['type']}), which the simulator "
                               "does not provide", path=where)
        self.wants_state = STATE_KEY in ins
        act = outs.get(ACTION_KEY)
        if act is None or act["shape"] != [ACTION_DIM]:
            raise BadInput(f"the policy's action is {act['shape'] if act else 'missing'}; the "
                           f"simulator takes ({ACTION_DIM},): 7 joint targets and the gripper "
                           "width", path=where)

    @property
    def cameras(self) -> list[str]:
        """The simulator cameras the policy looks at."""
        return sorted({c for c, _, _ in self.images.values()})

    def describe(self) -> dict[str, Any]:
        return {"checkpoint": str(self.checkpoint), "type": self.info.get("type"),
                "lerobot": self.info.get("lerobot"), "device": self.info.get("device"),
                "input_features": self.info.get("input_features"),
                "output_features": self.info.get("output_features"),
                "camera_map": {k: c for k, (c, _, _) in self.images.items()}}

    # ------------------------------------------------------------------ requests
    def _receive(self, doing: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        from stagecraft_cli.errors import StageCraftError

        assert self._proc.stdout is not None
        try:
            return receive(self._proc.stdout)  # type: ignore[arg-type]
        except (EOFError, struct.error, ValueError) as e:
            code = self._proc.poll()
            raise StageCraftError(f"the lerobot policy process stopped while {doing} "
                                  f"(exit code {code}, {e}); its last output:\n"
                                  f"{self._tail()}", path=self.checkpoint,
                                  exit_code=1) from None

    def _request(self, header: dict[str, Any], arrays: dict[str, np.ndarray] | None = None,
                 doing: str = "acting") -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        from stagecraft_cli.errors import StageCraftError

        assert self._proc.stdin is not None
        with contextlib.suppress(BrokenPipeError, OSError):  # _receive reports it, with the
            send(self._proc.stdin, header, arrays)  # type: ignore[arg-type]  # process's output
        reply, out = self._receive(doing)
        if not reply.get("ok"):
            raise StageCraftError(f"the lerobot policy failed while {doing}: "
                                  f"{reply.get('error')}", path=self.checkpoint, exit_code=1)
        return reply, out

    def _tail(self, n: int = 20) -> str:
        self._log.seek(0)
        lines = self._log.read().decode(errors="replace").strip().splitlines()
        return "\n".join(lines[-n:])

    def reset(self) -> None:
        self._request({"op": "reset"}, doing="resetting")

    def observation(self, frames: dict[str, np.ndarray], state: np.ndarray
                    ) -> dict[str, np.ndarray]:
        """The policy's input under LeRobot names: images (H, W, 3) uint8 at its size, state."""
        obs = {key: _crop_resize(frames[cam], h, w) for key, (cam, h, w) in self.images.items()}
        if self.wants_state:
            obs[STATE_KEY] = np.asarray(state, dtype=np.float32).reshape(STATE_DIM)
        return obs

    def act(self, frames: dict[str, np.ndarray], state: np.ndarray, task: str = ""
            ) -> np.ndarray:
        reply, out = self._request({"op": "act", "task": task},
                                   self.observation(frames, state))
        self.calls += 1
        self.last_seen = reply.get("seen", {})
        a = np.asarray(out["action"], dtype=np.float32).reshape(-1)
        if a.shape != (ACTION_DIM,) or not np.all(np.isfinite(a)):
            from stagecraft_cli.errors import StageCraftError

            raise StageCraftError(f"the policy returned an action of shape {a.shape} "
                                  f"{'with non-finite values' if a.size == ACTION_DIM else ''}"
                                  .strip(), path=self.checkpoint, exit_code=1)
        return a

    def close(self) -> None:
        p = self._proc
        if p.poll() is None:
            try:
                assert p.stdin is not None
                send(p.stdin, {"op": "close"})  # type: ignore[arg-type]
                p.stdin.close()
                p.wait(timeout=10)
            except Exception:
                p.kill()
                p.wait(timeout=5)
        self._log.close()

    def __enter__(self) -> LeRobotPolicy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_OPEN: dict[str, LeRobotPolicy] = {}


def policy_for(spec: str) -> LeRobotPolicy:
    """One policy process per spec and process, kept for every episode the process records."""
    pol = _OPEN.get(spec)
    if pol is None:
        import atexit

        path, cams = parse_spec(spec)
        pol = _OPEN[spec] = LeRobotPolicy(path, cameras=cams)
        if len(_OPEN) == 1:
            atexit.register(close_all)
    return pol


def close_all() -> None:
    while _OPEN:
        _OPEN.popitem()[1].close()


def check_spec(spec: str) -> None:
    """What ``record`` checks before it starts: the spec parses and names a checkpoint folder."""
    path, _ = parse_spec(spec)
    check_checkpoint(path)


# ---------------------------------------------------------------------------- one episode
def run_episode(task: str, objects: Sequence[str], seed: int, policy: str, *,
                fps: float = 10.0, cameras: Sequence[str] = ("front", "wrist"),
                size: tuple[int, int] = (256, 192), depth: bool = True, record: bool = True,
                max_time: float = 16.0, grasp_mode: str = "weld",
                episode_id: str | None = None, metadata: dict[str, Any] | None = None
                ) -> EpisodeResult:
    """``sim.rollout.run_episode`` for a ``lerobot:PATH`` policy (same arguments and result).

    Frame ``i`` holds the cameras and state the policy saw and the action it chose from them
    (LeRobot's convention); the action is held for the ``1 / fps`` seconds until frame ``i+1``.
    """
    import time

    from stagecraft_cli.sim.rollout import finish_episode
    from stagecraft_cli.sim.workspace import CONTROL_DT, Workspace

    t0 = time.perf_counter()
    pol = policy_for(policy)
    ws = Workspace(task, tuple(objects), seed, grasp_mode=grasp_mode)
    try:
        W, H = size
        inventory = ws.inventory()
        shown = list(dict.fromkeys([*cameras, *pol.cameras]))
        frames: dict[str, np.ndarray] = {}
        images: dict[str, list[np.ndarray]] = {c: [] for c in cameras}
        depths: dict[str, list[np.ndarray]] = {c: [] for c in cameras} if depth else {}
        calib: dict[str, Any] = {}
        states: list[np.ndarray] = []
        actions: list[np.ndarray] = []
        every = max(int(round(1.0 / (fps * CONTROL_DT))), 1)
        pol.reset()
        first_actions: list[list[float]] = []
        while ws.time < max_time - 1e-9:
            obs = ws.observe(cameras=(), depth=False)
            for c in shown:
                f = ws.render(c, W, H, depth=depth and c in cameras)
                frames[c] = f.rgb
                if c in cameras and record:
                    images[c].append(f.rgb)
                    if depth and f.depth is not None:
                        depths[c].append(f.depth)
                    calib.setdefault(c, f.calibration)
            a = pol.act(frames, obs.state, ws.task.instruction)
            if len(first_actions) < 3:
                first_actions.append([round(float(v), 6) for v in a])
            ws.set_arm_targets(a[:7])
            ws.set_gripper(float(a[7]))
            if record:
                states.append(obs.state)
                actions.append(ws.action)
            ws.step(every)
        extra = {"lerobot": {**pol.describe(), "calls": pol.calls, "seen": pol.last_seen,
                             "first_actions": first_actions},
                 "timed_out": True}
        return finish_episode(
            ws, t0, policy=policy, seed=seed, extra=extra,
            recorded=(images, depths, calib, states, actions) if record else None,
            inventory=inventory, fps=fps,
            episode_id=episode_id or f"{ws.task.name}-lerobot-seed{seed}", metadata=metadata)
    finally:
        ws.close()


def _main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="lerobot_policy.py",
                                 description="Serve a LeRobot checkpoint over stdin/stdout.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("serve")
    s.add_argument("checkpoint")
    s.add_argument("--device", default=None)
    a = ap.parse_args(argv)
    return serve(a.checkpoint, a.device)


if __name__ == "__main__":
    here = str(Path(__file__).resolve().parent)
    sys.path[:] = [p for p in sys.path if p != here]  # our sim modules must not shadow others
    sys.exit(_main(sys.argv[1:]))
