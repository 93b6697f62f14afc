"""Frame -> RGB, planar depth and instance ids, with pyrender (the only module that uses OpenGL).

One :class:`Renderer` owns one offscreen OpenGL context (create it inside each worker
process: contexts belong to one thread) and one persistent pyrender scene. For each
frame it brings the scene up to date (camera, lights, meshes) and makes two passes:

1. the colour pass (pyrender): PBR shading, no shadows, single-sampled unless the
   Renderer was made with ``antialias=True`` -> ``rgb``. This is all
   :meth:`Renderer.render_bare` does.
2. the label pass (a small shader of this module, one draw call for the whole frame):
   into a single-sample float framebuffer it writes, at every pixel centre, the
   ``SceneObject.instance_id`` of the nearest surface (an integer below 2**24, exact in
   float32, flat-interpolated so never blended) and its planar depth (interpolated
   from camera-frame vertex z computed in float64 on the CPU, so exact to float32
   rounding rather than to the z-buffer's resolution) -> ``instance``, ``depth``.
   Depth and ids therefore always describe the same surface. Without antialiasing the
   two passes cover exactly the same pixels; with it, ``rgb`` blends object edges while
   ids and depth stay those of the surface at the pixel centre.

Conventions (see :mod:`synthgaze.camera`): the camera is a pinhole with the frame's
intrinsics; pyrender's principal point is shifted by +0.5 px so that integer pixel
coordinates are pixel centres (OpenCV); the pose goes through
:func:`synthgaze.camera.opencv_to_opengl_pose`, the only conversion. Depth is planar z
in metres, NaN where nothing was hit (or outside ``[Camera.znear, Camera.zfar]``).

Meshes are drawn as given, in world coordinates. Back faces are culled in both passes,
so every mesh must be wound counter-clockwise as seen from where it should be visible
(closed meshes outward, room walls facing into the room). Colours come from
``mesh.visual`` (face colours, vertex colours, or a texture with UVs); alpha is ignored
(every surface is opaque). Normals are the mesh's vertex normals except across creases
sharper than :data:`CREASE_ANGLE_DEG`, where the face normal is used, so a box has flat
faces and a sphere is smooth.

Speed. pyrender's per-mesh Python overhead (about 0.5 ms per mesh and pass) would
dominate a scene of 50 objects, so objects are drawn in the colour pass as a handful of
merged meshes, one per draw class (people, other objects, room structure) and material
(roughness, metallic; textured objects alone). Per-object vertex data and the merged
meshes are cached by content hash, so a scene layout repeated over consecutive frames is
neither rebuilt nor re-uploaded; meshes absent from the current frame leave the GPU.
Shading dominates on llvmpipe (a full-screen layer of pyrender's PBR shader costs about
as much as the rest of the frame), so triangles are drawn nearest first (sorted inside
each merged mesh, people before objects before the room's shell) and the depth test
rejects hidden fragments before they are shaded. llvmpipe's thread count is read by
Mesa from ``LP_NUM_THREADS``, which this module never sets (the runner does).

Platform: :func:`select_platform` picks EGL or OSMesa before OpenGL is first imported
(``PYOPENGL_PLATFORM`` cannot change afterwards).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import os
import subprocess
import sys
import weakref
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from synthgaze.camera import opencv_to_opengl_pose, world_to_camera
from synthgaze.frame import Frame, Light, SceneObject

logger = logging.getLogger(__name__)

PLATFORMS = ("egl", "osmesa")
PLATFORM_ENV = "SYNTHGAZE_GL"  # "egl" | "osmesa" | "auto" (default)
CREASE_ANGLE_DEG = 30.0
MAX_INSTANCE_ID = (1 << 24) - 1  # largest integer a float32 holds exactly (with all below it)
_PREPARED_CACHE_SIZE = 256  # non-person objects whose colour-pass vertex data is kept between frames
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)
_SPOT_OUTER_CONE = np.pi / 4.0
_CV_TO_GL_AXES = np.array([1.0, -1.0, -1.0])
_DRAW_CLASS = {"person": 0, "object": 1, "furniture": 1, "structure": 2}  # drawn in this order
_FIX_HINT = (
    "install the Debian/Ubuntu packages libegl1 libgl1-mesa-dri (EGL) or libosmesa6 (OSMesa), "
    f"or choose a platform with {PLATFORM_ENV}=egl|osmesa"
)
_PROBE_SCRIPT = "import pyrender; r = pyrender.OffscreenRenderer(8, 8); r.delete()"
_probe_results: dict[str, str | None] = {}  # platform -> None (works) or the failure's last line
_live_renderers: weakref.WeakSet = weakref.WeakSet()  # open Renderers of this process

_LABEL_VERT = """#version 330 core
layout(location = 0) in vec3 position;  // OpenGL camera frame, metres
layout(location = 1) in float instance; // integer-valued
uniform mat4 P;
flat out float v_instance;
out float v_depth;
void main() {
    gl_Position = P * vec4(position, 1.0);
    v_instance = instance;
    v_depth = -position.z;  // planar depth
}
"""
_LABEL_FRAG = """#version 330 core
flat in float v_instance;
in float v_depth;
layout(location = 0) out vec2 out_label;
void main() {
    out_label = vec2(v_instance, v_depth);
}
"""


class RenderBackendError(RuntimeError):
    """No usable OpenGL platform (or the chosen one failed to create a context)."""


# --------------------------------------------------------------------------------------
# Platform selection
# --------------------------------------------------------------------------------------
def _probe(platform: str) -> str | None:
    """Try to create an offscreen context with ``platform`` in a short subprocess.

    A failed EGL attempt can leave PyOpenGL unusable in the process that tried, hence the
    subprocess. Returns None when it works, else the last line of the error. Cached.
    """
    if platform in _probe_results:
        return _probe_results[platform]
    env = dict(os.environ, PYOPENGL_PLATFORM=platform)
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE_SCRIPT], check=False, env=env,
                              capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as e:
        failure: str | None = f"probe did not run ({e})"
    else:
        lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
        failure = None if proc.returncode == 0 else (lines[-1] if lines else f"exit code {proc.returncode}")
    _probe_results[platform] = failure
    logger.debug("OpenGL platform probe %s: %s", platform, "ok" if failure is None else failure)
    return failure


def _opengl_loaded() -> bool:
    return "OpenGL.GL" in sys.modules or "OpenGL.platform" in sys.modules


def select_platform(preferred: str | None = None) -> str:
    """Choose the PyOpenGL platform, set ``os.environ["PYOPENGL_PLATFORM"]`` and return its name.

    Must run before anything imports OpenGL (pyrender does at import). Precedence:
    ``preferred`` (``"egl"``, ``"osmesa"`` or ``"auto"``; None = no preference), then an
    already-set ``PYOPENGL_PLATFORM`` (respected as is, without a probe, so worker
    processes that inherit their parent's choice start at no cost), then the environment
    variable ``SYNTHGAZE_GL``, then ``"auto"``. ``"auto"`` tries EGL first, then OSMesa.
    A platform is accepted only after an 8x8 offscreen context was actually created with
    it in a short subprocess (a failed EGL attempt can poison PyOpenGL in the process
    that made it); results are cached per process.

    Raises ValueError for an unknown name; RenderBackendError when no platform works, or
    when OpenGL is already loaded with another platform.
    """
    valid = PLATFORMS + ("auto",)
    current = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    choice = (preferred or "").strip().lower()
    if choice and choice not in valid:
        raise ValueError(f"unknown OpenGL platform {preferred!r}; valid: {', '.join(valid)}")
    if current and choice in ("", "auto", current):
        if current not in PLATFORMS:
            raise RenderBackendError(
                f"PYOPENGL_PLATFORM={current!r} is not supported by synthgaze; use one of "
                f"{', '.join(PLATFORMS)} (or unset it and let {PLATFORM_ENV} choose)")
        return current
    if _opengl_loaded():
        raise RenderBackendError(
            f"OpenGL is already loaded (platform {current or 'default'!r}), so the platform cannot "
            f"change to {choice or 'auto'!r} in this process; call select_platform before importing "
            "pyrender or OpenGL")
    if not choice:
        choice = os.environ.get(PLATFORM_ENV, "auto").strip().lower() or "auto"
        if choice not in valid:
            raise ValueError(f"{PLATFORM_ENV}={choice!r} is not a valid OpenGL platform; "
                             f"valid: {', '.join(valid)}")
    candidates = PLATFORMS if choice == "auto" else (choice,)
    failures = []
    for name in candidates:
        failure = _probe(name)
        if failure is None:
            os.environ["PYOPENGL_PLATFORM"] = name
            logger.info("OpenGL platform: %s", name)
            return name
        failures.append(f"{name}: {failure}")
    raise RenderBackendError(f"no working OpenGL platform (tried {'; '.join(failures)}); {_FIX_HINT}")


# --------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RenderResult:
    """One rendered frame.

    rgb: (H, W, 3) uint8, colour pass.
    depth: (H, W) float32 metres, planar z (OpenCV camera frame) of the surface at each
        pixel centre, NaN where nothing was hit.
    instance: (H, W) int32, ``SceneObject.instance_id`` of that surface, 0 = nothing.
    """

    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray


# --------------------------------------------------------------------------------------
# Scene -> vertex data
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Prepared:
    """Colour-pass vertex data of one or more objects: unindexed triangle corners, float32.

    positions, normals: (3F, 3) world metres / unit vectors; colors: (3F, 4) in [0, 1],
    opaque; texcoords: (3F, 2) or None; image: (h, w, 4) uint8 RGBA texture or None.
    """

    positions: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    texcoords: np.ndarray | None = None
    image: np.ndarray | None = None


def _object_key(obj: SceneObject) -> bytes:
    """Content hash of what the colour pass draws for ``obj`` (geometry, colours, material)."""
    m = obj.mesh
    h = hashlib.blake2b(digest_size=16)
    h.update(np.ascontiguousarray(m.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(m.faces, dtype=np.int64).tobytes())
    visual = m.visual
    kind = visual.kind if visual is not None else None
    h.update(repr((kind, float(obj.roughness), float(obj.metallic))).encode())
    if kind == "face":
        h.update(np.ascontiguousarray(visual.face_colors).tobytes())
    elif kind == "vertex":
        h.update(np.ascontiguousarray(visual.vertex_colors).tobytes())
    elif kind == "texture":
        uv = getattr(visual, "uv", None)
        if uv is not None:
            h.update(np.ascontiguousarray(uv, dtype=np.float64).tobytes())
        image = getattr(visual.material, "image", None)
        if image is not None:
            h.update(np.asarray(image).tobytes())
        main = getattr(visual.material, "main_color", None)
        h.update(repr(None if main is None else np.asarray(main).tolist()).encode())
    return h.digest()


def _corner_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3, 3) float64 per-corner normals of a triangle mesh.

    vertices: (V, 3); faces: (F, 3) counter-clockwise. A corner takes the area-weighted
    vertex normal unless that deviates from its face's normal by more than
    :data:`CREASE_ANGLE_DEG`, in which case it takes the face normal (so creases stay sharp).
    """
    tri = vertices[faces]  # (F, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (F, 3), length = 2 * area
    flat_idx = faces.reshape(-1)
    vn = np.stack([np.bincount(flat_idx, weights=np.repeat(cross[:, k], 3), minlength=len(vertices))
                   for k in range(3)], axis=1)  # (V, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        fn = cross / np.linalg.norm(cross, axis=1, keepdims=True)
        vn = vn / np.linalg.norm(vn, axis=1, keepdims=True)
    fn = np.nan_to_num(fn)
    vn = np.nan_to_num(vn)[faces]  # (F, 3, 3)
    smooth = np.einsum("fcd,fd->fc", vn, fn) >= np.cos(np.deg2rad(CREASE_ANGLE_DEG))  # (F, 3)
    return np.where(smooth[..., None], vn, fn[:, None, :])


def _is_textured(obj: SceneObject) -> bool:
    """True when ``obj`` has a texture image and one UV pair per vertex."""
    visual = obj.mesh.visual
    if visual is None or visual.kind != "texture":
        return False
    uv = getattr(visual, "uv", None)
    return (uv is not None and len(uv) == len(obj.mesh.vertices)
            and getattr(visual.material, "image", None) is not None)


def _corner_colors(obj: SceneObject, faces: np.ndarray) -> np.ndarray:
    """(3F, 4) float32 opaque RGBA in [0, 1] per triangle corner (white for textured objects)."""
    visual = obj.mesh.visual
    kind = visual.kind if visual is not None else None
    n = 3 * len(faces)
    if kind == "face":
        colors = np.repeat(np.asarray(visual.face_colors, dtype=np.float32) / 255.0, 3, axis=0)
    elif kind == "vertex":
        colors = (np.asarray(visual.vertex_colors, dtype=np.float32) / 255.0)[faces].reshape(n, -1)
    elif kind == "texture" and _is_textured(obj):
        colors = np.ones((n, 4), dtype=np.float32)
    elif kind == "texture" and getattr(visual.material, "main_color", None) is not None:
        main = np.asarray(visual.material.main_color, dtype=np.float32).reshape(-1)[:4] / 255.0
        colors = np.broadcast_to(main, (n, len(main)))
    else:
        colors = np.broadcast_to(_DEFAULT_RGBA, (n, 4))
    out = np.ones((n, 4), dtype=np.float32)
    out[:, :3] = colors[:, :3]
    return out


def _prepare(objs: list[SceneObject]) -> _Prepared:
    """Vertex data of several untextured objects merged, or of one (possibly textured) object.
    Normals are computed for the whole batch at once (objects share no vertices)."""
    verts, faces = [], []
    for obj in objs:
        f = np.asarray(obj.mesh.faces)
        v = np.asarray(obj.mesh.vertices, dtype=np.float64)
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"object {obj.name!r}: mesh needs (F, 3) triangle faces, got shape {f.shape}")
        verts.append(v)
        faces.append(f)
    starts = np.cumsum([0] + [len(v) for v in verts[:-1]])
    vertices = np.concatenate(verts)
    all_faces = np.concatenate([f + s0 for f, s0 in zip(faces, starts)])
    n = 3 * len(all_faces)
    positions = vertices.astype(np.float32)[all_faces].reshape(n, 3)
    normals = _corner_normals(vertices, all_faces).reshape(n, 3).astype(np.float32)
    colors = np.concatenate([_corner_colors(obj, f) for obj, f in zip(objs, faces)])
    if len(objs) == 1 and _is_textured(objs[0]):
        visual = objs[0].mesh.visual
        texcoords = np.asarray(visual.uv, dtype=np.float32)[faces[0]].reshape(n, 2)
        image = np.asarray(visual.material.image.convert("RGBA"))
        return _Prepared(positions, normals, colors, texcoords, image)
    if any(_is_textured(obj) for obj in objs):
        raise AssertionError("a textured object must be prepared alone")
    return _Prepared(positions, normals, colors)


