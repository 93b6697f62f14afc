"""Shading: rendered pixels against the NumPy model of the shader, vertex lighting on big
triangles, the exposure meter, the tone curve and sRGB."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from synthgaze import render
from synthgaze.render import Renderer, frame_exposure, linear_to_srgb, srgb_to_linear, tone_map
from synthgaze.scenes.frame import Light
from tests.synthgaze.render.scenes import (
    H,
    K,
    W,
    camera_plane,
    lit_plane_frame,
    make_frame,
    obj,
    person_at,
    ray_dirs,
    reference_rgb,
)


@pytest.mark.parametrize("shading", ["fragment", "vertex"])
@pytest.mark.parametrize("material", [(0.8, 0.0), (0.3, 0.0), (0.5, 0.7)])
def test_shading_matches_the_model(renderer: Renderer, fragment_renderer: Renderer, shading: str,
                                   material: tuple[float, float]) -> None:
    # Every pixel of a lit plane against the NumPy model of the shader at its pixel centre's surface
    # point: lit per pixel, within 1 level (float32, the framebuffer's sRGB encoding) everywhere; lit
    # at the vertices and interpolated over the 0.4 m tessellation, within a few levels.
    color = (200, 150, 100)
    frame = lit_plane_frame(color, *material)
    r = fragment_renderer if shading == "fragment" else renderer
    res = r.render(frame)
    dx, dy = ray_dirs(K)
    points = np.stack([2.0 * dx, 2.0 * dy, np.full_like(dx, 2.0)], axis=-1).reshape(-1, 3)
    expected = reference_rgb(points, np.array([0.0, 0.0, -1.0]), color, *material, frame.lights,
                             frame.ambient,
                             frame_exposure(frame), render.MAX_SHININESS[shading]).reshape(H, W, 3)
    err = np.abs(res.rgb.astype(int) - expected)
    assert np.all(res.instance == 1)
    assert len(np.unique(expected[..., 0])) > 10  # the light varies across the plane
    if shading == "fragment":
        assert err.max() <= 1, err.max()
    else:
        # Highlights (narrow lobes, metals) suffer most from interpolation between vertices.
        assert err.max() <= 24 and err.mean() < 2.0 and np.percentile(err, 99) <= 12, (err.max(), err.mean())


def test_vertex_lighting_follows_point_light_falloff_on_big_triangles(renderer: Renderer,
                                                                      fragment_renderer: Renderer) -> None:
    # A 6 m x 4 m wall of two triangles 1 m away, a point light 0.5 m in front of it: lit only at its
    # 4 corners the wall would be dark everywhere; tessellated, vertex lighting shows the hotspot as
    # per-pixel lighting does. The split wall stays watertight: every pixel is the wall, depth exact.
    wall = obj("wall", 3, camera_plane(1.0, -3.0, 3.0, -2.0, 2.0), category="structure")
    frame = make_frame([wall], ambient=0.05, persons=(person_at(np.array([0.0, 0.0, 1.0])),),
                       lights=(Light("point", np.array([0.1, 0.05, 0.5]), np.zeros(3), (1.0, 1.0, 1.0),
                                     1.0),))
    vert, frag = renderer.render(frame), fragment_renderer.render(frame)
    np.testing.assert_array_equal(vert.instance, np.full((H, W), 3))
    np.testing.assert_array_equal(vert.depth, frag.depth)
    assert np.max(np.abs(vert.depth - 1.0)) < 1e-6
    err = np.abs(vert.rgb.astype(int) - frag.rgb.astype(int))
    assert err.max() <= 16 and err.mean() < 5.0, (err.max(), err.mean())  # (untessellated: 186, 141)
    luma = frag.rgb.astype(float).mean(axis=-1)
    assert luma.max() - luma.min() > 80  # a real hotspot


def test_exposure_meters_the_faces() -> None:
    # One person's eye 3 m ahead, a white point light 1 m ahead (between camera and face, so it
    # lights the camera-facing side fully): metered light = ambient + I / pi / d**2; a directional
    # light from behind the face adds nothing. Exposure = key / (ref**(1 - a) * M**a).
    eye = np.array([0.0, 0.0, 3.0])
    lights = (Light("point", np.array([0.0, 0.0, 1.0]), np.zeros(3), (1.0, 1.0, 1.0), 8.0),
              Light("directional", np.zeros(3), np.array([0.0, 0.0, -1.0]), (1.0, 1.0, 1.0), 5.0))
    frame = make_frame([], ambient=0.2, lights=lights, persons=(person_at(eye),))
    m = 0.2 + 8.0 / np.pi / 4.0
    a = render.EXPOSURE_ADAPTATION
    expected = render.EXPOSURE_KEY / (render.EXPOSURE_REFERENCE ** (1 - a) * m**a)
    assert frame_exposure(frame) == pytest.approx(expected, rel=1e-12)
    # Without people the meter reads 3 m ahead on the optical axis: the same point here.
    assert frame_exposure(dataclasses.replace(frame, persons=())) == pytest.approx(expected, rel=1e-12)
    # Brighter light: lower exposure, yet a brighter image (the adaptation is partial).
    dim, bright = (make_frame([obj("wall", 1, camera_plane(2.0))], ambient=x) for x in (0.1, 0.4))
    assert frame_exposure(bright) < frame_exposure(dim)
    assert frame_exposure(bright) * 0.4 > frame_exposure(dim) * 0.1
    lo, hi = render.EXPOSURE_RANGE
    assert frame_exposure(make_frame([], ambient=0.0)) == hi
    assert frame_exposure(make_frame([], ambient=1e6)) == lo


def test_tone_curve_and_srgb() -> None:
    # The tone curve rises from 0 and rolls off, reaching 1 only at about 7.2; the sRGB transfer
    # functions invert each other and match the standard's break point.
    x = np.linspace(0.0, 7.2, 1441)
    y = tone_map(x)
    assert y[0] == 0.0 and np.all(np.diff(y) > 0) and y[-1] < 1.0
    assert tone_map(7.3) == 1.0 and tone_map(100.0) == 1.0
    assert tone_map(1.0) == pytest.approx(0.8038, abs=1e-4)
    c = np.linspace(0.0, 1.0, 1001)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(c)), c, atol=1e-12)
    assert srgb_to_linear(0.5) == pytest.approx(0.21404, abs=1e-5)
    assert linear_to_srgb(0.0031308) == pytest.approx(0.04045, abs=1e-5)
