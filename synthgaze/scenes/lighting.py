"""Lights: a layout's base lights (a sun and ceiling point lights) and each frame's jitter of them.

A layout draws its lights once from the scene generator (:func:`layout_lights`); every
frame of the scene jitters their intensities, colour temperatures and the point lights'
positions a little (:func:`frame_lights`). Light intensities mean what they mean to
pyrender (the renderer keeps that meaning, see :mod:`synthgaze.render`); colours are
linear RGB from a colour temperature (:func:`synthgaze.scenes.colors.kelvin_to_rgb`).
World frame: metres, z up; the room spans ``[0, W] x [0, D] x [0, Hc]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from synthgaze.scenes.colors import kelvin_to_rgb
from synthgaze.scenes.frame import Light
from synthgaze.scenes.placement import uniform_in

if TYPE_CHECKING:
    from synthgaze.scenes.spec import LightingSpec


@dataclass(frozen=True)
class LayoutLights:
    """A layout's base lights. sun: (direction (3,) unit, world, pointing down; intensity;
    kelvin); points: ((position (3,) world metres, intensity, kelvin), ...); ambient: the
    renderer's ambient term in [0, 1]."""

    sun: tuple[np.ndarray, float, float]
    points: tuple[tuple[np.ndarray, float, float], ...]
    ambient: float


def layout_lights(
    rng: np.random.Generator, ls: LightingSpec, room: tuple[float, float, float], gap: float
) -> LayoutLights:
    """Draw a layout's lights for a ``room`` (W, D, Hc) metres whose camera stands ``gap``
    metres from the front wall: the sun's elevation and azimuth, intensity and temperature,
    then the point lights under the ceiling, then the ambient level."""
    W, D, Hc = room
    el, az = np.deg2rad(uniform_in(rng, ls.sun_elevation_deg)), rng.uniform(-np.pi, np.pi)
    sun_dir = -np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    sun = (sun_dir, uniform_in(rng, ls.sun_intensity), uniform_in(rng, ls.temperature_k))
    n_pts = int(rng.integers(ls.point_count[0], ls.point_count[1] + 1))
    points = tuple(
        (
            np.array(
                [rng.uniform(0.4, W - 0.4), rng.uniform(gap + 0.3, D - 0.4), Hc - rng.uniform(0.35, 0.7)]
            ),
            uniform_in(rng, ls.point_intensity),
            uniform_in(rng, ls.temperature_k),
        )
        for _ in range(n_pts)
    )
    ambient = uniform_in(rng, ls.ambient)
    return LayoutLights(sun, points, float(ambient))


def frame_lights(
    base: LayoutLights, room: tuple[float, float, float], jitter: float, rng: np.random.Generator
) -> tuple[tuple[Light, ...], float, dict[str, Any]]:
    """One frame's lights: the layout's ``base`` lights with each intensity scaled by
    ``max(0.2, 1 + jitter * N(0, 1))``, colour temperatures moved by N(0, 150 K) and point
    lights by N(0, 0.1 m) in plan (kept inside the ``room`` (W, D, Hc)). Returns the lights
    (world frame), the ambient level and their factor levels (JSON-serialisable)."""
    W, D, Hc = room

    def jit(x: float) -> float:
        return float(x * max(0.2, 1.0 + jitter * rng.standard_normal()))

    sun_dir, sun_i, sun_k = base.sun
    lights = [
        Light(
            "directional",
            np.array([W / 2, D / 2, Hc]),
            sun_dir.copy(),
            kelvin_to_rgb(sun_k + rng.normal(0.0, 150.0)),
            jit(sun_i),
        )
    ]
    for pos, inten, kel in base.points:
        q = np.clip(pos + rng.normal(0.0, 0.1, 3) * [1, 1, 0], [0.2, 0.2, 0.0], [W - 0.2, D - 0.2, Hc])
        lights.append(
            Light(
                "point",
                q,
                np.array([0.0, 0.0, -1.0]),
                kelvin_to_rgb(kel + rng.normal(0.0, 150.0)),
                jit(inten),
            )
        )
    ambient = float(np.clip(jit(base.ambient), 0.0, 1.0))
    factors = {
        "ambient": round(ambient, 4),
        "lights": [
            {
                "kind": lt.kind,
                "intensity": round(lt.intensity, 4),
                "color": [round(x, 4) for x in lt.color],
                "position": [round(float(x), 4) for x in lt.position],
                "direction": [round(float(x), 4) for x in lt.direction],
            }
            for lt in lights
        ],
    }
    return tuple(lights), ambient, factors
