"""Lights: a layout's base lights inside the room, each frame's jitter."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from synthgaze.scenes.lighting import frame_lights, layout_lights
from synthgaze.scenes.spec import load_scene_spec

ROOM = (4.0, 5.0, 2.8)


def test_layout_lights_follow_the_spec() -> None:
    ls = load_scene_spec("office").lighting
    for seed in range(5):
        base = layout_lights(np.random.default_rng(seed), ls, ROOM, 0.5)
        d, inten, kelvin = base.sun
        assert np.linalg.norm(d) == pytest.approx(1.0) and d[2] < 0  # shines downwards
        elevation = np.degrees(np.arcsin(-d[2]))
        assert ls.sun_elevation_deg[0] - 1e-9 <= elevation <= ls.sun_elevation_deg[1] + 1e-9
        assert ls.sun_intensity[0] <= inten <= ls.sun_intensity[1]
        assert ls.temperature_k[0] <= kelvin <= ls.temperature_k[1]
        assert ls.point_count[0] <= len(base.points) <= ls.point_count[1]
        for pos, _, _ in base.points:
            assert 0 < pos[0] < ROOM[0] and 0.5 < pos[1] < ROOM[1]
            assert ROOM[2] - 0.7 <= pos[2] <= ROOM[2] - 0.35
        assert ls.ambient[0] <= base.ambient <= ls.ambient[1]


def test_frame_jitter() -> None:
    ls = load_scene_spec("lab").lighting
    base = layout_lights(np.random.default_rng(3), dataclasses.replace(ls, point_count=(2, 2)), ROOM, 0.3)
    lights, ambient, factors = frame_lights(base, ROOM, 0.0, np.random.default_rng(4))
    assert [lt.kind for lt in lights] == ["directional", "point", "point"]
    # without intensity jitter the intensities are the layout's; the colours move with N(0, 150 K)
    assert lights[0].intensity == base.sun[1]
    assert [lt.intensity for lt in lights[1:]] == [p[1] for p in base.points]
    assert ambient == pytest.approx(base.ambient)
    assert np.allclose(lights[0].direction, base.sun[0])
    assert factors["ambient"] == round(ambient, 4) and len(factors["lights"]) == 3
    jittered = [frame_lights(base, ROOM, 0.15, np.random.default_rng(s))[0][0].intensity for s in range(200)]
    assert np.std(jittered) / base.sun[1] == pytest.approx(0.15, rel=0.25)