def _pyrender_mesh(parts: list[_Prepared], roughness: float, metallic: float, eye: np.ndarray) -> Any:
    """Merge prepared data sharing a material into one single-primitive pyrender Mesh, its
    triangles ordered nearest first as seen from ``eye`` (3,) world metres: the depth test
    then rejects hidden fragments before they are shaded, which on llvmpipe cuts the colour
    pass's cost by up to the scene's overdraw factor."""
    import pyrender

    textured = parts[0].image is not None
    if textured and len(parts) != 1:
        raise AssertionError("textured objects are drawn one per mesh")
    texture = pyrender.Texture(source=parts[0].image, source_channels="RGBA") if textured else None
    material = pyrender.MetallicRoughnessMaterial(
        baseColorFactor=np.ones(4), baseColorTexture=texture, metallicFactor=float(metallic),
        roughnessFactor=float(roughness), alphaMode="OPAQUE")
    one = len(parts) == 1
    positions = parts[0].positions if one else np.concatenate([p.positions for p in parts])
    normals = parts[0].normals if one else np.concatenate([p.normals for p in parts])
    colors = parts[0].colors if one else np.concatenate([p.colors for p in parts])
    texcoords = parts[0].texcoords
    centroids = positions.reshape(-1, 3, 3).mean(axis=1)  # (F, 3)
    order = np.argsort(np.einsum("fd,fd->f", centroids - eye, centroids - eye), kind="stable")
    corners = (3 * order[:, None] + np.arange(3)).reshape(-1)
    primitive = pyrender.Primitive(
        positions=positions[corners], normals=normals[corners], color_0=colors[corners],
        texcoord_0=None if texcoords is None else texcoords[corners], material=material,
        mode=pyrender.GLTF.TRIANGLES)
    return pyrender.Mesh(primitives=[primitive])


