"""LeRobot policies on a robot made by lerobot itself:
``stagecraft record OUT --policy lerobot:CKPT --robot lerobot:ROBOT.json``.

Where the loop runs: in the lerobot environment, as ``sim/lerobot_policy.py`` does for the
simulator, because lerobot, torch and the robot's drivers (feetech, dynamixel, cameras) live
there and not in StageCraft's. This file, run as a script by that environment's Python
(``python lerobot_robot.py drive CKPT ROBOT.json``), builds the robot with lerobot's own
``make_robot_from_config`` from the JSON config, loads the policy with the same code as the
simulator's policy server, and runs get_observation -> policy -> send_action at the dataset's
fps. It streams every frame (the robot's camera images, its motor positions, the action it was
sent) back to StageCraft's process (``record_on_robot``), which writes the episodes with its own
writers (LeRobot v3 or MCAP). The control loop never waits on StageCraft: frames go out on a
pipe, and the rate is kept on the robot's side.

Order of things: the server builds the robot (no connection yet) and loads the policy, and
reports both sides' features; StageCraft maps them (``map_features``) and refuses a mismatch
with a one-line BadInput (exit 2) before anything moves; only then does the server connect.

Stopping: Ctrl-C (SIGINT, or SIGTERM) sets a flag that the loop reads every frame; the robot is
then disconnected (lerobot's arms release torque on disconnect) and the process ends. StageCraft
keeps every episode completed before the stop and drops the one in progress. The server also
disconnects when StageCraft's side goes away (a closed pipe) and after any error.

Third-party robots: the server imports lerobot's own robot and camera configs (so every type
lerobot knows is registered), the packages lerobot's plugin discovery finds
(``lerobot_robot_*``, ``lerobot_camera_*``), and each entry of ``$STAGECRAFT_LEROBOT_IMPORTS``
(comma-separated module names, or paths to ``.py`` files) that registers its own
``RobotConfig`` subclass.

The script half imports nothing of StageCraft; it shares the wire format and the policy loader
with ``sim/lerobot_policy.py`` by loading that file by path.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

PREFIX = "lerobot:"
IMPORTS_ENV = "STAGECRAFT_LEROBOT_IMPORTS"
IMAGE_PREFIX = "observation.images."
STATE_KEY = "observation.state"
ACTION_KEY = "action"
_POLICY_FILE = Path(__file__).resolve().parent / "sim" / "lerobot_policy.py"


def _wire() -> Any:
    """``sim/lerobot_policy.py`` as a module (its wire format and policy loader), loaded by path
    so that the script half needs no StageCraft install."""
    import importlib.util

    name = "_stagecraft_lerobot_policy"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, _POLICY_FILE)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


# ============================================================================ robot half
def _import_plugins() -> None:
    """Register every robot and camera config lerobot has, its discovered plugins, and the
    modules named in $STAGECRAFT_LEROBOT_IMPORTS."""
    import importlib
    import importlib.util
    import pkgutil

    import lerobot.cameras
    import lerobot.robots

    for pkg in (lerobot.robots, lerobot.cameras):
        for m in pkgutil.iter_modules(pkg.__path__):
            if not m.ispkg:
                continue
            full = f"{pkg.__name__}.{m.name}"
            try:
                importlib.import_module(full)
            except Exception:  # a driver dependency is missing: its config still registers
                sub = importlib.import_module(full) if full in sys.modules else None
                path = getattr(sub, "__path__", None) or [
                    str(Path(pkg.__path__[0]) / m.name)]
                for c in pkgutil.iter_modules(path):
                    if c.name.startswith("config"):
                        with contextlib.suppress(Exception):
                            importlib.import_module(f"{full}.{c.name}")
    with contextlib.suppress(Exception):
        from lerobot.utils.import_utils import register_third_party_plugins

        register_third_party_plugins()
    for entry in filter(None, (e.strip() for e in os.environ.get(IMPORTS_ENV, "").split(","))):
        if entry.endswith(".py"):
            p = Path(entry)
            spec = importlib.util.spec_from_file_location(p.stem, p)
            if spec is None or spec.loader is None:
                raise ImportError(f"{IMPORTS_ENV}: cannot load {entry}")
            mod = importlib.util.module_from_spec(spec)
            sys.modules[p.stem] = mod  # lerobot finds the Robot class by its config's module
            spec.loader.exec_module(mod)
        else:
            importlib.import_module(entry)


def _make_robot(config_file: str) -> Any:
    import draccus
    from lerobot.robots import RobotConfig, make_robot_from_config

    raw = json.loads(Path(config_file).read_text())
    kind = raw.pop("type")
    try:
        cls = RobotConfig.get_choice_class(kind)
    except KeyError:
        known = ", ".join(sorted(RobotConfig.get_known_choices()))
        raise ValueError(f"unknown robot type {kind!r} (lerobot knows {known}; a third-party "
                         f"robot's module goes in {IMPORTS_ENV})") from None
    cfg = draccus.decode(cls, raw)
    return make_robot_from_config(cfg), kind


def _describe(features: dict[str, Any]) -> dict[str, Any]:
    """float -> "float"; a shape tuple -> list."""
    out: dict[str, Any] = {}
    for k, v in features.items():
        if isinstance(v, tuple | list):
            out[k] = [int(x) for x in v]
        else:
            out[k] = getattr(v, "__name__", str(v))
    return out


def _crop_resize_t(img: np.ndarray, h: int, w: int) -> np.ndarray:
    """Centre-crop to the aspect ratio of (h, w), then resize (area when shrinking); torch, as
    the lerobot environment has no OpenCV. The same rule as lerobot_policy._crop_resize."""
    import torch
    import torch.nn.functional as F

    H, W = img.shape[:2]
    if (h, w) == (H, W):
        return img
    if abs(W * h - H * w) > max(W, H):
        if W * h > H * w:
            cw = int(round(H * w / h))
            x0 = (W - cw) // 2
            img = img[:, x0:x0 + cw]
        else:
            ch = int(round(W * h / w))
            y0 = (H - ch) // 2
            img = img[y0:y0 + ch]
    t = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1)[None].float()
    shrink = img.shape[0] >= h and img.shape[1] >= w
    t = F.interpolate(t, size=(h, w), mode="area") if shrink else F.interpolate(
        t, size=(h, w), mode="bilinear", align_corners=False)
    return t[0].permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()


def drive(checkpoint: str, robot_config: str, device: str | None = None) -> int:
    """Run in the lerobot environment: robot + policy, driven by StageCraft's requests."""
    w = _wire()
    out = os.fdopen(os.dup(1), "wb")  # the protocol's stdout; lerobot's prints go to stderr
    os.dup2(2, 1)
    inp = sys.stdin.buffer
    stop = {"flag": False}

    def on_signal(signum: int, frame: Any) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    robot = None
    try:
        try:
            _import_plugins()
            robot, kind = _make_robot(robot_config)
            obs_f, act_f = robot.observation_features, robot.action_features
            _policy, _pre, _post, info, run = w._load(checkpoint, device)
            policy = _policy
        except Exception as e:
            w.send(out, {"ok": False, "error": f"{type(e).__name__}: {e}"})
            return 2
        w.send(out, {"ok": True, "policy": info,
                     "robot": {"type": kind, "class": type(robot).__name__,
                               "observation_features": _describe(obs_f),
                               "action_features": _describe(act_f)}})
        mapping: dict[str, Any] = {}
        while True:
            try:
                header, _ = w.receive(inp)
            except EOFError:
                return 0
            op = header.get("op")
            if op == "close":
                w.send(out, {"ok": True})
                return 0
            if op == "connect":
                mapping = header["mapping"]
                robot.connect(calibrate=False)  # calibration prompts on stdin, our pipe
                if not robot.is_calibrated:
                    raise RuntimeError(f"the {kind} is not calibrated: run lerobot-calibrate "
                                       "with this robot's config first")
                w.send(out, {"ok": True})
            elif op == "episode":
                policy.reset()
                _episode(w, out, robot, run, mapping, header, stop)
                if stop["flag"]:
                    return 130
            else:
                w.send(out, {"ok": False, "error": f"unknown request {op!r}"})
    except BrokenPipeError:
        return 1
    except Exception as e:
        with contextlib.suppress(Exception):
            w.send(out, {"ok": False, "error": f"{type(e).__name__}: {e}"})
        return 1
    finally:
        if robot is not None:
            with contextlib.suppress(Exception):
                if robot.is_connected:
                    robot.disconnect()


