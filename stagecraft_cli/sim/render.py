"""Offscreen rendering of a model's cameras with as few passes as the images asked for need.

``mujoco.Renderer`` renders once per image kind: RGB, then depth (a second pass), then
segmentation (a third). Here the colour pass also gives depth (``mjr_readPixels`` reads both
buffers of the same pass), and segmentation, when asked, is one more pass with MuJoCo's
segmentation flags; depth then comes from that pass, as ``mujoco.Renderer`` computes it. So:
RGB or RGB + depth is one pass, anything with segmentation is two.

One GL context, one ``MjrContext`` and one ``MjvScene`` per model serve every image size up to
the model's offscreen buffer (``visual/global offwidth x offheight``): each size is a viewport
of the same framebuffer, which is what ``mujoco.Renderer`` draws into too, so the pixels are
the same as one ``mujoco.Renderer`` per size gives, at one context's memory. A closed
renderer's GL context is kept for the next renderer made in the same thread (the
``MjrContext``, which holds the model's meshes and textures, is freed).

Depth is linearised exactly as ``mujoco.Renderer`` does it (MuJoCo 4.0.1,
``mujoco/rendering/classic/renderer.py``): reversed-Z depth map, clip planes ``znear * extent``
and ``zfar * extent`` in float32, the hyperbola undone in float64, the result cast to float32.
"""

from __future__ import annotations

import contextlib
import threading

import numpy as np

# GL contexts given back by ``CameraRenderer.close()``, per thread (a context is current in one
# thread only; a thread's pool goes when the thread ends). Reusing one skips EGL context creation
# and llvmpipe's shader compilation, about 40 ms of the first frame of every new workspace (each
# episode builds one).
_IDLE = threading.local()
_MAX_IDLE_PER_THREAD = 2


def _idle_contexts() -> list:
    idle = getattr(_IDLE, "contexts", None)
    if idle is None:
        idle = _IDLE.contexts = []
    return idle


def _gl_context_class():
    try:
        from mujoco.rendering.classic.gl_context import GLContext
    except ImportError:  # older layouts
        from mujoco.gl_context import GLContext
    return GLContext