def _light_pose(direction: np.ndarray, position: np.ndarray) -> np.ndarray:
    """(4, 4) world pose at ``position`` whose -z axis points along ``direction``
    (pyrender's directional and spot lights shine down their -z axis)."""
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    n = np.linalg.norm(d)
    d = d / n if n > 1e-12 else np.array([0.0, 0.0, -1.0])
    z = -d
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = x, y, z
    pose[:3, 3] = np.asarray(position, dtype=np.float64).reshape(3)
    return pose


def _build_light(light: Light) -> Any:
    import pyrender

    color = np.asarray(light.color, dtype=np.float64)
    if light.kind == "directional":
        return pyrender.DirectionalLight(color=color, intensity=float(light.intensity))
    if light.kind == "point":
        return pyrender.PointLight(color=color, intensity=float(light.intensity))
    if light.kind == "spot":
        return pyrender.SpotLight(color=color, intensity=float(light.intensity),
                                  outerConeAngle=_SPOT_OUTER_CONE)
    raise ValueError(f"unknown light kind {light.kind!r}; valid: directional, point, spot")


# --------------------------------------------------------------------------------------
# The label pass (instance ids + planar depth), raw OpenGL
# --------------------------------------------------------------------------------------
class _LabelPass:
    """Single-sample RG32F framebuffer + one shader; call only with the context current."""

    def __init__(self, width: int, height: int):
        from OpenGL import GL

        self.width, self.height = width, height
        self.program = self._link(GL, _LABEL_VERT, _LABEL_FRAG)
        self.loc_p = GL.glGetUniformLocation(self.program, "P")
        self.color_rb, self.depth_rb = GL.glGenRenderbuffers(2)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, self.color_rb)
        GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_RG32F, width, height)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, self.depth_rb)
        GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH_COMPONENT32F, width, height)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, 0)
        self.fbo = GL.glGenFramebuffers(1)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER,
                                     self.color_rb)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER,
                                     self.depth_rb)
        status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            raise RenderBackendError(f"the OpenGL driver cannot make a float framebuffer (status {status})")
        self.vao = GL.glGenVertexArrays(1)
        self.vbo_pos, self.vbo_id, self.ebo = GL.glGenBuffers(3)
        self.out = np.empty((height, width, 2), dtype=np.float32)

    @staticmethod
    def _link(GL: Any, vert: str, frag: str) -> int:
        shaders = []
        for kind, src in ((GL.GL_VERTEX_SHADER, vert), (GL.GL_FRAGMENT_SHADER, frag)):
            s = GL.glCreateShader(kind)
            GL.glShaderSource(s, src)
            GL.glCompileShader(s)
            if not GL.glGetShaderiv(s, GL.GL_COMPILE_STATUS):
                raise RenderBackendError(f"label shader failed to compile: {GL.glGetShaderInfoLog(s)!r}")
            shaders.append(s)
        program = GL.glCreateProgram()
        for s in shaders:
            GL.glAttachShader(program, s)
        GL.glLinkProgram(program)
        for s in shaders:
            GL.glDetachShader(program, s)
            GL.glDeleteShader(s)
        if not GL.glGetProgramiv(program, GL.GL_LINK_STATUS):
            raise RenderBackendError(f"label shader failed to link: {GL.glGetProgramInfoLog(program)!r}")
        return program

    def draw(self, positions: np.ndarray, ids: np.ndarray, indices: np.ndarray,
             projection: np.ndarray) -> np.ndarray:
        """positions (N, 3) float32 OpenGL camera frame; ids (N,) float32; indices (M,) uint32;
        projection (4, 4). Returns the (H, W, 2) float32 [id, depth] image, top row first
        (a view of an internal buffer, valid until the next draw)."""
        from OpenGL import GL

        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        GL.glViewport(0, 0, self.width, self.height)
        GL.glDisable(GL.GL_MULTISAMPLE)
        GL.glDisable(GL.GL_BLEND)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glEnable(GL.GL_CULL_FACE)
        GL.glCullFace(GL.GL_BACK)
        GL.glPolygonMode(GL.GL_FRONT_AND_BACK, GL.GL_FILL)
        GL.glClearColor(0.0, 0.0, 0.0, 0.0)
        GL.glClearDepth(1.0)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
        if len(indices):
            GL.glUseProgram(self.program)
            GL.glUniformMatrix4fv(self.loc_p, 1, GL.GL_TRUE, np.ascontiguousarray(projection, np.float32))
            GL.glBindVertexArray(self.vao)
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self.vbo_pos)
            GL.glBufferData(GL.GL_ARRAY_BUFFER, positions.nbytes, positions, GL.GL_STREAM_DRAW)
            GL.glVertexAttribPointer(0, 3, GL.GL_FLOAT, GL.GL_FALSE, 12, ctypes.c_void_p(0))
            GL.glEnableVertexAttribArray(0)
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self.vbo_id)
            GL.glBufferData(GL.GL_ARRAY_BUFFER, ids.nbytes, ids, GL.GL_STREAM_DRAW)
            GL.glVertexAttribPointer(1, 1, GL.GL_FLOAT, GL.GL_FALSE, 4, ctypes.c_void_p(0))
            GL.glEnableVertexAttribArray(1)
            GL.glBindBuffer(GL.GL_ELEMENT_ARRAY_BUFFER, self.ebo)
            GL.glBufferData(GL.GL_ELEMENT_ARRAY_BUFFER, indices.nbytes, indices, GL.GL_STREAM_DRAW)
            GL.glDrawElements(GL.GL_TRIANGLES, len(indices), GL.GL_UNSIGNED_INT, ctypes.c_void_p(0))
            GL.glBindVertexArray(0)
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, 0)
            GL.glUseProgram(0)
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 4)
        GL.glReadPixels(0, 0, self.width, self.height, GL.GL_RG, GL.GL_FLOAT,
                        self.out.ctypes.data_as(ctypes.c_void_p))
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        return self.out[::-1]

    def delete(self) -> None:
        from OpenGL import GL

        GL.glDeleteBuffers(3, [self.vbo_pos, self.vbo_id, self.ebo])
        GL.glDeleteVertexArrays(1, [self.vao])
        GL.glDeleteFramebuffers(1, [self.fbo])
        GL.glDeleteRenderbuffers(2, [self.color_rb, self.depth_rb])
        GL.glDeleteProgram(self.program)