def _episode(w: Any, out: Any, robot: Any, run: Any, mapping: dict[str, Any],
             header: dict[str, Any], stop: dict[str, bool]) -> None:
    n, fps, task = int(header["frames"]), float(header["fps"]), header.get("task") or ""
    dt = 1.0 / fps
    cams: list[str] = mapping["cameras"]  # every robot camera, recorded
    images: dict[str, list] = mapping["images"]  # policy key -> [camera, h, w]
    state_keys: list[str] = mapping["state"]
    action_keys: list[str] = mapping["action"]
    wants_state: bool = mapping["wants_state"]
    late = 0
    worst = 0.0
    next_t = time.perf_counter()
    i = 0
    while i < n and not stop["flag"]:
        t0 = time.perf_counter()
        obs = robot.get_observation()
        state = np.array([float(obs[k]) for k in state_keys], dtype=np.float32)
        frames = {}
        for c in cams:
            img = np.asarray(obs[c])
            if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
                raise ValueError(f"camera {c!r} gave an image {img.shape} {img.dtype}, not "
                                 "(H, W, 3) uint8")
            frames[c] = img
        pin = {k: _crop_resize_t(frames[c], h, wd) for k, (c, h, wd) in images.items()}
        if wants_state:
            pin[STATE_KEY] = state
        a, _seen = run(pin, task)
        a = np.asarray(a, dtype=np.float32).reshape(-1)
        if a.shape != (len(action_keys),) or not np.all(np.isfinite(a)):
            raise ValueError(f"the policy returned an action of shape {a.shape} for "
                             f"{len(action_keys)} robot actions (or non-finite values)")
        sent = robot.send_action({k: float(v) for k, v in zip(action_keys, a, strict=True)})
        sent_vec = np.array([float(sent.get(k, v)) if isinstance(sent, dict) else float(v)
                             for k, v in zip(action_keys, a, strict=True)], dtype=np.float32)
        w.send(out, {"op": "frame", "i": i},
               {**{f"image/{c}": f for c, f in frames.items()}, "state": state,
                "action": sent_vec, "policy_action": a})
        worst = max(worst, time.perf_counter() - t0)
        i += 1
        next_t += dt
        now = time.perf_counter()
        if next_t > now:
            time.sleep(next_t - now)
        else:
            late += 1
            next_t = now
    w.send(out, {"op": "episode_end", "frames": i, "stopped": bool(stop["flag"]),
                 "late_frames": late, "slowest_step_s": round(worst, 4)})


