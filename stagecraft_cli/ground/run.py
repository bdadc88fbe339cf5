"""The ``ground`` stage: plan + scene -> targets (and the annotated image). No CLI code here."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stagecraft_cli import __version__
from stagecraft_cli.episodes.model import CameraCalibration
from stagecraft_cli.errors import BadInput
from stagecraft_cli.ground import geometry as geo
from stagecraft_cli.ground.detectors import Candidate, Detector, SimDetector
from stagecraft_cli.ground.masks import mask_from_box_depth
from stagecraft_cli.ground.plan_input import PlanInfo, read_plan
from stagecraft_cli.ground.select import Choice, choose
from stagecraft_cli.ground.targets import (
    Alternative,
    Extent,
    FileRef,
    Grasp,
    Inputs,
    Status,
    Summary,
    Target,
    Targets,
)
from stagecraft_cli.util.digest import array_digest, bytes_digest, file_digest

MIN_POINTS = 20  # fewer valid-depth pixels than this inside a mask: no 3D estimate


@dataclass
class Scene:
    """An RGB image with aligned depth (metres) and the calibration that relates them."""

    rgb: np.ndarray
    depth: np.ndarray
    calib: CameraCalibration
    rgb_ref: FileRef
    depth_ref: FileRef
    snapshot_ref: FileRef | None = None
    camera_ref: FileRef | None = None
    segmentation: np.ndarray | None = None
    segmentation_ref: FileRef | None = None
    id_to_name: dict[str, str] = field(default_factory=dict)
    digests: set[str] = field(default_factory=set)  # every digest the plan may record for it


def _ref(path: Path) -> FileRef:
    return FileRef(path=str(path), digest=file_digest(path))


def _read_depth(path: Path, scale: float) -> np.ndarray:
    from stagecraft_cli.episodes.snapshot import read_depth_png

    if not path.is_file():
        raise BadInput("depth image not found", path=path)
    if path.suffix.lower() == ".npy":
        d = np.load(path, allow_pickle=False)
        if d.ndim != 2:
            raise BadInput("depth array must be 2-D (H, W)", path=path)
        return d.astype(np.float32) * np.float32(scale)
    return read_depth_png(path, scale)


def load_scene(scene: str | Path, *, camera_file: str | Path | None = None,
               depth_file: str | Path | None = None, view: str | None = None) -> Scene:
    """From ``now.png`` (with its ``now.snapshot.json`` if present) or ``now.snapshot.json``."""
    from stagecraft_cli.episodes.snapshot import SUFFIX, load_snapshot, read_rgb, sidecar_for
    from stagecraft_cli.ground.calibration import load_calibration_file

    p = Path(scene)
    if not p.exists():
        raise BadInput("scene not found", path=p)
    has_snapshot = p.name.endswith(SUFFIX) or sidecar_for(p).is_file()
    calib = load_calibration_file(camera_file) if camera_file else None
    camera_ref = _ref(Path(camera_file)) if camera_file else None
    seg = seg_ref = None
    id_to_name: dict[str, str] = {}
    snap_ref = None
    if has_snapshot:
        snap, root = load_snapshot(p)
        js = p if p.name.endswith(SUFFIX) else sidecar_for(p)
        snap_ref = _ref(js)
        cam_name = view or snap.main_camera
        if cam_name not in snap.cameras:
            raise BadInput(f"snapshot has no camera {cam_name!r} "
                           f"(has {', '.join(snap.cameras)})", path=js)
        cam = snap.cameras[cam_name]
        rgb_path = p if (not p.name.endswith(SUFFIX) and view is None) else root / cam.rgb
        calib = calib or cam.calibration
        if depth_file is None:
            if cam.depth is None:
                raise BadInput(f"snapshot has no depth for camera {cam_name!r}", path=js)
            depth_file = root / cam.depth
        if cam.segmentation is not None:
            import cv2

            seg_path = root / cam.segmentation
            seg = cv2.imread(str(seg_path), cv2.IMREAD_UNCHANGED)
            if seg is None or seg.ndim != 2:
                raise BadInput("segmentation image is unreadable or not single-channel",
                               path=seg_path)
            seg_ref = _ref(seg_path)
            id_to_name = dict(snap.segmentation)
    else:
        rgb_path = p
    if depth_file is None:
        raise BadInput("no depth for this scene: pass --depth, or a scene with its "
                       "snapshot file (now.png beside now.snapshot.json)", path=p)
    if calib is None:
        raise BadInput("no camera calibration: pass --camera calib.json, or a snapshot that "
                       "carries one", path=p)
    if calib.base_T_camera is None:
        raise BadInput("camera calibration has no base_T_camera (camera-to-base transform)",
                       path=camera_file or p)
    rgb = read_rgb(rgb_path)
    depth_path = Path(depth_file)
    scale = calib.depth_scale
    if depth_path.suffix.lower() == ".png" and scale == 1.0:
        scale = 0.001  # a 16-bit PNG stores millimetres unless the calibration says otherwise
    depth = _read_depth(depth_path, scale)
    h, w = rgb.shape[:2]
    if depth.shape != (h, w):
        raise BadInput(f"depth is {depth.shape[1]}x{depth.shape[0]} but the RGB image is "
                       f"{w}x{h}; they must be aligned pixel for pixel", path=depth_path)
    if (calib.width, calib.height) != (w, h):
        raise BadInput(f"calibration is for {calib.width}x{calib.height} images, the scene is "
                       f"{w}x{h}", path=camera_file or p)
    if seg is not None and seg.shape != (h, w):
        raise BadInput("segmentation and RGB differ in size", path=p)
    if not geo.valid_depth(depth).any():
        raise BadInput("depth has no valid pixel", path=depth_path)
    rgb_ref = _ref(rgb_path)
    digests = {rgb_ref.digest, array_digest(rgb)}
    if snap_ref:
        digests.add(snap_ref.digest)
    return Scene(rgb=rgb, depth=depth, calib=calib, rgb_ref=rgb_ref, depth_ref=_ref(depth_path),
                 snapshot_ref=snap_ref, camera_ref=camera_ref, segmentation=seg,
                 segmentation_ref=seg_ref, id_to_name=id_to_name, digests=digests)


@dataclass
class Located:
    """3D of one candidate."""

    mask: np.ndarray
    mask_source: str
    valid: int
    grasp: geo.GraspEstimate | None
    pixel: tuple[float, float] | None


def locate(scene_depth: np.ndarray, calib: CameraCalibration, cand: Candidate) -> Located:
    """Mask (the detector's, or one built from depth inside the box) -> grasp estimate."""
    K = calib.K()
    base_T_camera = calib.transform()
    if cand.mask is not None:
        mask, how = cand.mask.astype(bool), "detector"
    else:
        mask, how = mask_from_box_depth(scene_depth, cand.box_xyxy, K, base_T_camera,
                                        distortion=calib.distortion)
    p_camera, _ = geo.mask_points_camera(K, scene_depth, mask, calib.distortion)
    if len(p_camera) < MIN_POINTS:
        return Located(mask, how, len(p_camera), None, None)
    keep = geo.reject_outliers(p_camera)
    p_base = geo.transform_points(base_T_camera, p_camera[keep])
    g = geo.estimate_grasp(p_base, rejected=int((~keep).sum()))
    p_cam = geo.transform_points(geo.invert_transform(base_T_camera), np.array([g.position]))
    uv = geo.project(K, p_cam)[0] if p_cam[0, 2] > 0 else None
    return Located(mask, how, len(p_camera), g,
                   None if uv is None else (float(uv[0]), float(uv[1])))


def _target(choice: Choice, detector: str, loc: Located | None, calib: CameraCalibration,
            alternatives: list[Alternative]) -> Target:
    q = choice.query
    base = dict(name=q.name, description=q.description, detector=detector,
                below_threshold=choice.below_threshold, alternatives=alternatives,
                candidates=(0 if choice.best is None else 1 + len(choice.alternatives)))
    if choice.best is None:
        return Target(status=Status.not_found, reason=choice.reason, **base)
    c = choice.best.candidate
    common = dict(score=c.score, agreement=choice.best.agreement, rank=choice.best.rank,
                  label=c.label, box_xyxy=tuple(c.box_xyxy))
    assert loc is not None
    if loc.grasp is None:
        return Target(status=Status.no_depth, mask_source=loc.mask_source,
                      mask_area_px=int(loc.mask.sum()), valid_depth_px=loc.valid,
                      reason=f"only {loc.valid} valid depth pixel(s) inside the mask "
                      f"(need {MIN_POINTS})", **common, **base)
    g = loc.grasp
    grasp = Grasp(position=g.position, yaw=g.grasp_yaw,
                  quaternion=geo.yaw_quaternion_top_down(g.grasp_yaw), yaw_defined=g.yaw_defined)
    status = Status.ambiguous if choice.status == "ambiguous" else Status.found
    return Target(status=status, reason=choice.reason, mask_source=loc.mask_source,
                  mask_area_px=int(loc.mask.sum()), valid_depth_px=loc.valid,
                  inlier_px=g.points, pixel=loc.pixel, position=g.position, centroid=g.centroid,
                  grasp=grasp, extent=Extent(length=g.extent[0], width=g.extent[1],
                                             height=g.extent[2], major_axis_yaw=g.yaw),
                  **common, **base)


@dataclass
class GroundResult:
    targets: Targets
    annotations: list[dict]
    rgb: np.ndarray

    @property
    def all_found(self) -> bool:
        return all(t.status == Status.found for t in self.targets.objects)


def check_scene(plan: PlanInfo, scene: Scene, allow_other_scene: bool) -> str:
    if not plan.scene_digests:
        return "not checked: the plan records no scene digest"
    if scene.digests & set(plan.scene_digests):
        return "plan's scene digest matches"
    if allow_other_scene:
        return "MISMATCH overridden by --allow-other-scene"
    raise BadInput(f"the plan was made for another scene (plan records {plan.scene_digests[0]}"
                   f"{' at ' + plan.scene_path if plan.scene_path else ''}; this scene is "
                   f"{scene.rgb_ref.digest}); pass --allow-other-scene to ground it anyway")


def make_detector(kind: str, scene: Scene, *, model: str | None = None,
                  box_format: str | None = None, provider_options: dict | None = None
                  ) -> Detector:
    if kind == "sim":
        if scene.segmentation is None:
            raise BadInput("--detector sim needs the segmentation rendered with a simulator "
                           "snapshot; this scene has none (use --detector vlm or sam3)")
        return SimDetector(scene.segmentation, scene.id_to_name)
    if kind == "vlm":
        from stagecraft_cli.ground.vlm import VlmDetector

        if not model:
            raise BadInput("--detector vlm needs --model SPEC (e.g. gemini:gemini-2.5-pro or "
                           "openai-compat:http://127.0.0.1:8000/v1#qwen3-vl)")
        return VlmDetector.from_spec(model, box_format=box_format, **(provider_options or {}))
    if kind == "sam3":
        from stagecraft_cli.ground.sam3 import Sam3Detector

        return Sam3Detector(model)
    raise BadInput(f"unknown detector {kind!r} (use sim, vlm or sam3)")


def ground_scene(plan: PlanInfo, plan_ref: FileRef, scene: Scene, detector: Detector, *,
                 min_score: float = 0.5, scene_check: str = "") -> GroundResult:
    """Detect, choose and locate every planned object. Every object gets a target, whatever
    happens to it: nothing is dropped."""
    queries = plan.queries
    candidates = detector.detect(scene.rgb, queries) if queries else []
    targets: list[Target] = []
    notes: list[dict] = []
    K = scene.calib.K()
    b_T_c = scene.calib.transform()
    c_T_b = geo.invert_transform(b_T_c)
    for q in queries:
        ch = choose(scene.rgb, q, candidates, min_score=min_score)
        loc = locate(scene.depth, scene.calib, ch.best.candidate) if ch.best else None
        alts = []
        for r in ch.alternatives:
            aloc = locate(scene.depth, scene.calib, r.candidate)
            alts.append(Alternative(score=r.candidate.score, rank=r.rank, agreement=r.agreement,
                                    box_xyxy=tuple(r.candidate.box_xyxy), label=r.candidate.label,
                                    position=aloc.grasp.position if aloc.grasp else None))
        t = _target(ch, detector.name, loc, scene.calib, alts)
        targets.append(t)
        yaw_dir = None
        if t.grasp is not None and t.grasp.yaw_defined and t.extent is not None:
            half = max(t.extent.width / 2, 0.02)
            p0 = np.array(t.grasp.position)
            p1 = p0 + half * np.array([math.cos(t.grasp.yaw), math.sin(t.grasp.yaw), 0.0])
            uv = geo.project(K, geo.transform_points(c_T_b, np.stack([p0, p1])))
            yaw_dir = tuple(uv[1] - uv[0])
        notes.append({"name": t.name, "status": t.status.value, "score": t.score,
                      "box": t.box_xyxy, "mask": loc.mask if loc else None, "pixel": t.pixel,
                      "yaw_pixel_dir": yaw_dir})
    counts = {s.value: sum(t.status == s for t in targets) for s in Status}
    warnings = list(getattr(detector, "warnings", []) or [])
    tg = Targets(
        tool_version=__version__,
        inputs=Inputs(plan=plan_ref, scene=scene.rgb_ref, snapshot=scene.snapshot_ref,
                      depth=scene.depth_ref, camera=scene.camera_ref,
                      segmentation=scene.segmentation_ref if detector.name == "sim" else None,
                      scene_check=scene_check),
        detector=detector.describe(), min_score=min_score, camera=scene.calib, objects=targets,
        summary=Summary(**counts), warnings=warnings)
    return GroundResult(tg, notes, scene.rgb)


def ground(plan_path: str | Path, scene_path: str | Path, *, detector: str = "sim",
           model: str | None = None, camera_file: str | Path | None = None,
           depth_file: str | Path | None = None, view: str | None = None,
           min_score: float = 0.5, allow_other_scene: bool = False,
           box_format: str | None = None, provider_options: dict | None = None) -> GroundResult:
    """Everything ``stagecraft ground`` does before writing files."""
    if not 0.0 <= min_score <= 1.0:
        raise BadInput(f"--min-score must be within 0..1, not {min_score:g}")
    plan, raw = read_plan(plan_path)
    plan_ref = FileRef(path=str(plan_path), digest=bytes_digest(raw))
    scene = load_scene(scene_path, camera_file=camera_file, depth_file=depth_file, view=view)
    check = check_scene(plan, scene, allow_other_scene)
    det = make_detector(detector, scene, model=model, box_format=box_format,
                        provider_options=provider_options)
    return ground_scene(plan, plan_ref, scene, det, min_score=min_score, scene_check=check)