# --------------------------------------------------------------------------------------
# Renderer
# --------------------------------------------------------------------------------------
@functools.cache
def _pyrender_renderer_class() -> type:
    """pyrender's renderer, with two changes: meshes are drawn in the order set in
    ``draw_order`` (nearest groups first, so the depth test rejects hidden fragments before
    they are shaded; pyrender's own order is farthest first), and when ``single_sample`` is
    set its (always 4x) multisampled main buffers are made single-sample."""
    from OpenGL import GL
    from pyrender.renderer import Renderer as PyrenderRenderer

    class OrderedRenderer(PyrenderRenderer):
        draw_order: tuple = ()
        single_sample: bool = True

        def _sorted_mesh_nodes(self, scene: Any) -> list:
            nodes = scene.mesh_nodes
            if len(self.draw_order) == len(nodes) and all(n in nodes for n in self.draw_order):
                return list(self.draw_order)
            return super()._sorted_mesh_nodes(scene)

        def _configure_main_framebuffer(self) -> None:
            fresh = self._main_fb is None or self._main_fb_dims != (self.viewport_width, self.viewport_height)
            super()._configure_main_framebuffer()
            if fresh and self.single_sample:  # re-specify the storage pyrender just made
                w, h = self._main_fb_dims
                for rb, fmt in ((self._main_cb_ms, GL.GL_RGBA), (self._main_db_ms, GL.GL_DEPTH_COMPONENT24)):
                    GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb)
                    GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, 0, fmt, w, h)
                GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, 0)

    return OrderedRenderer