def _main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="lerobot_robot.py",
                                 description="Drive a lerobot robot with a LeRobot policy.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("drive")
    s.add_argument("checkpoint")
    s.add_argument("robot_config")
    s.add_argument("--device", default=None)
    a = ap.parse_args(argv)
    return drive(a.checkpoint, a.robot_config, a.device)


# ============================================================================ StageCraft half
def parse_robot_spec(spec: str) -> Path:
    """``lerobot:ROBOT.json`` -> the config file, checked: a JSON object with a string type."""
    from stagecraft_cli.errors import BadInput

    if not spec.startswith(PREFIX):
        raise BadInput(f"--robot must be lerobot:CONFIG.json, not {spec!r}")
    path = Path(spec[len(PREFIX):])
    if not path.is_file():
        raise BadInput("no robot config file here (--robot lerobot:CONFIG.json)", path=path)
    try:
        doc = json.loads(path.read_text())
    except ValueError as e:
        raise BadInput(f"not JSON ({e})", path=path) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("type"), str) or not doc["type"]:
        raise BadInput("a robot config is a JSON object with \"type\" (a lerobot robot type "
                       "such as so101_follower) and that robot's fields", path=path)
    return path


def map_features(policy: dict[str, Any], robot: dict[str, Any], cameras: dict[str, str],
                 *, where: str | Path | None = None) -> dict[str, Any]:
    """The policy's features against the robot's (both as the server reports them) -> the
    mapping the server runs with. Raises BadInput, one line, on any mismatch."""
    from stagecraft_cli.errors import BadInput

    obs_f: dict[str, Any] = robot["observation_features"]
    act_f: dict[str, Any] = robot["action_features"]
    robot_cams = [k for k, v in obs_f.items() if isinstance(v, list) and len(v) == 3]
    scalars = [k for k, v in obs_f.items() if not isinstance(v, list)]
    other = [k for k, v in obs_f.items() if isinstance(v, list) and len(v) != 3]
    if other:
        raise BadInput(f"the robot's observation {other[0]!r} has shape {obs_f[other[0]]}: "
                       "only scalars and (H, W, 3) camera images are supported", path=where)
    for k in robot_cams:
        if obs_f[k][2] != 3:
            raise BadInput(f"the robot's camera {k!r} is {obs_f[k]}, not (H, W, 3) RGB",
                           path=where)
    ins: dict[str, dict[str, Any]] = policy["input_features"]
    outs: dict[str, dict[str, Any]] = policy["output_features"]
    from stagecraft_cli.sim.lerobot_policy import map_policy_cameras

    images = {k: list(v) for k, v in map_policy_cameras(ins, cameras, robot_cams, where=where,
                                                        source="the robot").items()}
    for key, f in ins.items():
        if f["type"] == "VISUAL":
            continue
        if key == STATE_KEY:
            if f["shape"] != [len(scalars)]:
                raise BadInput(f"the policy expects {STATE_KEY} of shape {f['shape']}; the "
                               f"robot has {len(scalars)} motor values "
                               f"({', '.join(scalars) or 'none'})", path=where)
        else:
            raise BadInput(f"the policy expects {key} ({f['type']}), which the robot does not "
                           "provide", path=where)
    bad_act = [k for k, v in act_f.items() if isinstance(v, list)]
    if bad_act:
        raise BadInput(f"the robot's action {bad_act[0]!r} is not a scalar", path=where)
    act = outs.get(ACTION_KEY)
    if act is None or act["shape"] != [len(act_f)]:
        raise BadInput(f"the policy's action is {act['shape'] if act else 'missing'}; the "
                       f"robot takes {len(act_f)} values ({', '.join(act_f)})", path=where)
    if not robot_cams:
        raise BadInput("the robot has no camera: an episode needs at least one camera",
                       path=where)
    return {"cameras": robot_cams, "images": images, "state": scalars,
            "action": list(act_f), "wants_state": STATE_KEY in ins}


