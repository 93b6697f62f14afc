"""The :class:`Renderer`: one offscreen OpenGL context that renders Frames (see :mod:`synthgaze.render`)."""

from __future__ import annotations

import hashlib
import logging
import weakref
from collections import OrderedDict

import numpy as np

from synthgaze.render.pipeline import Pipeline
from synthgaze.render.platform import FIX_HINT, RenderBackendError, make_platform, select_platform
from synthgaze.render.shading import SHADING_MODES, frame_exposure, light_uniforms, projection_matrix
from synthgaze.render.vertices import (
    TESSELLATE_EDGE_M,
    Prepared,
    batch,
    camera_block,
    is_textured,
    object_key,
    prepare,
)
from synthgaze.scenes.frame import Frame, RenderResult, SceneObject

logger = logging.getLogger(__name__)

MAX_INSTANCE_ID = (1 << 24) - 1  # largest integer a float32 holds exactly (with all below it)
_PREPARED_CACHE_SIZE = 256  # non-person objects whose vertex data is kept between frames
_DRAW_CLASS = {"person": 0, "object": 1, "furniture": 1, "structure": 2}  # drawn in this order
_live_renderers: weakref.WeakSet = weakref.WeakSet()  # open Renderers of this process


class Renderer:
    """One offscreen OpenGL context rendering :class:`~synthgaze.scenes.frame.Frame` s of one size.

    Use as a context manager (or call :meth:`close`). Not thread-safe. One per worker
    process is the intended use; several in one process work (each render makes its own
    context current).

    width, height: pixels; every rendered frame's intrinsics must have this size.
    platform: ``"egl"``, ``"osmesa"``, ``"auto"`` or None (see :func:`select_platform`).
    antialias: also draw the colour 4x multisampled and resolve it (edges blend; ids and
        depth are unchanged). Off by default: on llvmpipe it about doubles the cost of a
        frame.
    shading: where light is computed (:data:`SHADING_MODES`): ``"vertex"`` (default) at the
        vertices, triangles being split beforehand to edges of at most
        :data:`TESSELLATE_EDGE_M`, then interpolated (Gouraud), highlights widened to
        ``MAX_SHININESS["vertex"]``; ``"fragment"`` at every pixel (about twice the
        rasterisation time on llvmpipe, 1.4 times a whole frame's). Both share one lighting
        model (see the module); ids and depth do not depend on it.
    Attributes: ``platform`` (the platform in use), ``device`` (which device renders: the EGL
    device index and why it was chosen, see :func:`~synthgaze.render.platform.choose_egl_device`),
    ``gl_renderer`` (the GL_RENDERER string, e.g. "llvmpipe (LLVM 15.0.6, 256 bits)").
    """

    def __init__(self, width: int, height: int, platform: str | None = None, antialias: bool = False,
                 shading: str = "vertex"):
        if int(width) != width or int(height) != height or width < 1 or height < 1:
            raise ValueError(f"renderer size must be positive integers, got {width} x {height}")
        if shading not in SHADING_MODES:
            raise ValueError(f"unknown shading {shading!r}; valid: {', '.join(SHADING_MODES)}")
        self.shading = shading
        self._max_edge = TESSELLATE_EDGE_M if shading == "vertex" else None
        self.width, self.height = int(width), int(height)
        self.antialias = bool(antialias)
        self._platform = None
        self.platform = select_platform(platform)
        try:
            self._platform = make_platform(self.width, self.height, self.platform)
            from OpenGL.GL import GL_RENDERER, glGetString

            raw = glGetString(GL_RENDERER)
            self._gl = Pipeline(self.width, self.height, self.antialias, self.shading)
        except RenderBackendError:
            self._release_platform()
            raise
        except Exception as e:  # any failure to create a context is a backend problem
            self._release_platform()
            raise RenderBackendError(
                f"could not create a {self.platform} OpenGL context ({type(e).__name__}: {e}); {FIX_HINT}"
            ) from e
        _live_renderers.add(self)
        self.gl_renderer = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
        self.device = getattr(self._platform, "synthgaze_device", self.platform)
        self._prepared: OrderedDict[bytes, list] = OrderedDict()  # LRU, object key -> [data, pose, block]
        self._static_key: bytes | None = None  # content of vertex buffer 1
        logger.debug("Renderer %dx%d on %s, %s (%s)", self.width, self.height, self.platform, self.device,
                     self.gl_renderer)

    # -- life cycle -------------------------------------------------------------------
    def close(self) -> None:
        """Free the OpenGL context and every GPU resource (idempotent)."""
        if self._platform is None:
            return
        _live_renderers.discard(self)
        self._platform.make_current()
        self._gl.delete()
        self._release_platform()

    def _release_platform(self) -> None:
        platform, self._platform = self._platform, None
        if platform is None:
            return
        if self.platform == "egl" and len(_live_renderers) > 0:
            # pyrender's delete_context would eglTerminate the EGL display, which every context
            # of this process shares: the other live Renderers would die with this one.
            from OpenGL.EGL import EGL_NO_CONTEXT, EGL_NO_SURFACE, eglDestroyContext, eglMakeCurrent

            if platform._egl_context is not None:
                eglMakeCurrent(platform._egl_display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT)
                eglDestroyContext(platform._egl_display, platform._egl_context)
            platform._egl_context = platform._egl_display = None
        else:
            platform.delete_context()

    def __enter__(self) -> Renderer:  # noqa: PYI034 (typing.Self is 3.11+; we support 3.10)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- rendering --------------------------------------------------------------------
    def render(self, frame: Frame) -> RenderResult:
        """Render ``frame``: colour, planar depth and instance ids (one pass, see the module)."""
        color, instance, depth = self._draw(frame)
        # OpenGL's rows run bottom to top.
        return RenderResult(rgb=np.ascontiguousarray(color[::-1]), depth=np.ascontiguousarray(depth[::-1]),
                            instance=np.ascontiguousarray(instance[::-1]))

    def render_bare(self, frame: Frame) -> None:
        """The render work of :meth:`render`, all of it but turning the images top side up:
        vertex data and scene update, the one pass that makes colour, ids and depth together
        and their read-back. The reference loop for the generator's speed."""
        self._draw(frame)

    def _draw(self, frame: Frame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._platform is None:
            raise RuntimeError("this Renderer is closed")
        self._check(frame)
        lights = light_uniforms(frame)
        exposure = frame_exposure(frame)
        self._platform.make_current()
        try:
            self._sync(frame)
            return self._gl.draw(projection_matrix(frame.camera), lights, float(frame.ambient), exposure)
        finally:
            self._platform.make_uncurrent()

    def _check(self, frame: Frame) -> None:
        cam = frame.camera
        k = cam.intrinsics
        if (k.width, k.height) != (self.width, self.height):
            raise ValueError(f"frame {frame.index} is {k.width}x{k.height} but the renderer is "
                             f"{self.width}x{self.height}; make a Renderer of the frame's size")
        if not 0 < cam.znear < cam.zfar:
            raise ValueError(f"frame {frame.index}: need 0 < znear < zfar, got {cam.znear}, {cam.zfar}")
        seen: dict[int, str] = {}
        for obj in frame.objects:
            iid = int(obj.instance_id)
            if not 0 < iid <= MAX_INSTANCE_ID:
                raise ValueError(f"object {obj.name!r}: instance_id must be in 1..{MAX_INSTANCE_ID}, "
                                 f"got {iid}")
            if iid in seen:
                raise ValueError(f"objects {seen[iid]!r} and {obj.name!r} share instance_id {iid}; "
                                 "ids must be unique within a frame")
            seen[iid] = obj.name

    def _sync(self, frame: Frame) -> None:
        """Fill the vertex buffers for ``frame``: 0 with its people (every frame), 1 with everything
        else, drawn after the people in an order fixed by the frame alone (untextured objects,
        then textured ones; by draw class; nearest first), so that what the depth test keeps
        where two surfaces tie never depends on earlier frames. Buffer 1 is re-filled only when
        its content (objects, their ids, order and the camera) changed."""
        pose = np.asarray(frame.camera.world_from_cam, dtype=np.float64)
        eye = pose[:3, 3]
        people = [o for o in frame.objects if o.category == "person" and not is_textured(o)]
        blocks = []
        for i, obj in enumerate(frame.objects):
            if obj.category == "person" and not is_textured(obj):
                continue
            key = object_key(obj)
            data, block = self._prepared_data(key, obj, pose)
            d = data.center - eye
            textured = data.image is not None
            order = (textured, _DRAW_CLASS.get(obj.category, 1), float(d @ d), i)
            blocks.append((order, key, data, block, [int(obj.instance_id)], key if textured else None))
        blocks.sort(key=lambda b: b[0])
        h = hashlib.blake2b(pose.tobytes(), digest_size=16)
        for b in blocks:
            h.update(b[1])
            h.update(b[4][0].to_bytes(4, "little"))
        static_key = h.digest()
        rebuilt = static_key != self._static_key
        if rebuilt:
            self._gl.upload(1, batch([b[2:] for b in blocks]))
            self._static_key = static_key
        person_blocks = []
        if people:
            data = prepare(people, self._max_edge)
            person_blocks.append((data, camera_block(data, pose), [int(o.instance_id) for o in people], None))
        self._gl.upload(0, batch(person_blocks))
        logger.debug("frame %d: %d objects, %d people's parts, buffer of the rest %s", frame.index,
                     len(frame.objects), len(people), "re-filled" if rebuilt else "kept")

    def _prepared_data(self, key: bytes, obj: SceneObject, pose: np.ndarray) -> tuple[Prepared, np.ndarray]:
        """Cached :func:`prepare` of one object and its :func:`camera_block` for ``pose``."""
        entry = self._prepared.get(key)
        if entry is None:
            data = prepare([obj], self._max_edge)
            entry = [data, None, None]  # data, pose bytes, camera block
            self._prepared[key] = entry
            while len(self._prepared) > _PREPARED_CACHE_SIZE:
                self._prepared.popitem(last=False)
        else:
            self._prepared.move_to_end(key)
        pose_key = pose.tobytes()
        if entry[1] != pose_key:
            entry[1], entry[2] = pose_key, camera_block(entry[0], pose)
        return entry[0], entry[2]