class Renderer:
    """One offscreen OpenGL context rendering :class:`~synthgaze.frame.Frame` s of one size.

    Use as a context manager (or call :meth:`close`). Not thread-safe. One per worker
    process is the intended use; several in one process work (each render makes its own
    context current).

    width, height: pixels; every rendered frame's intrinsics must have this size.
    platform: ``"egl"``, ``"osmesa"``, ``"auto"`` or None (see :func:`select_platform`).
    antialias: keep pyrender's 4x multisampling in the colour pass (EGL only: pyrender's
        OSMesa path has none). Off by default: on llvmpipe it about doubles the colour
        pass's cost, and without it EGL and OSMesa produce the same images.
    Attributes: ``platform`` (the platform in use), ``gl_renderer`` (the GL_RENDERER string).
    """

    def __init__(self, width: int, height: int, platform: str | None = None, antialias: bool = False):
        if int(width) != width or int(height) != height or width < 1 or height < 1:
            raise ValueError(f"renderer size must be positive integers, got {width} x {height}")
        self.width, self.height = int(width), int(height)
        self.antialias = bool(antialias)
        self._renderer = None
        self.platform = select_platform(platform)
        try:
            import pyrender
            from OpenGL.GL import GL_RENDERER, glGetString

            self._renderer = pyrender.OffscreenRenderer(self.width, self.height)
            # pyrender's renderer object exists but has drawn nothing yet: give it our draw order
            # and (unless antialiasing) single-sample buffers in place of its hard-coded 4x MSAA.
            self._gl = self._renderer._renderer
            self._gl.__class__ = _pyrender_renderer_class()
            self._gl.single_sample = not self.antialias
            raw = glGetString(GL_RENDERER)  # the new context is current right after creation
            self._labels = _LabelPass(self.width, self.height)
        except RenderBackendError:
            raise
        except Exception as e:  # any failure to create a context is a backend problem
            raise RenderBackendError(
                f"could not create a {self.platform} OpenGL context ({type(e).__name__}: {e}); {_FIX_HINT}"
            ) from e
        _live_renderers.add(self)
        self.gl_renderer = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
        self._flags = pyrender.RenderFlags.NONE
        self._scene = pyrender.Scene(bg_color=np.zeros(4), ambient_light=np.zeros(3))
        self._camera = pyrender.IntrinsicsCamera(fx=1.0, fy=1.0, cx=0.5, cy=0.5, znear=0.05, zfar=20.0)
        self._camera_node = self._scene.add(self._camera, pose=np.eye(4))
        self._light_nodes: list[Any] = []
        self._prepared: OrderedDict[bytes, _Prepared] = OrderedDict()  # LRU, object key -> data
        self._mesh_nodes: dict[bytes, Any] = {}  # merged-group key -> node in the scene
        logger.debug("Renderer %dx%d on %s (%s)", self.width, self.height, self.platform, self.gl_renderer)

    # -- life cycle -------------------------------------------------------------------
    def close(self) -> None:
        """Free the OpenGL context and every GPU resource (idempotent)."""
        renderer, self._renderer = self._renderer, None
        if renderer is None:
            return
        _live_renderers.discard(self)
        platform = renderer._platform
        platform.make_current()
        labels = getattr(self, "_labels", None)
        if labels is not None:
            labels.delete()
        if self.platform == "egl" and len(_live_renderers) > 0:
            # pyrender's delete() would eglTerminate the EGL display, which every context of
            # this process shares: the other live Renderers would die with this one.
            from OpenGL.EGL import EGL_NO_CONTEXT, EGL_NO_SURFACE, eglDestroyContext, eglMakeCurrent

            renderer._renderer.delete()
            eglMakeCurrent(platform._egl_display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT)
            eglDestroyContext(platform._egl_display, platform._egl_context)
            platform._egl_context = platform._egl_display = None
            renderer._renderer = renderer._platform = None
        else:
            renderer.delete()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- rendering --------------------------------------------------------------------
    def render(self, frame: Frame) -> RenderResult:
        """Render ``frame``: the colour pass, then the label pass (instance ids, planar depth)."""
        color, _ = self._color_pass(frame)
        label = self._label_pass(frame)  # (H, W, 2)
        instance = label[..., 0].astype(np.int32)
        depth = label[..., 1].copy()
        depth[instance == 0] = np.nan
        return RenderResult(rgb=np.ascontiguousarray(color), depth=depth, instance=instance)

    def render_bare(self, frame: Frame) -> None:
        """The colour + depth render work only (scene update and pyrender's colour pass; no
        label pass, no post-processing): the reference loop for the generator's speed."""
        self._color_pass(frame)

    def _live(self) -> Any:
        if self._renderer is None:
            raise RuntimeError("this Renderer is closed")
        return self._renderer

    def _color_pass(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        renderer = self._live()
        self._sync(frame)
        return renderer.render(self._scene, flags=self._flags)

    def _label_pass(self, frame: Frame) -> np.ndarray:
        renderer = self._live()
        objs = frame.objects
        pose = frame.camera.world_from_cam
        positions, ids, indices, offset = [], [], [], 0
        for obj in objs:
            v = np.asarray(obj.mesh.vertices, dtype=np.float64)
            positions.append(world_to_camera(v, pose) * _CV_TO_GL_AXES)
            ids.append(np.full(len(v), float(obj.instance_id), dtype=np.float32))
            indices.append(np.asarray(obj.mesh.faces, dtype=np.int64).reshape(-1) + offset)
            offset += len(v)
        if objs:
            pos = np.ascontiguousarray(np.concatenate(positions), dtype=np.float32)
            idv = np.ascontiguousarray(np.concatenate(ids))
            idx = np.ascontiguousarray(np.concatenate(indices), dtype=np.uint32)
        else:
            pos, idv, idx = (np.zeros((0, 3), np.float32), np.zeros(0, np.float32), np.zeros(0, np.uint32))
        projection = self._camera.get_projection_matrix(self.width, self.height)
        renderer._platform.make_current()  # pyrender exposes its context only through this attribute
        try:
            return self._labels.draw(pos, idv, idx, projection)
        finally:
            renderer._platform.make_uncurrent()

    def _sync(self, frame: Frame) -> None:
        """Bring the persistent scene up to ``frame``: camera, lights, ambient, meshes."""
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
        scene = self._scene
        c = self._camera
        c.fx, c.fy = float(k.fx), float(k.fy)
        c.cx, c.cy = float(k.cx) + 0.5, float(k.cy) + 0.5  # integer pixel coords = pixel centres
        c.znear, c.zfar = float(cam.znear), float(cam.zfar)
        scene.set_pose(self._camera_node, opencv_to_opengl_pose(cam.world_from_cam))
        scene.ambient_light = np.full(3, float(frame.ambient))

        for node in self._light_nodes:
            scene.remove_node(node)
        self._light_nodes = [scene.add(_build_light(light), pose=_light_pose(light.direction, light.position))
                             for light in frame.lights]

        # Group objects by draw class (people, other objects, room structure) and material; a
        # textured object is a group of its own. Groups are drawn in class order, people first and
        # the room's shell last, so that the big background surfaces are shaded only where seen.
        groups: dict[tuple, list[tuple[bytes, SceneObject]]] = {}
        for i, obj in enumerate(frame.objects):
            key = _object_key(obj)
            textured = _is_textured(obj)
            draw_class = _DRAW_CLASS.get(obj.category, 1)
            gkey = (draw_class, obj.category == "person" and not textured, float(obj.roughness),
                    float(obj.metallic), i if textured else -1)
            groups.setdefault(gkey, []).append((key, obj))
        wanted: dict[bytes, tuple[tuple, list[tuple[bytes, SceneObject]]]] = {}
        for gkey, members in groups.items():
            h = hashlib.blake2b(repr(gkey[:4]).encode(), digest_size=16)
            for key, _ in members:
                h.update(key)
            wanted[h.digest()] = (gkey, members)
        for key in [k_ for k_ in self._mesh_nodes if k_ not in wanted]:
            scene.remove_node(self._mesh_nodes.pop(key))
        built = 0
        eye = np.asarray(cam.world_from_cam, dtype=np.float64)[:3, 3].astype(np.float32)
        for mkey, (gkey, members) in wanted.items():
            if mkey in self._mesh_nodes:
                continue
            if gkey[1]:  # people change every frame: prepare them in one batch, uncached
                parts = [_prepare([obj for _, obj in members])]
            else:
                parts = [self._prepared_data(key, obj) for key, obj in members]
            self._mesh_nodes[mkey] = scene.add(_pyrender_mesh(parts, gkey[2], gkey[3], eye))
            built += 1
        self._gl.draw_order = tuple(self._mesh_nodes[m] for m in sorted(wanted, key=lambda m: wanted[m][0]))
        logger.debug("frame %d: %d objects in %d meshes, %d meshes built", frame.index, len(frame.objects),
                     len(wanted), built)

    def _prepared_data(self, key: bytes, obj: SceneObject) -> _Prepared:
        data = self._prepared.get(key)
        if data is None:
            data = _prepare([obj])
            self._prepared[key] = data
            while len(self._prepared) > _PREPARED_CACHE_SIZE:
                self._prepared.popitem(last=False)
        else:
            self._prepared.move_to_end(key)
        return data
