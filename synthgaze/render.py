"""Frame -> RGB, planar depth and instance ids, offscreen with OpenGL (the only module that uses it).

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

Conventions (see :mod:`synthgaze.camera`): the camera is a pinhole with the frame's
intrinsics; the projection's principal point is shifted by +0.5 px so that integer pixel
coordinates are pixel centres (OpenCV); vertices are taken to the OpenCV camera frame
as :func:`synthgaze.camera.world_to_camera` does and to OpenGL's by negating y and z (the
axis change of :func:`synthgaze.camera.opencv_to_opengl_pose`). Depth is planar z in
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
which this module never sets (the runner does).

Platform: :func:`select_platform` picks EGL or OSMesa before OpenGL is first imported
(``PYOPENGL_PLATFORM`` cannot change afterwards); the contexts are made with pyrender's
platform classes (pyrender's renderer itself is not used).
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
from trimesh.visual import TextureVisuals

from synthgaze.frame import Frame, SceneObject

logger = logging.getLogger(__name__)

PLATFORMS = ("egl", "osmesa")
PLATFORM_ENV = "SYNTHGAZE_GL"  # "egl" | "osmesa" | "auto" (default)
CREASE_ANGLE_DEG = 30.0
MAX_INSTANCE_ID = (1 << 24) - 1  # largest integer a float32 holds exactly (with all below it)
MAX_LIGHTS = 16  # lights per frame the shader takes
SHADING_MODES = ("vertex", "fragment")
# shading="vertex": triangles with an edge longer than this are split (in world metres) so that
# light computed at vertices follows point-light falloff across big surfaces (walls, floors).
TESSELLATE_EDGE_M = 0.4
# Highest Blinn-Phong exponent per shading mode: vertex lighting cannot carry highlights much
# narrower than its vertex spacing, so it widens them.
MAX_SHININESS = {"vertex": 32.0, "fragment": 2048.0}
# Automatic exposure (see frame_exposure): the tone curve's input for a white surface under the
# reference metered light, the reference, how far exposure follows the metered light (0: fixed
# exposure, 1: every frame equally bright), and the limits of the exposure factor.
EXPOSURE_KEY = 1.0
EXPOSURE_REFERENCE = 1.0
EXPOSURE_ADAPTATION = 0.75
EXPOSURE_RANGE = (0.05, 20.0)
_PREPARED_CACHE_SIZE = 256  # non-person objects whose vertex data is kept between frames
_TEXTURE_CACHE_SIZE = 32  # textures kept on the GPU between frames
_MSAA_SAMPLES = 4
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)
_SPOT_OUTER_CONE = np.pi / 4.0  # spot lights: pyrender's default cone (outer 45 deg, inner 0)
_CV_TO_GL_AXES = np.array([1.0, -1.0, -1.0])
_DRAW_CLASS = {"person": 0, "object": 1, "furniture": 1, "structure": 2}  # drawn in this order
_LUMA = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 luminance of linear RGB
_STRIDE = 14  # floats per vertex: position 3, normal 3, albedo 3, material 2, uv 2, instance 1
_FIX_HINT = (
    "install the Debian/Ubuntu packages libegl1 libgl1-mesa-dri (EGL) or libosmesa6 (OSMesa), "
    f"or choose a platform with {PLATFORM_ENV}=egl|osmesa"
)
_PROBE_SCRIPT = "import pyrender; r = pyrender.OffscreenRenderer(8, 8); r.delete()"
_probe_results: dict[str, str | None] = {}  # platform -> None (works) or the failure's last line
_live_renderers: weakref.WeakSet = weakref.WeakSet()  # open Renderers of this process

# Shader sources. Vertex attributes (one interleaved float32 buffer, see _STRIDE): position
# and normal in the OpenGL camera frame (eye at the origin, looking down -z), linear albedo,
# material (roughness, metallic), texture coordinates, instance id. Programs are assembled
# from these pieces for the Renderer's shading mode, with TEXTURED defined for textured draws.
_GLSL_VERSION = "#version 330 core\n"
_GLSL_ATTRIBUTES = """
layout(location = 0) in vec3 position;  // OpenGL camera frame, metres
layout(location = 1) in vec3 normal;    // OpenGL camera frame, unit
layout(location = 2) in vec3 albedo;    // linear RGB
layout(location = 3) in vec2 material;  // roughness, metallic
layout(location = 4) in vec2 texcoord;
layout(location = 5) in float instance; // integer-valued
uniform mat4 P;
out float v_depth;
flat out int v_instance;
"""
_GLSL_SHADE = """
#define MAX_LIGHTS {max_lights}
uniform int n_lights;
uniform vec4 light_position[MAX_LIGHTS];  // w = 1: position; w = 0: unit direction towards the light
uniform vec3 light_radiance[MAX_LIGHTS];  // colour * intensity / pi
uniform vec3 light_axis[MAX_LIGHTS];      // unit direction a spot light shines along
uniform vec2 light_cone[MAX_LIGHTS];      // spot cone: scale, offset (other lights: 0, 1)
uniform vec3 ambient;
uniform float max_shininess;

