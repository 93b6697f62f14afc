"""NumPy versions of what the shaders do, and the per-frame inputs they need.

Colour conversions (sRGB <-> linear), the tone curve, the automatic exposure
(:func:`frame_exposure`), the lights as the shader takes them (:func:`light_uniforms`)
and the OpenGL projection of a frame's camera (:func:`projection_matrix`). See
:mod:`synthgaze.render` for the lighting model.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from synthgaze.render.shaders import MAX_LIGHTS
from synthgaze.scenes.frame import Frame

SHADING_MODES = ("vertex", "fragment")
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
_SPOT_OUTER_CONE = np.pi / 4.0  # spot lights: pyrender's default cone (outer 45 deg, inner 0)
CV_TO_GL_AXES = np.array([1.0, -1.0, -1.0])  # OpenCV camera axes -> OpenGL's (y and z negated)
_LUMA = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 luminance of linear RGB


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


def spot_cone() -> tuple[float, float]:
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
    scale, offset = spot_cone()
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


def light_uniforms(frame: Frame) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The shader's light arrays for ``frame``, in the OpenGL camera frame: (count, position
    (L, 4), radiance (L, 3), axis (L, 3), cone (L, 2)), float32, L = :data:`MAX_LIGHTS`."""
    lights = frame.lights
    if len(lights) > MAX_LIGHTS:
        raise ValueError(f"frame {frame.index} has {len(lights)} lights; the renderer takes at most "
                         f"{MAX_LIGHTS}")
    pose = np.asarray(frame.camera.world_from_cam, dtype=np.float64)
    rot = pose[:3, :3] * CV_TO_GL_AXES  # world -> OpenGL camera: v_gl = v_world @ rot
    position = np.zeros((MAX_LIGHTS, 4))
    radiance = np.zeros((MAX_LIGHTS, 3))
    axis = np.zeros((MAX_LIGHTS, 3))
    cone = np.tile([0.0, 1.0], (MAX_LIGHTS, 1))
    scale, offset = spot_cone()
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
    """(4, 4) float64 OpenGL projection of a :class:`~synthgaze.scenes.frame.Camera` (pinhole with its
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
