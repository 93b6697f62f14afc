"""Frame -> RGB, planar depth and instance ids, offscreen with OpenGL (the only package that uses it).

One :class:`Renderer` owns one offscreen OpenGL context (create it inside each worker
process: contexts belong to one thread). Each frame is drawn by this module's own small
shader programs in one pass over all triangles, into a single-sample framebuffer with
three colour targets, read back as:

- ``rgb``: the shaded colour (below), tone mapped, sRGB encoded, 8 bits per channel;
- ``instance``: at every pixel centre, the ``SceneObject.instance_id`` of the nearest
  surface (an integer target: never blended), 0 where nothing was hit;
- ``depth``: that surface's planar depth, interpolated from camera-frame vertex z
  computed in float64 on the CPU, so exact to float32 rounding rather than to the
  z-buffer's resolution; NaN where nothing was hit.

Colour, ids and depth therefore always describe the same surface at the same pixels.
With ``antialias=True`` the colour is drawn once more into a 4x multisampled buffer and
resolved (edges blend), while ids and depth stay those of the surface at the pixel centre.

Shading (linear RGB, no shadows). Albedo is the mesh's colour decoded from sRGB. A
surface receives ``frame.ambient`` times its albedo plus, from every light, Lambert
diffuse ``albedo / pi * E * cos`` and a normalised Blinn-Phong highlight whose exponent
follows ``SceneObject.roughness`` (the Blinn-Phong equivalent of the microfacet width
``roughness**2``), with Schlick's Fresnel term; ``metallic`` moves energy from diffuse
to an albedo-tinted highlight. E is ``Light.intensity`` times its colour, over the
squared distance for point and spot lights (spots with pyrender's 45-degree cone): the
numbers mean what they meant to pyrender, so scene specs keep their meaning. Light is
computed at the vertices (``shading="vertex"``, the default: Gouraud, with triangles
longer than :data:`TESSELLATE_EDGE_M` split first so that point-light falloff across
walls and floors survives) or at every pixel (``shading="fragment"``, about twice the
rasterisation time on llvmpipe, for sharp highlights and exact falloff near lights).
The radiance is then scaled by an automatic exposure, :func:`frame_exposure` (metered
on the people's faces, adapting partly), mapped by a filmic tone curve
(:func:`tone_map`: highlights roll off over about 3 stops rather than clip) and sRGB
encoded by the framebuffer.

Conventions (see :mod:`gfie.camera`): the camera is a pinhole with the frame's
intrinsics; the projection's principal point is shifted by +0.5 px so that integer pixel
coordinates are pixel centres (OpenCV); vertices are taken to the OpenCV camera frame
as :func:`gfie.camera.world_to_camera` does and to OpenGL's by negating y and z (the
axis change of :func:`gfie.camera.opencv_to_opengl_pose`). Depth is planar z in
metres, NaN where nothing was hit (or outside ``[Camera.znear, Camera.zfar]``).

Meshes are drawn as given, in world coordinates. Back faces are culled, so every mesh
must be wound counter-clockwise as seen from where it should be visible (closed meshes
outward, room walls facing into the room). Colours come from ``mesh.visual`` (face
colours, vertex colours, or a texture with UVs); alpha is ignored (every surface is
opaque). Normals are the mesh's vertex normals except across creases sharper than
:data:`CREASE_ANGLE_DEG`, where the face normal is used, so a box has flat faces and a
sphere is smooth. Splitting long triangles keeps surfaces watertight (shared edges are
cut at bit-identical points); it moves silhouettes by no more than the rasteriser's
sub-pixel precision (1/256 px on llvmpipe), which can flip a pixel whose centre lies
that close to an edge.

Determinism: a frame's images depend on the frame alone, not on what was rendered
before: caches only skip work, and the draw order (which surface wins where two tie in
depth) is fixed by the frame (people, then the other objects by draw class and distance).

Speed. Each object's indexed vertex data (normals, linear colours, material, split
triangles) is cached by content hash, with its camera-frame copy for the current camera,
and the buffer of a frame's non-person objects stays on the GPU while consecutive frames
share it (same layout, camera and ids); the people are prepared anew every frame.
Untextured geometry is one draw call per buffer. Rasterisation and shading dominate on
llvmpipe, so objects are drawn nearest first and the depth test rejects hidden fragments
before they are shaded. llvmpipe's thread count is read by Mesa from ``LP_NUM_THREADS``,
which this package never sets (the runner does).

Platform: :func:`select_platform` picks EGL or OSMesa before OpenGL is first imported
(``PYOPENGL_PLATFORM`` cannot change afterwards); the contexts are made with pyrender's
platform classes (pyrender's renderer itself is not used).

The package's modules, in the order a frame passes through them:

- :mod:`~synthgaze.render.platform`: platform probing and selection, context creation;
- :mod:`~synthgaze.render.vertices`: objects -> indexed vertex data (normals, linear
  colours, split triangles), camera-frame copies, the interleaved buffer;
- :mod:`~synthgaze.render.shading`: NumPy versions of the lighting, exposure and tone
  curve; the lights and projection as the shaders take them;
- :mod:`~synthgaze.render.shaders`: the GLSL programs;
- :mod:`~synthgaze.render.pipeline`: programs, framebuffers, buffers, the draw and read-back;
- :mod:`~synthgaze.render.renderer`: :class:`Renderer`, which ties them together.

Importing this package does not import pyrender or OpenGL (that happens when a Renderer
is made), nor trimesh (until :class:`Renderer` is first used);
:class:`~synthgaze.scenes.frame.RenderResult`, the result container, lives in
:mod:`synthgaze.scenes.frame` and is re-exported here.
"""

from typing import Any

from synthgaze.render.platform import PLATFORM_ENV, PLATFORMS, RenderBackendError, select_platform
from synthgaze.render.shaders import MAX_LIGHTS
from synthgaze.render.shading import (
    EXPOSURE_ADAPTATION,
    EXPOSURE_KEY,
    EXPOSURE_RANGE,
    EXPOSURE_REFERENCE,
    MAX_SHININESS,
    SHADING_MODES,
    frame_exposure,
    linear_to_srgb,
    projection_matrix,
    srgb_to_linear,
    tone_map,
)
from synthgaze.scenes.frame import RenderResult

# Loaded on first use (PEP 562), so that choosing a platform does not import trimesh (a second):
_LAZY = {"Renderer": "renderer", "MAX_INSTANCE_ID": "renderer", "CREASE_ANGLE_DEG": "vertices",
         "TESSELLATE_EDGE_M": "vertices"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"synthgaze.render.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'synthgaze.render' has no attribute {name!r}")


__all__ = [
    "CREASE_ANGLE_DEG",
    "EXPOSURE_ADAPTATION",
    "EXPOSURE_KEY",
    "EXPOSURE_RANGE",
    "EXPOSURE_REFERENCE",
    "MAX_INSTANCE_ID",
    "MAX_LIGHTS",
    "MAX_SHININESS",
    "PLATFORMS",
    "PLATFORM_ENV",
    "SHADING_MODES",
    "TESSELLATE_EDGE_M",
    "RenderBackendError",
    "RenderResult",
    "Renderer",
    "frame_exposure",
    "linear_to_srgb",
    "projection_matrix",
    "select_platform",
    "srgb_to_linear",
    "tone_map",
]