// Light leaving surface point p (unit normal n, camera frame) towards the camera, split into
// `diffuse` (to multiply the albedo by; ambient included) and `specular` (to add), linear RGB.
void shade(vec3 p, vec3 n, vec3 base, vec2 material, out vec3 diffuse, out vec3 specular) {
    vec3 v = normalize(-p);
    float roughness = clamp(material.x, 0.04, 1.0);
    float metallic = clamp(material.y, 0.0, 1.0);
    float r2 = roughness * roughness;  // microfacet width
    // Blinn-Phong exponent of the same lobe width, normalised to conserve energy.
    float shininess = clamp(2.0 / (r2 * r2) - 2.0, 1.0, max_shininess);
    float norm = (shininess + 8.0) / 8.0;  // (s + 8) / (8 pi); the 1 / pi is in light_radiance
    vec3 f0 = mix(vec3(0.04), base, metallic);
    vec3 direct = vec3(0.0);
    specular = vec3(0.0);
    for (int i = 0; i < n_lights; ++i) {
        vec3 l = light_position[i].xyz;
        float attenuation = 1.0;
        if (light_position[i].w != 0.0) {
            vec3 d = l - p;
            float d2 = max(dot(d, d), 1e-4);
            l = d * inversesqrt(d2);
            float cone = clamp(dot(light_axis[i], -l) * light_cone[i].x + light_cone[i].y, 0.0, 1.0);
            attenuation = cone * cone / d2;
        }
        vec3 e = (attenuation * max(dot(n, l), 0.0)) * light_radiance[i];
        vec3 h = normalize(l + v);
        float c = 1.0 - max(dot(v, h), 0.0);
        float c2 = c * c;
        vec3 fresnel = f0 + (1.0 - f0) * (c2 * c2 * c);  // Schlick
        direct += e;
        specular += e * fresnel * (norm * pow(max(dot(n, h), 0.0), shininess));
    }
    diffuse = ambient + (1.0 - metallic) * direct;
}
""".replace("{max_lights}", str(MAX_LIGHTS))
_GLSL_OUTPUT = """
uniform float exposure;
layout(location = 0) out vec4 out_color;  // linear; the sRGB framebuffer encodes it
layout(location = 1) out int out_instance;
layout(location = 2) out float out_depth;
vec3 tone_map(vec3 x) {  // Narkowicz (2015), a fit of the ACES filmic curve
    return clamp((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0);
}
"""
# shading="vertex": light evaluated at the vertices (big triangles are tessellated to keep
# it close to per-pixel), interpolated; the fragment shader only tone maps.
_VS_VERTEX = _GLSL_ATTRIBUTES + _GLSL_SHADE + """
#ifdef TEXTURED
out vec3 v_diffuse;
out vec3 v_specular;
out vec3 v_albedo;
out vec2 v_uv;
#else
out vec3 v_color;
#endif
void main() {
    gl_Position = P * vec4(position, 1.0);
    v_depth = -position.z;  // planar depth
    v_instance = int(instance);
    vec3 diffuse, specular;
    shade(position, normalize(normal), albedo, material, diffuse, specular);
#ifdef TEXTURED
    v_diffuse = diffuse;
    v_specular = specular;
    v_albedo = albedo;
    v_uv = texcoord;
#else
    v_color = albedo * diffuse + specular;
#endif
}
"""
_FS_VERTEX = _GLSL_OUTPUT + """
in float v_depth;
flat in int v_instance;
#ifdef TEXTURED
in vec3 v_diffuse;
in vec3 v_specular;
in vec3 v_albedo;
in vec2 v_uv;
uniform sampler2D base_texture;  // sRGB texture: sampled as linear
#else
in vec3 v_color;
#endif
void main() {
#ifdef TEXTURED
    vec3 color = v_albedo * texture(base_texture, v_uv).rgb * v_diffuse + v_specular;
#else
    vec3 color = v_color;
#endif
    out_color = vec4(tone_map(exposure * color), 1.0);
    out_instance = v_instance;
    out_depth = v_depth;
}
"""
# shading="fragment": light evaluated at every pixel.
_VS_FRAGMENT = _GLSL_ATTRIBUTES + """
out vec3 v_position;
out vec3 v_normal;
out vec3 v_albedo;
out vec2 v_uv;
flat out vec2 v_material;
void main() {
    gl_Position = P * vec4(position, 1.0);
    v_depth = -position.z;  // planar depth
    v_instance = int(instance);
    v_position = position;
    v_normal = normal;
    v_albedo = albedo;
    v_uv = texcoord;
    v_material = material;
}
"""
_FS_FRAGMENT = _GLSL_SHADE + _GLSL_OUTPUT + """
in float v_depth;
flat in int v_instance;
in vec3 v_position;
in vec3 v_normal;
in vec3 v_albedo;
in vec2 v_uv;
flat in vec2 v_material;
#ifdef TEXTURED
uniform sampler2D base_texture;  // sRGB texture: sampled as linear
#endif
void main() {
    vec3 base = v_albedo;
#ifdef TEXTURED
    base *= texture(base_texture, v_uv).rgb;
#endif
    vec3 diffuse, specular;
    shade(v_position, normalize(v_normal), base, v_material, diffuse, specular);
    out_color = vec4(tone_map(exposure * (base * diffuse + specular)), 1.0);
    out_instance = v_instance;
    out_depth = v_depth;
}
"""
# Ids and depth only (the label pass of antialiased rendering).
_VS_LABEL = """
layout(location = 0) in vec3 position;
layout(location = 5) in float instance;
uniform mat4 P;
out float v_depth;
flat out int v_instance;
void main() {
    gl_Position = P * vec4(position, 1.0);
    v_depth = -position.z;
    v_instance = int(instance);
}
"""
_FS_LABEL = """
in float v_depth;
flat in int v_instance;
layout(location = 1) out int out_instance;
layout(location = 2) out float out_depth;
void main() {
    out_instance = v_instance;
    out_depth = v_depth;
}
"""
_SHADERS = {"vertex": (_VS_VERTEX, _FS_VERTEX), "fragment": (_VS_FRAGMENT, _FS_FRAGMENT),
            "label": (_VS_LABEL, _FS_LABEL)}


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

    rgb: (H, W, 3) uint8, sRGB colour.
    depth: (H, W) float32 metres, planar z (OpenCV camera frame) of the surface at each
        pixel centre, NaN where nothing was hit.
    instance: (H, W) int32, ``SceneObject.instance_id`` of that surface, 0 = nothing.
    """

    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray


# --------------------------------------------------------------------------------------
# Exposure and tone mapping (NumPy versions of what the shader does, for callers and tests)
# --------------------------------------------------------------------------------------
def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] (any shape) -> linear, float64 (IEC 61966-2-1)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c < 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear values in [0, 1] (any shape) -> sRGB-encoded, float64 (IEC 61966-2-1)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c < 0.0031308, 12.92 * c, 1.055 * np.maximum(c, 0.0) ** (1.0 / 2.4) - 0.055)