class CameraRenderer:
    """Renders a model's cameras offscreen: ``render(data, camera, width, height, ...)``.

    Shadows, reflections and the skybox are off (multisampling is the model's
    ``visual/quality offsamples``)."""

    def __init__(self, model, max_geom: int = 10000):
        import mujoco

        self._mj = mujoco
        self.model = model
        self.max_width = int(model.vis.global_.offwidth)
        self.max_height = int(model.vis.global_.offheight)
        self._gl = None
        self._con = None
        self.scene = mujoco.MjvScene(model=model, maxgeom=max_geom)
        self.option = mujoco.MjvOption()
        for f in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                  mujoco.mjtRndFlag.mjRND_SKYBOX):
            self.scene.flags[f] = 0
        self._seg_flags = (int(mujoco.mjtRndFlag.mjRND_SEGMENT),
                           int(mujoco.mjtRndFlag.mjRND_IDCOLOR))
        self._thread = threading.get_ident()
        cls = _gl_context_class()
        if cls is not None:
            idle = _idle_contexts()
            self._gl = idle.pop() if idle else cls(self.max_width, self.max_height)
            self._gl.make_current()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rects: dict[tuple[int, int], object] = {}
        extent = model.stat.extent
        self._znear = np.float32(model.vis.map.znear * extent)
        self._zfar = np.float32(model.vis.map.zfar * extent)
        self._geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)

    def _rect(self, width: int, height: int):
        r = self._rects.get((width, height))
        if r is None:
            if width > self.max_width or height > self.max_height:
                raise ValueError(f"image {width}x{height} is larger than the offscreen buffer "
                                 f"{self.max_width}x{self.max_height} (the model's visual/global "
                                 "offwidth, offheight)")
            r = self._rects[(width, height)] = self._mj.MjrRect(0, 0, width, height)
        return r

    def render(self, data, camera_id: int, width: int, height: int, *, rgb: bool = True,
               depth: bool = False, segmentation: bool = False):
        """Render camera ``camera_id`` at ``data``'s state. Returns ``(rgb, depth, seg)``:
        ``uint8`` (H, W, 3), ``float32`` (H, W) metres along the optical axis (the far plane
        where nothing is drawn) and the segmentation pass's per-pixel geom ids ``int32``
        (H, W), -1 where no geom is drawn; None for what was not asked."""
        mj = self._mj
        if self._con is None:
            raise RuntimeError("render called after close")
        rect = self._rect(width, height)
        if self._gl is not None:
            self._gl.make_current()
        self._camera.fixedcamid = camera_id
        scn = self.scene
        mj.mjv_updateScene(self.model, data, self.option, None, self._camera,
                           mj.mjtCatBit.mjCAT_ALL.value, scn)
        img = dep = seg = None
        # depth from the colour pass only when no segmentation pass follows
        raw_depth = np.empty((height, width), np.float32) if depth else None
        if rgb:
            img = np.empty((height, width, 3), np.uint8)
            mj.mjr_render(rect, scn, self._con)
            mj.mjr_readPixels(img, None if segmentation else raw_depth, rect, self._con)
        if segmentation or (depth and not rgb):
            # what mujoco.Renderer does for depth and segmentation alike
            f_seg, f_id = self._seg_flags
            old = int(scn.flags[f_seg]), int(scn.flags[f_id])
            scn.flags[f_seg] = 1
            scn.flags[f_id] = 1
            try:
                ids = np.empty((height, width, 3), np.uint8) if segmentation else None
                mj.mjr_render(rect, scn, self._con)
                mj.mjr_readPixels(ids, raw_depth, rect, self._con)
            finally:
                scn.flags[f_seg], scn.flags[f_id] = old
            if segmentation:
                seg = self._geom_ids(ids)
        if self._gl is not None:  # EGL/OSMesa/GLFW read bottom-up
            if img is not None:
                img = img[::-1].copy()
            if seg is not None:
                seg = seg[::-1].copy()
            if raw_depth is not None:
                raw_depth = raw_depth[::-1]
        if raw_depth is not None:
            dep = self._linear_depth(raw_depth, orthographic=bool(scn.camera[0].orthographic))
        return img, dep, seg

    def _linear_depth(self, buf: np.ndarray, orthographic: bool) -> np.ndarray:
        zfar, znear = self._zfar, self._znear
        z = buf.astype(np.float64)  # float64 as mujoco.Renderer; in place, same values
        if orthographic:
            z *= np.float64(zfar - znear)
            np.subtract(np.float64(zfar), z, out=z)
        else:
            c_coef = -(zfar + znear) / (zfar - znear)
            d_coef = -(np.float32(2) * zfar * znear) / (zfar - znear)
            c_coef = np.float32(-0.5) * c_coef - np.float32(0.5)  # reversed Z
            d_coef = np.float32(-0.5) * d_coef
            z += np.float64(c_coef)
            np.divide(np.float64(d_coef), z, out=z)
        return z.astype(np.float32)

    def _geom_ids(self, ids: np.ndarray) -> np.ndarray:
        code = (ids[:, :, 0].astype(np.int32) | (ids[:, :, 1].astype(np.int32) << 8)
                | (ids[:, :, 2].astype(np.int32) << 16))
        scn = self.scene
        lut = np.full(scn.ngeom + 1, -1, np.int32)  # code 0: background
        gt = self._geom_type
        for g in scn.geoms[:scn.ngeom]:
            if g.segid != -1 and g.objtype == gt:
                lut[g.segid + 1] = g.objid
        return lut[code]

    def close(self, *, keep_context: bool = True) -> None:
        """Free the ``MjrContext``; keep the GL context for the next renderer in this thread
        (``keep_context=False``, or from another thread: destroy it)."""
        gl, self._gl = self._gl, None
        con, self._con = self._con, None
        if con is not None:
            if gl is not None:
                with gl.as_current():
                    con.free()
            else:
                con.free()
        if gl is None:
            return
        idle = _idle_contexts()
        if (keep_context and threading.get_ident() == self._thread
                and len(idle) < _MAX_IDLE_PER_THREAD):
            idle.append(gl)
        else:
            gl.free()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # interpreter shutdown
            self.close(keep_context=False)