class RobotSession:
    """The robot + policy process, seen from StageCraft."""

    def __init__(self, checkpoint: Path, robot_config: Path, cameras: dict[str, str], *,
                 python: Path | None = None, device: str | None = None):
        import subprocess
        import tempfile

        from stagecraft_cli.errors import BadInput
        from stagecraft_cli.sim import lerobot_policy as lp

        self.checkpoint = checkpoint
        self.robot_config = robot_config
        self.python = python or lp.lerobot_python()
        self._lp = lp
        self._log = tempfile.TemporaryFile()  # noqa: SIM115 (closed in close())
        args = [str(self.python), "-I", str(Path(__file__).resolve()), "drive",
                str(checkpoint.resolve()), str(robot_config.resolve())]
        if device:
            args += ["--device", device]
        self._proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=self._log, env=lp._server_env(self.python))
        try:
            hello, _ = self._receive("loading the policy and building the robot")
            if not hello.get("ok"):
                raise BadInput(f"lerobot could not load the policy or build the robot: "
                               f"{hello.get('error')}", path=robot_config)
            self.policy_info = hello["policy"]
            self.robot_info = hello["robot"]
            self.mapping = map_features(self.policy_info, self.robot_info, cameras,
                                        where=robot_config)
        except BaseException:
            self.close()
            raise

    def _receive(self, doing: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        import struct

        from stagecraft_cli.errors import StageCraftError

        assert self._proc.stdout is not None
        try:
            return self._lp.receive(self._proc.stdout)
        except (EOFError, struct.error, ValueError) as e:
            code = self._proc.poll()
            raise StageCraftError(f"the lerobot robot process stopped while {doing} (exit "
                                  f"code {code}, {e}); its last output:\n{self._tail()}",
                                  path=self.robot_config, exit_code=1) from None

    def _send(self, header: dict[str, Any]) -> None:
        assert self._proc.stdin is not None
        with contextlib.suppress(BrokenPipeError, OSError):
            self._lp.send(self._proc.stdin, header)

    def _checked(self, reply: dict[str, Any], doing: str) -> dict[str, Any]:
        from stagecraft_cli.errors import StageCraftError

        if not reply.get("ok", True) or "error" in reply:
            raise StageCraftError(f"the robot failed while {doing}: {reply.get('error')}",
                                  path=self.robot_config, exit_code=1)
        return reply

    def _tail(self, n: int = 20) -> str:
        self._log.seek(0)
        return "\n".join(self._log.read().decode(errors="replace").strip().splitlines()[-n:])

    def connect(self) -> None:
        self._send({"op": "connect", "mapping": self.mapping})
        self._checked(self._receive("connecting to the robot")[0], "connecting")

    def episode(self, frames: int, fps: float, task: str, on_frame: Any = None
                ) -> tuple[dict[str, Any], dict[str, list[np.ndarray]], list[np.ndarray],
                           list[np.ndarray]]:
        """Run one episode; returns (end report, images per camera, states, actions)."""
        self._send({"op": "episode", "frames": frames, "fps": fps, "task": task})
        images: dict[str, list[np.ndarray]] = {c: [] for c in self.mapping["cameras"]}
        states: list[np.ndarray] = []
        actions: list[np.ndarray] = []
        while True:
            head, arrays = self._receive("running an episode")
            if head.get("op") == "frame":
                for c in images:
                    images[c].append(np.array(arrays[f"image/{c}"]))
                states.append(np.array(arrays["state"], dtype=np.float32))
                actions.append(np.array(arrays["action"], dtype=np.float32))
                if on_frame is not None:
                    on_frame(len(states))
            elif head.get("op") == "episode_end":
                return head, images, states, actions
            else:
                self._checked(head, "running an episode")

    def stop(self) -> None:
        """After Ctrl-C: make sure the server stops its loop and disconnects, reading (and
        dropping) what it still sends so that it never blocks on a full pipe."""
        import threading

        p = self._proc
        if p.poll() is None:
            with contextlib.suppress(Exception):
                p.send_signal(signal.SIGINT)

        def drain() -> None:
            with contextlib.suppress(Exception):
                assert p.stdout is not None
                while p.stdout.read(1 << 16):
                    pass

        threading.Thread(target=drain, daemon=True).start()
        with contextlib.suppress(Exception):
            assert p.stdin is not None
            p.stdin.close()

    def close(self) -> None:
        import subprocess

        p = self._proc
        if p.poll() is None:
            try:
                assert p.stdin is not None
                if not p.stdin.closed:
                    self._lp.send(p.stdin, {"op": "close"})
                    p.stdin.close()
                p.wait(timeout=20)
            except (Exception, subprocess.TimeoutExpired):
                p.kill()
                p.wait(timeout=5)
        self._log.close()


@contextlib.contextmanager
def _sigint_deferred() -> Any:
    """Hold a Ctrl-C until the block ends (writing an episode must not be cut half way)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if got:
        raise KeyboardInterrupt


def _ask(prompt: str) -> bool:
    """Ask the operator on stdin; False to stop (q, or stdin closed)."""
    from stagecraft_cli.util.console import err_console

    err_console.print(prompt, end="")
    try:
        line = sys.stdin.readline()
    except (OSError, ValueError):
        return False
    return bool(line) and line.strip().lower() not in ("q", "quit", "stop")


def record_on_robot(out: Path, *, policy: str, robot: str, episodes: int,
                    episode_time: float, fps: int, task: str, fmt: str = "lerobot",
                    force: bool = False, yes: bool = False, device: str | None = None,
                    progress: bool = True) -> dict[str, Any]:
    """Record ``episodes`` rollouts of a LeRobot policy on a lerobot robot; see the module
    docstring. Returns a report (what ``record --json`` prints)."""
    import shutil

    from stagecraft_cli import __version__
    from stagecraft_cli.episodes.recording import EpisodeRecording
    from stagecraft_cli.errors import BadInput, StageCraftError
    from stagecraft_cli.record import FORMATS, _check_output
    from stagecraft_cli.sim import lerobot_policy as lp
    from stagecraft_cli.util.console import err_console

    t_start = time.perf_counter()
    out = Path(out)
    if fmt not in FORMATS:
        raise BadInput(f"unknown format {fmt!r} (choose from {', '.join(FORMATS)})")
    if episodes < 1:
        raise BadInput("--episodes must be at least 1")
    if not (0 < episode_time <= 3600):
        raise BadInput(f"--episode-time must be in (0, 3600] seconds, not {episode_time}")
    if not (1 <= fps <= 200):
        raise BadInput(f"--fps must be 1..200 on a robot, not {fps}")
    frames = max(int(round(episode_time * fps)), 1)
    ckpt, cams = lp.parse_spec(policy)
    lp.check_checkpoint(ckpt)
    cfg_path = parse_robot_spec(robot)
    _check_output(out, fmt, force)
    instruction = task  # a simulator task name stands for its instruction; anything else is one
    with contextlib.suppress(BadInput, ImportError):
        from stagecraft_cli.sim.catalog import get_task

        instruction = get_task(task).instruction

    err_console.print(f"loading {ckpt} and building the robot from {cfg_path} in the lerobot "
                      "environment ...")
    sess = RobotSession(ckpt, cfg_path, cams, device=device)
    kind = sess.robot_info["type"]
    written: list[str] = []
    ends: list[dict[str, Any]] = []
    writer: Any = None
    tmp: Path | None = None
    interrupted = False
    try:
        sess.connect()
        err_console.print(f"connected to {kind} ({sess.robot_info['class']}); policy "
                          f"{sess.policy_info.get('type')} on {sess.policy_info.get('device')}; "
                          f"cameras {', '.join(sess.mapping['cameras'])}")
        if fmt == "lerobot":
            from stagecraft_cli.episodes.lerobot_write import LeRobotV3Writer

            writer = LeRobotV3Writer(out, fps=fps, robot_type=kind, force=force)
        else:
            from stagecraft_cli.episodes.mcap_episode import McapFolderWriter

            tmp = out.parent / f".{out.name}.recording"
            shutil.rmtree(tmp, ignore_errors=True)
            writer = McapFolderWriter(tmp)
        for j in range(episodes):
            if not yes and not _ask(f"[bold]episode {j + 1} of {episodes}[/]: reset the scene, "
                                    "then press Enter to start (q to stop) "):
                break
            err_console.print(f"episode {j + 1}: running the policy for {episode_time:g} s "
                              f"({frames} frames at {fps} Hz); Ctrl-C stops the robot")
            end, images, states, actions = sess.episode(frames, fps, instruction)
            if end.get("stopped") or len(states) < frames:
                interrupted = True
                break
            ends.append(end)
            rec = EpisodeRecording(
                id=f"{kind}-episode{j:04d}", task=instruction, fps=fps, images=images,
                state=np.stack(states), action=np.stack(actions),
                state_names=list(sess.mapping["state"]),
                action_names=list(sess.mapping["action"]), outcome=None,
                outcome_source="unlabelled", inventory=None,
                metadata={"source": "robot", "robot_type": kind, "policy": policy,
                          "recorder": f"stagecraft {__version__}",
                          "lerobot": {"checkpoint": str(ckpt),
                                      "type": sess.policy_info.get("type"),
                                      "camera_map": {k: c for k, (c, _, _) in
                                                     sess.mapping["images"].items()}},
                          "late_frames": end.get("late_frames"),
                          "slowest_step_s": end.get("slowest_step_s")})
            with _sigint_deferred():
                writer.add(rec)
                written.append(rec.id)
            if end.get("late_frames"):
                err_console.print(f"[yellow]{end['late_frames']} of {frames} frames ran late "
                                  f"(slowest step {end['slowest_step_s']} s)[/]")
    except KeyboardInterrupt:
        interrupted = True
    except BaseException:
        sess.stop()
        sess.close()
        if writer is not None and hasattr(writer, "abort"):
            writer.abort()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    if interrupted:
        sess.stop()
    sess.close()
    if interrupted:
        err_console.print(f"[yellow]stopped: the robot was disconnected; keeping the "
                          f"{len(written)} completed episode(s)[/]")
    if not written:
        if writer is not None and hasattr(writer, "abort"):
            writer.abort()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        raise StageCraftError("no episode was completed: nothing written", path=out,
                              exit_code=130 if interrupted else 1)
    with _sigint_deferred():
        writer.close()
    if tmp is not None:
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    return {"output": str(out), "format": fmt, "robot_type": kind, "episodes": len(written),
            "frames_per_episode": frames, "fps": fps, "interrupted": interrupted,
            "late_frames": [e.get("late_frames", 0) for e in ends],
            "outcome": "unknown", "wall_s": round(time.perf_counter() - t_start, 2)}


if __name__ == "__main__":
    here = str(Path(__file__).resolve().parent)
    sys.path[:] = [p for p in sys.path if p != here]  # our modules must not shadow others
    sys.exit(_main(sys.argv[1:]))