def tone_map(x: np.ndarray) -> np.ndarray:
    """The renderer's tone curve: exposed linear radiance (any shape, >= 0) -> display-linear
    values in [0, 1], float64. Narkowicz's (2015) fit of the ACES filmic curve: a slight
    toe in the shadows, mid-tones lifted a little, highlights rolling off slowly (0.05 ->
    0.044, 0.18 -> 0.27, 0.5 -> 0.62, 1 -> 0.80, 2 -> 0.92, 4 -> 0.98) to reach 1 at about 7.2."""
    x = np.asarray(x, dtype=np.float64)
    return np.clip((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0)


def _spot_cone() -> tuple[float, float]:
    """(scale, offset) of pyrender's spot-light falloff for an outer cone of
    :data:`_SPOT_OUTER_CONE` and an inner cone of 0: ``clamp(cos * scale + offset, 0, 1)**2``."""
    outer = np.cos(_SPOT_OUTER_CONE)
    scale = 1.0 / max(0.001, 1.0 - outer)
    return float(scale), float(-outer * scale)


def frame_exposure(frame: Frame) -> float:
    """The exposure factor the renderer applies to ``frame``'s linear radiance before the
    tone curve (a float, within :data:`EXPOSURE_RANGE`).

    Metered like a camera's face-priority automatic exposure: at each person's eye point
    (``Person.eye``; without people, the point 3 m ahead on the optical axis), on a surface
    facing the camera, the light arriving is ``ambient + sum_i Y_i / pi * a_i * (1 + n.l_i) / 2``
    (Y_i: luminance of the light's colour times its intensity; a_i: its falloff, 1 / d**2 for
    point and spot lights, times the cone for spots; the last factor weights a light by how
    much of a camera-facing head it lights: 1 from the camera's side, 0 from behind). With
    M the mean over the metered points, the exposure is
    ``EXPOSURE_KEY / (EXPOSURE_REFERENCE**(1 - A) * M**A)``, A = :data:`EXPOSURE_ADAPTATION`:
    a white surface lit like the faces maps to tone-curve input ``EXPOSURE_KEY`` (display
    value 0.8) at the reference light, and brighter or darker scenes keep a part
    (``(M / reference)**(1 - A)``) of their difference, as with a camera whose automatic
    exposure adapts only partly.
    """
    pose = np.asarray(frame.camera.world_from_cam, dtype=np.float64)
    cam = pose[:3, 3]
    points = [np.asarray(p.eye, dtype=np.float64) for p in frame.persons]
    if not points:
        points = [cam + 3.0 * pose[:3, 2]]
    scale, offset = _spot_cone()
    metered = []
    for p in points:
        to_cam = cam - p
        dist = np.linalg.norm(to_cam)
        n = to_cam / dist if dist > 1e-9 else -pose[:3, 2]
        e = float(frame.ambient)
        for light in frame.lights:
            y = float(_LUMA @ np.asarray(light.color, dtype=np.float64)) * float(light.intensity) / np.pi
            if light.kind == "directional":
                d = np.asarray(light.direction, dtype=np.float64)
                norm = np.linalg.norm(d)
                if norm < 1e-12:
                    continue
                to_light, falloff = -d / norm, 1.0
            else:
                d = np.asarray(light.position, dtype=np.float64) - p
                d2 = max(float(d @ d), 1e-4)
                to_light, falloff = d / np.sqrt(d2), 1.0 / d2
                if light.kind == "spot":
                    axis = np.asarray(light.direction, dtype=np.float64)
                    axis = axis / max(np.linalg.norm(axis), 1e-12)
                    falloff *= float(np.clip(-(axis @ to_light) * scale + offset, 0.0, 1.0)) ** 2
            e += y * falloff * 0.5 * (1.0 + float(n @ to_light))
        metered.append(e)
    m = float(np.mean(metered))
    lo, hi = EXPOSURE_RANGE
    if m <= 0:
        return hi
    a = EXPOSURE_ADAPTATION
    return float(np.clip(EXPOSURE_KEY / (EXPOSURE_REFERENCE ** (1.0 - a) * m ** a), lo, hi))


def _light_uniforms(frame: Frame) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The shader's light arrays for ``frame``, in the OpenGL camera frame: (count, position
    (L, 4), radiance (L, 3), axis (L, 3), cone (L, 2)), float32, L = :data:`MAX_LIGHTS`."""
    lights = frame.lights
    if len(lights) > MAX_LIGHTS:
        raise ValueError(f"frame {frame.index} has {len(lights)} lights; the renderer takes at most {MAX_LIGHTS}")
    pose = np.asarray(frame.camera.world_from_cam, dtype=np.float64)
    rot = pose[:3, :3] * _CV_TO_GL_AXES  # world -> OpenGL camera: v_gl = v_world @ rot
    position = np.zeros((MAX_LIGHTS, 4))
    radiance = np.zeros((MAX_LIGHTS, 3))
    axis = np.zeros((MAX_LIGHTS, 3))
    cone = np.tile([0.0, 1.0], (MAX_LIGHTS, 1))
    scale, offset = _spot_cone()
    for i, light in enumerate(lights):
        if light.kind not in ("directional", "point", "spot"):
            raise ValueError(f"unknown light kind {light.kind!r}; valid: directional, point, spot")
        d = np.asarray(light.direction, dtype=np.float64).reshape(3)
        norm = np.linalg.norm(d)
        d = d / norm if norm > 1e-12 else np.array([0.0, 0.0, -1.0])
        radiance[i] = np.asarray(light.color, dtype=np.float64).reshape(3) * float(light.intensity) / np.pi
        if light.kind == "directional":
            position[i, :3] = -d @ rot
        else:
            position[i, :3] = (np.asarray(light.position, dtype=np.float64).reshape(3) - pose[:3, 3]) @ rot
            position[i, 3] = 1.0
            if light.kind == "spot":
                axis[i] = d @ rot
                cone[i] = scale, offset
    f32 = np.float32
    return len(lights), position.astype(f32), radiance.astype(f32), axis.astype(f32), cone.astype(f32)


def projection_matrix(camera: Any) -> np.ndarray:
    """(4, 4) float64 OpenGL projection of a :class:`~synthgaze.frame.Camera` (pinhole with its
    intrinsics, clip planes znear/zfar), with the principal point moved by +0.5 px so that
    OpenGL's pixel centres (at half-integers) land on OpenCV's integer pixel coordinates."""
    k = camera.intrinsics
    w, h = float(k.width), float(k.height)
    n, f = float(camera.znear), float(camera.zfar)
    p = np.zeros((4, 4))
    p[0, 0] = 2.0 * k.fx / w
    p[1, 1] = 2.0 * k.fy / h
    p[0, 2] = 1.0 - 2.0 * (k.cx + 0.5) / w
    p[1, 2] = 2.0 * (k.cy + 0.5) / h - 1.0
    p[2, 2] = (f + n) / (n - f)
    p[2, 3] = 2.0 * f * n / (n - f)
    p[3, 2] = -1.0
    return p


# --------------------------------------------------------------------------------------
# Scene -> vertex data
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Prepared:
    """Indexed vertex data of one or more objects, world frame. A vertex belongs to one object.

    positions: (V, 3) float64 metres; normals: (V, 3) float32 unit; attrs: (V, 7) float32,
    linear albedo (3), roughness, metallic, texture u, v; indices: (3T,) uint32 counter-
    clockwise triangles; sizes: vertices per object, in the order prepared (vertices are
    grouped by object in that order, summing to V); image: (h, w, 4) uint8 RGBA texture or
    None (only for a single textured object); center: (3,) float64 mean vertex (draw order).
    """

    positions: np.ndarray
    normals: np.ndarray
    attrs: np.ndarray
    indices: np.ndarray
    sizes: tuple[int, ...]
    image: np.ndarray | None
    center: np.ndarray


def _object_key(obj: SceneObject) -> bytes:
    """Content hash of what is drawn for ``obj`` (geometry, colours, material)."""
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


def _corner_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-corner normals of a triangle mesh: ((F, 3, 3) float64 unit normals, (F, 3) bool
    True where the corner took the vertex normal).

    vertices: (V, 3); faces: (F, 3) counter-clockwise. A corner takes the area-weighted
    vertex normal unless that deviates from its face's normal by more than
    :data:`CREASE_ANGLE_DEG`, in which case it takes the face normal (so creases stay sharp).
    """
    tri = vertices[faces]  # (F, 3, 3)
    a, b = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    cross = np.empty_like(a)  # (F, 3), length = 2 * area
    cross[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    cross[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    cross[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    flat_idx = faces.reshape(-1)
    weights = np.repeat(cross, 3, axis=0)  # (3F, 3): each corner gets its face's
    vn = np.stack([np.bincount(flat_idx, weights=weights[:, k], minlength=len(vertices)) for k in range(3)],
                  axis=1)  # (V, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        fn = cross / np.sqrt(np.einsum("fd,fd->f", cross, cross))[:, None]
        vn = vn / np.sqrt(np.einsum("vd,vd->v", vn, vn))[:, None]
    fn = np.nan_to_num(fn)
    vn = np.nan_to_num(vn)[faces]  # (F, 3, 3)
    smooth = np.einsum("fcd,fd->fc", vn, fn) >= np.cos(np.deg2rad(CREASE_ANGLE_DEG))  # (F, 3)
    return np.where(smooth[..., None], vn, fn[:, None, :]), smooth


def _is_textured(obj: SceneObject) -> bool:
    """True when ``obj`` has a texture image and one UV pair per vertex."""
    visual = obj.mesh.visual
    if not isinstance(visual, TextureVisuals):  # (cheaper than ColorVisuals.kind, which hashes)
        return False
    uv = getattr(visual, "uv", None)
    return (uv is not None and len(uv) == len(obj.mesh.vertices)
            and getattr(visual.material, "image", None) is not None)


def _corner_colors(obj: SceneObject, faces: np.ndarray) -> np.ndarray:
    """(3F, 3) float32 sRGB colour in [0, 1] per triangle corner (white for textured objects)."""
    visual = obj.mesh.visual
    kind = visual.kind if visual is not None else None
    n = 3 * len(faces)
    if kind == "face":
        colors = np.repeat(np.asarray(visual.face_colors, dtype=np.float32) / 255.0, 3, axis=0)
    elif kind == "vertex":
        colors = (np.asarray(visual.vertex_colors, dtype=np.float32) / 255.0)[faces].reshape(n, -1)
    elif kind == "texture" and _is_textured(obj):
        colors = np.ones((n, 3), dtype=np.float32)
    elif kind == "texture" and getattr(visual.material, "main_color", None) is not None:
        main = np.asarray(visual.material.main_color, dtype=np.float32).reshape(-1)[:4] / 255.0
        colors = np.broadcast_to(main, (n, len(main)))
    else:
        colors = np.broadcast_to(_DEFAULT_RGBA, (n, 4))
    if colors.shape[1] < 3:  # grey (+ alpha)
        colors = np.repeat(colors[:, :1], 3, axis=1)
    return np.ascontiguousarray(colors[:, :3], dtype=np.float32)




@functools.cache
def _subdivision(k: int) -> tuple[np.ndarray, np.ndarray]:
    """The regular subdivision of a triangle into k * k: (M, 3) int64 barycentric weights
    (w0, w1, w2), summing to k, of its points, and (k * k, 3) int64 triangles (indices into
    the points) with the orientation of corners 0, 1, 2."""
    weights, index = [], {}
    for a in range(k + 1):  # a = w1, b = w2
        for b in range(k + 1 - a):
            index[a, b] = len(weights)
            weights.append((k - a - b, a, b))
    tris = []
    for a in range(k):
        for b in range(k - a):
            tris.append((index[a, b], index[a + 1, b], index[a, b + 1]))
            if a + b < k - 1:
                tris.append((index[a + 1, b], index[a + 1, b + 1], index[a, b + 1]))
    return np.array(weights, dtype=np.int64), np.array(tris, dtype=np.int64)


def _lex_less(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(S,) bool: row a[s] < row b[s] lexicographically; a, b: (S, 3)."""
    return ((a[:, 0] < b[:, 0]) | ((a[:, 0] == b[:, 0]) & ((a[:, 1] < b[:, 1])
            | ((a[:, 1] == b[:, 1]) & (a[:, 2] < b[:, 2])))))


def _tessellate(pos: np.ndarray, nrm: np.ndarray, att: np.ndarray, segments: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Split triangles into smaller ones, without cracks between neighbours.

    pos: (S, 3, 3) float64 corners; nrm: (S, 3, 3) unit corner normals; att: (S, 3, A)
    corner attributes; segments: (S, 3) int, how many equal parts each edge (corners 0-1,
    1-2, 2-0) is cut into, a function of the edge alone (its length) so that neighbours
    agree. The cuts are computed from the edge's two end points in a fixed order (from the
    lexicographically smaller one), so two triangles sharing an edge cut it at bit-identical
    points and the surface stays watertight. A triangle's interior is the regular
    subdivision of its largest segment count k, with the points on its other edges snapped
    to those edges' cuts (some sub-triangles become degenerate: they draw nothing).
    Returns per-triangle points: positions (S, M, 3) float64, normals (S, M, 3) float64
    (interpolated, renormalised), attributes (S, M, A) float64, and the sub-triangles
    (S, T, 3) int64 indexing each triangle's own M points; all triangles need the same k.
    """
    k = int(segments.max())
    if np.any(segments.max(axis=1) != k):
        raise AssertionError("_tessellate needs triangles of one subdivision level")
    weights, tris = _subdivision(k)
    s_count = len(pos)
    bary = np.broadcast_to(weights / k, (s_count, *weights.shape)).copy()  # (S, M, 3)
    points = np.einsum("mc,scd->smd", weights.astype(np.float64), pos) / k  # (S, M, 3)
    for e, (c0, c1) in enumerate(((0, 1), (1, 2), (2, 0))):
        on = np.nonzero(weights[:, 3 - c0 - c1] == 0)[0]  # grid points on this edge, corners too
        n = segments[:, e][:, None]  # (S, 1)
        steps = (2 * weights[on, c1][None, :] * n + k) // (2 * k)  # (S, m) cuts from c0, rounded
        p0, p1 = pos[:, c0][:, None], pos[:, c1][:, None]  # (S, 1, 3)
        swap = _lex_less(pos[:, c1], pos[:, c0])[:, None, None]
        lo, hi = np.where(swap, p1, p0), np.where(swap, p0, p1)
        s = np.where(swap[..., 0], n - steps, steps)  # (S, m) steps from lo
        cut = ((n - s)[..., None] * lo + s[..., None] * hi) / n[..., None]
        points[:, on] = np.where((s == 0)[..., None], lo, np.where((s == n)[..., None], hi, cut))
        t = steps / n
        bary[:, on] = 0.0
        bary[:, on, c0] = 1.0 - t
        bary[:, on, c1] = t
    normals = np.einsum("smw,swd->smd", bary, nrm.astype(np.float64))
    normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
    attrs = np.einsum("smw,swa->sma", bary, att.astype(np.float64))
    return points, normals, attrs, np.broadcast_to(tris, (s_count, *tris.shape))


def _split_long_edges(pos: np.ndarray, nrm: np.ndarray, att: np.ndarray, owner: np.ndarray,
                      idx: np.ndarray, max_edge: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Tessellate (:func:`_tessellate`) the triangles of an indexed mesh that have an edge
    longer than ``max_edge`` metres, every edge into ``ceil(length / max_edge)`` parts.
    pos (V, 3) float64, nrm (V, 3), att (V, A), owner (V,) object index of each vertex,
    idx (F, 3) int64 -> the same for the new mesh (the split triangles' old vertices left
    unreferenced)."""
    tri = pos[idx]  # (F, 3, 3)
    edges = tri[:, [1, 2, 0]] - tri  # (F, 3 edges: corners 0-1, 1-2, 2-0, 3)
    squared = np.einsum("fed,fed->fe", edges, edges)
    if not np.any(squared > max_edge * max_edge):
        return pos, nrm, att, owner, idx
    segments = np.clip(np.ceil(np.sqrt(squared) / max_edge), 1, 64).astype(np.int64)
    levels = segments.max(axis=1)
    parts_pos, parts_nrm, parts_att, parts_own, parts_idx = [pos], [nrm], [att], [owner], [idx[levels == 1]]
    count = len(pos)
    for k in np.unique(levels[levels > 1]):
        sel = np.nonzero(levels == k)[0]
        p, n, a, t = _tessellate(tri[sel], nrm[idx[sel]], att[idx[sel]], segments[sel])
        m = p.shape[1]
        parts_pos.append(p.reshape(-1, 3))
        parts_nrm.append(n.reshape(-1, 3).astype(nrm.dtype))
        parts_att.append(a.reshape(-1, a.shape[-1]).astype(att.dtype))
        parts_own.append(np.repeat(owner[idx[sel, 0]], m))
        parts_idx.append((t + count + m * np.arange(len(sel))[:, None, None]).reshape(-1, 3))
        count += len(sel) * m
    return (np.concatenate(parts_pos), np.concatenate(parts_nrm), np.concatenate(parts_att),
            np.concatenate(parts_own), np.concatenate(parts_idx))


def _prepare(objs: list[SceneObject], max_edge: float | None = None) -> _Prepared:
    """Indexed vertex data of several untextured objects merged, or of one (possibly textured)
    object. Triangle corners become one vertex where they share the mesh vertex, the colour
    and the normal (a corner on a crease keeps its face's normal); triangles with an edge
    longer than ``max_edge`` metres are split (:func:`_split_long_edges`; None: never).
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
    all_faces = np.concatenate([f + s0 for f, s0 in zip(faces, starts)]).astype(np.int64)
    nf, nv = len(all_faces), len(vertices)
    normals, smooth = _corner_normals(vertices, all_faces)  # (F, 3, 3), (F, 3)
    colors = np.concatenate([_corner_colors(obj, f) for obj, f in zip(objs, faces)])  # (3F, 3) sRGB
    # One vertex per distinct (mesh vertex, 8-bit colour, face if its normal is the face's).
    rgb = np.rint(colors * 255.0).astype(np.int64) @ np.array([1 << 16, 1 << 8, 1])
    flat = np.where(smooth.reshape(-1), 0, np.repeat(np.arange(1, nf + 1), 3))
    key = (flat * (1 << 24) + rgb) * nv + all_faces.reshape(-1)
    if (nf + 1) * (1 << 24) * nv < (1 << 62):
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    else:  # too many for one int64 key
        columns = np.stack([flat, rgb, all_faces.reshape(-1)], axis=1)
        _, first, inverse = np.unique(columns, axis=0, return_index=True, return_inverse=True)
    idx = inverse.reshape(nf, 3).astype(np.int64)
    corner_vertex = all_faces.reshape(-1)[first]
    pos = vertices[corner_vertex]
    nrm = normals.reshape(-1, 3)[first].astype(np.float32)
    att = np.zeros((len(first), 7), dtype=np.float32)
    att[:, :3] = srgb_to_linear(colors[first])
    owner = np.searchsorted(starts, corner_vertex, side="right") - 1  # object of each vertex
    att[:, 3] = np.array([float(o.roughness) for o in objs])[owner]
    att[:, 4] = np.array([float(o.metallic) for o in objs])[owner]
    image = None
    if len(objs) == 1 and _is_textured(objs[0]):
        visual = objs[0].mesh.visual
        att[:, 5:7] = np.asarray(visual.uv, dtype=np.float32)[corner_vertex]
        image = np.ascontiguousarray(np.asarray(visual.material.image.convert("RGBA")))
    elif any(_is_textured(obj) for obj in objs):
        raise AssertionError("a textured object must be prepared alone")
    if max_edge is not None:
        pos, nrm, att, owner, idx = _split_long_edges(pos, nrm, att, owner, idx, max_edge)
    # Keep the referenced vertices only, grouped by object (stable, so deterministic).
    used = np.zeros(len(pos), dtype=bool)
    used[idx.reshape(-1)] = True
    keep = np.nonzero(used)[0]
    keep = keep[np.argsort(owner[keep], kind="stable")]
    remap = np.empty(len(pos), dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    sizes = np.bincount(owner[keep], minlength=len(objs))
    pos = pos[keep]
    return _Prepared(pos, nrm[keep], att[keep], remap[idx].reshape(-1).astype(np.uint32),
                     tuple(int(s) for s in sizes), image, pos.mean(axis=0))


def _to_gl_camera(points: np.ndarray, world_from_cam: np.ndarray) -> np.ndarray:
    """(N, 3) float64 world points -> (N, 3) float32 OpenGL camera frame (OpenCV camera frame
    with y and z negated). Computed element by element (no matrix product, whose blocking
    can round rows differently), so equal points always give equal results."""
    t, rot = world_from_cam[:3, 3], world_from_cam[:3, :3]
    d = points - t
    out = np.empty((len(points), 3), dtype=np.float32)
    for k, sign in enumerate(_CV_TO_GL_AXES):
        out[:, k] = sign * (d[:, 0] * rot[0, k] + d[:, 1] * rot[1, k] + d[:, 2] * rot[2, k])
    return out


def _camera_block(data: _Prepared, world_from_cam: np.ndarray) -> np.ndarray:
    """(V, 13) float32 vertex attributes of ``data`` for the camera at ``world_from_cam``:
    OpenGL camera-frame position (3) and normal (3), then ``data.attrs`` (7)."""
    rot = (world_from_cam[:3, :3] * _CV_TO_GL_AXES).astype(np.float32)  # n_gl = n_world @ rot
    out = np.empty((len(data.positions), 13), dtype=np.float32)
    out[:, 0:3] = _to_gl_camera(data.positions, world_from_cam)
    out[:, 3:6] = data.normals @ rot
    out[:, 6:13] = data.attrs
    return out


@dataclass(frozen=True)
class _Batch:
    """One vertex buffer's content: data (N, :data:`_STRIDE`) float32 interleaved vertices
    (see :data:`_SHADERS`); indices (3T,) uint32; draws: (first index, index count, texture
    key or None), in drawing order; images: texture key -> (h, w, 4) uint8 RGBA."""

    data: np.ndarray
    indices: np.ndarray
    draws: tuple[tuple[int, int, bytes | None], ...]
    images: dict[bytes, np.ndarray | None]


def _batch(blocks: list[tuple[_Prepared, np.ndarray, list[int], bytes | None]]) -> _Batch:
    """Concatenate blocks (prepared data, its :func:`_camera_block`, the instance id of each
    of its objects, texture key or None) into one buffer; untextured neighbours share a draw."""
    n = sum(len(b) for _, b, _, _ in blocks)
    data = np.empty((n, _STRIDE), dtype=np.float32)
    indices, draws, images = [], [], {}
    first_vertex = first_index = 0
    for prep, block, ids, tex in blocks:
        nv, ni = len(block), len(prep.indices)
        data[first_vertex:first_vertex + nv, :13] = block
        data[first_vertex:first_vertex + nv, 13] = np.repeat(np.asarray(ids, dtype=np.float32), prep.sizes)
        indices.append(prep.indices + np.uint32(first_vertex))
        if tex is None and draws and draws[-1][2] is None:
            draws[-1] = (draws[-1][0], draws[-1][1] + ni, None)
        else:
            draws.append((first_index, ni, tex))
        if tex is not None:
            images[tex] = prep.image
        first_vertex += nv
        first_index += ni
    idx = np.concatenate(indices) if indices else np.zeros(0, dtype=np.uint32)
    return _Batch(data, idx, tuple(draws), images)


# --------------------------------------------------------------------------------------
# OpenGL resources (call only with the context current)
# --------------------------------------------------------------------------------------
def _link(GL: Any, vert: str, frag: str, textured: bool) -> int:
    """Compile and link a program from shader bodies (without their version line)."""
    head = _GLSL_VERSION + ("#define TEXTURED\n" if textured else "")
    vert, frag = head + vert, head + frag
    shaders = []
    for kind, src in ((GL.GL_VERTEX_SHADER, vert), (GL.GL_FRAGMENT_SHADER, frag)):
        s = GL.glCreateShader(kind)
        GL.glShaderSource(s, src)
        GL.glCompileShader(s)
        if not GL.glGetShaderiv(s, GL.GL_COMPILE_STATUS):
            raise RenderBackendError(f"shader failed to compile: {GL.glGetShaderInfoLog(s)!r}")
        shaders.append(s)
    program = GL.glCreateProgram()
    for s in shaders:
        GL.glAttachShader(program, s)
    GL.glLinkProgram(program)
    for s in shaders:
        GL.glDetachShader(program, s)
        GL.glDeleteShader(s)
    if not GL.glGetProgramiv(program, GL.GL_LINK_STATUS):
        raise RenderBackendError(f"shader failed to link: {GL.glGetProgramInfoLog(program)!r}")
    return program


def _framebuffer(GL: Any, width: int, height: int, samples: int,
                 colors: tuple[Any, ...]) -> tuple[int, list[int]]:
    """A framebuffer with one renderbuffer per colour format (attachments 0, 1, ...) and a
    float depth buffer; returns (framebuffer, renderbuffers)."""
    fbo = GL.glGenFramebuffers(1)
    rbs = [int(x) for x in np.atleast_1d(GL.glGenRenderbuffers(len(colors) + 1))]
    GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, fbo)
    for i, (rb, fmt) in enumerate(zip(rbs, (*colors, GL.GL_DEPTH_COMPONENT32F))):
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb)
        GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, samples, fmt, width, height)
        attachment = GL.GL_DEPTH_ATTACHMENT if i == len(colors) else GL.GL_COLOR_ATTACHMENT0 + i
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, attachment, GL.GL_RENDERBUFFER, rb)
    GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, 0)
    status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
    GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
    if status != GL.GL_FRAMEBUFFER_COMPLETE:
        raise RenderBackendError(f"the OpenGL driver cannot make a {samples}-sample framebuffer of "
                                 f"formats {colors} (status {status})")
    return fbo, rbs


class _Pipeline:
    """The GL side of a Renderer: programs, framebuffers, two vertex buffers (0: people,
    re-filled every frame; 1: the rest, kept while its content is unchanged) and textures."""

    _UNIFORMS = ("P", "n_lights", "light_position", "light_radiance", "light_axis", "light_cone",
                 "ambient", "max_shininess", "exposure", "base_texture")

    def __init__(self, width: int, height: int, antialias: bool, shading: str):
        from OpenGL import GL

        self.width, self.height, self.antialias, self.shading = width, height, antialias, shading
        vert, frag = _SHADERS[shading]
        self.programs = {textured: _link(GL, vert, frag, textured) for textured in (False, True)}
        self.locations = {prog: {name: GL.glGetUniformLocation(prog, name) for name in self._UNIFORMS}
                          for prog in self.programs.values()}
        # Colour is stored sRGB-encoded: the shaders write linear values, the framebuffer encodes.
        self.fbo, self.rbs = _framebuffer(GL, width, height, 0, (GL.GL_SRGB8_ALPHA8, GL.GL_R32I, GL.GL_R32F))
        self.label_program = self.ms_fbo = None
        self.ms_rbs: list[int] = []
        if antialias:
            self.label_program = _link(GL, *_SHADERS["label"], False)
            self.label_loc_p = GL.glGetUniformLocation(self.label_program, "P")
            self.ms_fbo, self.ms_rbs = _framebuffer(GL, width, height, _MSAA_SAMPLES, (GL.GL_SRGB8_ALPHA8,))
        self.vaos = [int(x) for x in GL.glGenVertexArrays(2)]
        self.vbos = [int(x) for x in GL.glGenBuffers(2)]
        self.ebos = [int(x) for x in GL.glGenBuffers(2)]
        stride = 4 * _STRIDE
        for vao, vbo, ebo in zip(self.vaos, self.vbos, self.ebos):
            GL.glBindVertexArray(vao)
            GL.glBindBuffer(GL.GL_ELEMENT_ARRAY_BUFFER, ebo)  # recorded in the vertex array
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, vbo)
            for loc, (offset, size) in enumerate(((0, 3), (3, 3), (6, 3), (9, 2), (11, 2), (13, 1))):
                GL.glVertexAttribPointer(loc, size, GL.GL_FLOAT, GL.GL_FALSE, stride, ctypes.c_void_p(4 * offset))
                GL.glEnableVertexAttribArray(loc)
        GL.glBindVertexArray(0)
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, 0)
        self.batches: list[_Batch | None] = [None, None]
        self.textures: OrderedDict[bytes, int] = OrderedDict()  # LRU, texture key -> GL texture

    def upload(self, slot: int, batch: _Batch) -> None:
        from OpenGL import GL

        GL.glBindVertexArray(0)
        for target, buf, arr in ((GL.GL_ARRAY_BUFFER, self.vbos[slot], batch.data),
                                 (GL.GL_ELEMENT_ARRAY_BUFFER, self.ebos[slot], batch.indices)):
            GL.glBindBuffer(target, buf)
            GL.glBufferData(target, arr.nbytes, arr.ctypes.data_as(ctypes.c_void_p) if len(arr) else None,
                            GL.GL_STREAM_DRAW)
            GL.glBindBuffer(target, 0)
        self.batches[slot] = batch
        for key, image in batch.images.items():
            self._texture(key, image)
        pinned = {key for b in self.batches if b is not None for key in b.images}
        for key in [k for k in self.textures if k not in pinned][:max(0, len(self.textures) - _TEXTURE_CACHE_SIZE)]:
            GL.glDeleteTextures(1, [self.textures.pop(key)])

    def _texture(self, key: bytes, image: np.ndarray | None) -> int:
        from OpenGL import GL

        tex = self.textures.get(key)
        if tex is not None:
            self.textures.move_to_end(key)
            return tex
        if image is None:
            raise AssertionError("texture missing from the cache and from its batch")
        tex = int(GL.glGenTextures(1))
        GL.glBindTexture(GL.GL_TEXTURE_2D, tex)
        GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 1)
        # Image row 0 is the top (v = 1) and OpenGL's texture row 0 is v = 0: upload flipped. The
        # image is sRGB: stored as such, the sampler returns linear values.
        GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, GL.GL_SRGB8_ALPHA8, image.shape[1], image.shape[0], 0,
                        GL.GL_RGBA, GL.GL_UNSIGNED_BYTE, np.ascontiguousarray(image[::-1]))
        GL.glGenerateMipmap(GL.GL_TEXTURE_2D)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_LINEAR_MIPMAP_LINEAR)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAG_FILTER, GL.GL_LINEAR)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_S, GL.GL_REPEAT)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_T, GL.GL_REPEAT)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        self.textures[key] = tex
        return tex

    def _set_uniforms(self, program: int, projection: np.ndarray, lights: tuple, ambient: float,
                      exposure: float) -> None:
        from OpenGL import GL

        loc = self.locations[program]
        count, position, radiance, axis, cone = lights
        GL.glUniformMatrix4fv(loc["P"], 1, GL.GL_TRUE, projection)
        GL.glUniform1i(loc["n_lights"], count)
        GL.glUniform4fv(loc["light_position"], MAX_LIGHTS, position)
        GL.glUniform3fv(loc["light_radiance"], MAX_LIGHTS, radiance)
        GL.glUniform3fv(loc["light_axis"], MAX_LIGHTS, axis)
        GL.glUniform2fv(loc["light_cone"], MAX_LIGHTS, cone)
        GL.glUniform3f(loc["ambient"], ambient, ambient, ambient)
        GL.glUniform1f(loc["max_shininess"], MAX_SHININESS[self.shading])
        GL.glUniform1f(loc["exposure"], exposure)
        GL.glUniform1i(loc["base_texture"], 0)

    def _draw_shaded(self, projection: np.ndarray, lights: tuple, ambient: float, exposure: float) -> None:
        """Draw every batch with the colour programs (each program's uniforms set once)."""
        from OpenGL import GL

        ready: set[int] = set()
        for vao, batch in zip(self.vaos, self.batches):
            if batch is None or not batch.draws:
                continue
            GL.glBindVertexArray(vao)
            for first, count, tex in batch.draws:
                program = self.programs[tex is not None]
                GL.glUseProgram(program)
                if program not in ready:
                    self._set_uniforms(program, projection, lights, ambient, exposure)
                    ready.add(program)
                if tex is not None:
                    GL.glActiveTexture(GL.GL_TEXTURE0)
                    GL.glBindTexture(GL.GL_TEXTURE_2D, self._texture(tex, None))
                GL.glDrawElements(GL.GL_TRIANGLES, count, GL.GL_UNSIGNED_INT, ctypes.c_void_p(4 * first))
        GL.glBindVertexArray(0)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        GL.glUseProgram(0)

    def _draw_labels(self, projection: np.ndarray) -> None:
        from OpenGL import GL

        GL.glUseProgram(self.label_program)
        GL.glUniformMatrix4fv(self.label_loc_p, 1, GL.GL_TRUE, projection)
        for vao, batch in zip(self.vaos, self.batches):
            if batch is None or not batch.draws:
                continue
            GL.glBindVertexArray(vao)
            for first, count, _ in batch.draws:
                GL.glDrawElements(GL.GL_TRIANGLES, count, GL.GL_UNSIGNED_INT, ctypes.c_void_p(4 * first))
        GL.glBindVertexArray(0)
        GL.glUseProgram(0)

    def draw(self, projection: np.ndarray, lights: tuple, ambient: float, exposure: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Draw both vertex buffers and read the images back: colour (H, W, 3) uint8 sRGB,
        instance ids (H, W) int32 (0: nothing) and planar depth (H, W) float32 metres (NaN:
        nothing), bottom row first (OpenGL's order). lights: :func:`_light_uniforms`;
        projection: (4, 4)."""
        from OpenGL import GL

        projection = np.ascontiguousarray(projection, dtype=np.float32)
        GL.glViewport(0, 0, self.width, self.height)
        GL.glDisable(GL.GL_BLEND)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glEnable(GL.GL_CULL_FACE)
        GL.glCullFace(GL.GL_BACK)
        GL.glFrontFace(GL.GL_CCW)
        GL.glPolygonMode(GL.GL_FRONT_AND_BACK, GL.GL_FILL)
        GL.glEnable(GL.GL_FRAMEBUFFER_SRGB)
        zero = np.zeros(4, dtype=np.float32)
        one = np.ones(1, dtype=np.float32)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        attachments = [GL.GL_COLOR_ATTACHMENT0, GL.GL_COLOR_ATTACHMENT1, GL.GL_COLOR_ATTACHMENT2]
        GL.glDrawBuffers(3, attachments)
        GL.glClearBufferfv(GL.GL_COLOR, 0, zero)
        GL.glClearBufferiv(GL.GL_COLOR, 1, np.zeros(4, dtype=np.int32))
        GL.glClearBufferfv(GL.GL_COLOR, 2, np.full(4, np.nan, dtype=np.float32))
        GL.glClearBufferfv(GL.GL_DEPTH, 0, one)
        if not self.antialias:  # one pass: colour, ids and depth together
            GL.glDisable(GL.GL_MULTISAMPLE)
            self._draw_shaded(projection, lights, ambient, exposure)
        else:  # ids and depth at pixel centres, then the colour multisampled and resolved
            GL.glDisable(GL.GL_MULTISAMPLE)
            GL.glDrawBuffers(3, [GL.GL_NONE, *attachments[1:]])
            self._draw_labels(projection)
            GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.ms_fbo)
            GL.glEnable(GL.GL_MULTISAMPLE)
            GL.glDrawBuffers(3, [GL.GL_COLOR_ATTACHMENT0, GL.GL_NONE, GL.GL_NONE])
            GL.glClearBufferfv(GL.GL_COLOR, 0, zero)
            GL.glClearBufferfv(GL.GL_DEPTH, 0, one)
            self._draw_shaded(projection, lights, ambient, exposure)
            GL.glDisable(GL.GL_MULTISAMPLE)
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self.ms_fbo)
            GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, self.fbo)
            GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
            GL.glDrawBuffers(1, [GL.GL_COLOR_ATTACHMENT0])
            GL.glBlitFramebuffer(0, 0, self.width, self.height, 0, 0, self.width, self.height,
                                 GL.GL_COLOR_BUFFER_BIT, GL.GL_NEAREST)
            GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        GL.glDisable(GL.GL_FRAMEBUFFER_SRGB)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        h, w = self.height, self.width
        color = np.empty((h, w, 3), dtype=np.uint8)
        instance = np.empty((h, w), dtype=np.int32)
        depth = np.empty((h, w), dtype=np.float32)
        for i, (arr, fmt, kind) in enumerate(((color, GL.GL_RGB, GL.GL_UNSIGNED_BYTE),
                                             (instance, GL.GL_RED_INTEGER, GL.GL_INT),
                                             (depth, GL.GL_RED, GL.GL_FLOAT))):
            GL.glReadBuffer(attachments[i])
            GL.glReadPixels(0, 0, w, h, fmt, kind, arr.ctypes.data_as(ctypes.c_void_p))
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        return color, instance, depth

    def delete(self) -> None:
        from OpenGL import GL

        if self.textures:
            GL.glDeleteTextures(len(self.textures), list(self.textures.values()))
        GL.glDeleteBuffers(4, self.vbos + self.ebos)
        GL.glDeleteVertexArrays(2, self.vaos)
        GL.glDeleteFramebuffers(1, [self.fbo])
        GL.glDeleteRenderbuffers(len(self.rbs), self.rbs)
        for program in self.programs.values():
            GL.glDeleteProgram(program)
        if self.antialias:
            GL.glDeleteFramebuffers(1, [self.ms_fbo])
            GL.glDeleteRenderbuffers(len(self.ms_rbs), self.ms_rbs)
            GL.glDeleteProgram(self.label_program)


# --------------------------------------------------------------------------------------
# Renderer
# --------------------------------------------------------------------------------------
def _make_platform(width: int, height: int, name: str) -> Any:
    """A pyrender offscreen platform (EGL or OSMesa) with its context created and current."""
    if name == "egl":
        from pyrender.platforms import egl

        device = egl.get_device_by_index(int(os.environ.get("EGL_DEVICE_ID", "0")))
        platform = egl.EGLPlatform(width, height, device=device)
    else:
        from pyrender.platforms.osmesa import OSMesaPlatform

        platform = OSMesaPlatform(width, height)
    platform.init_context()
    platform.make_current()
    return platform


class Renderer:
    """One offscreen OpenGL context rendering :class:`~synthgaze.frame.Frame` s of one size.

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
    Attributes: ``platform`` (the platform in use), ``gl_renderer`` (the GL_RENDERER string).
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
            self._platform = _make_platform(self.width, self.height, self.platform)
            from OpenGL.GL import GL_RENDERER, glGetString

            raw = glGetString(GL_RENDERER)
            self._gl = _Pipeline(self.width, self.height, self.antialias, self.shading)
        except RenderBackendError:
            self._release_platform()
            raise
        except Exception as e:  # any failure to create a context is a backend problem
            self._release_platform()
            raise RenderBackendError(
                f"could not create a {self.platform} OpenGL context ({type(e).__name__}: {e}); {_FIX_HINT}"
            ) from e
        _live_renderers.add(self)
        self.gl_renderer = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
        self._prepared: OrderedDict[bytes, list] = OrderedDict()  # LRU, object key -> [data, pose, block]
        self._static_key: bytes | None = None  # content of vertex buffer 1
        logger.debug("Renderer %dx%d on %s (%s)", self.width, self.height, self.platform, self.gl_renderer)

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

    def __enter__(self) -> Self:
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
        lights = _light_uniforms(frame)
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
        people = [o for o in frame.objects if o.category == "person" and not _is_textured(o)]
        blocks = []
        for i, obj in enumerate(frame.objects):
            if obj.category == "person" and not _is_textured(obj):
                continue
            key = _object_key(obj)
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
            self._gl.upload(1, _batch([b[2:] for b in blocks]))
            self._static_key = static_key
        person_blocks = []
        if people:
            data = _prepare(people, self._max_edge)
            person_blocks.append((data, _camera_block(data, pose), [int(o.instance_id) for o in people], None))
        self._gl.upload(0, _batch(person_blocks))
        logger.debug("frame %d: %d objects, %d people's parts, buffer of the rest %s", frame.index,
                     len(frame.objects), len(people), "re-filled" if rebuilt else "kept")

    def _prepared_data(self, key: bytes, obj: SceneObject, pose: np.ndarray) -> tuple[_Prepared, np.ndarray]:
        """Cached :func:`_prepare` of one object and its :func:`_camera_block` for ``pose``."""
        entry = self._prepared.get(key)
        if entry is None:
            data = _prepare([obj], self._max_edge)
            entry = [data, None, None]  # data, pose bytes, camera block
            self._prepared[key] = entry
            while len(self._prepared) > _PREPARED_CACHE_SIZE:
                self._prepared.popitem(last=False)
        else:
            self._prepared.move_to_end(key)
        pose_key = pose.tobytes()
        if entry[1] != pose_key:
            entry[1], entry[2] = pose_key, _camera_block(entry[0], pose)
        return entry[0], entry[2]
