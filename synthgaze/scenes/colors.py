"""Colours drawn for scenes: palettes of materials, jittered palette draws, random bright colours.

Colours are sRGB triples in [0, 1] (as scene specs write them); every draw takes the
``numpy.random.Generator`` it uses. :func:`kelvin_to_rgb` gives light colours (linear RGB).
"""

from __future__ import annotations

import colorsys

import numpy as np

Color = tuple[float, float, float]

WOOD = ((0.55, 0.38, 0.22), (0.70, 0.55, 0.38), (0.40, 0.27, 0.16), (0.85, 0.75, 0.60), (0.30, 0.20, 0.13))
OFFICE = ((0.92, 0.92, 0.90), (0.62, 0.62, 0.64), (0.25, 0.25, 0.27), (0.75, 0.70, 0.62))
FABRIC = (
    (0.30, 0.35, 0.50),
    (0.55, 0.20, 0.20),
    (0.40, 0.45, 0.30),
    (0.62, 0.57, 0.50),
    (0.20, 0.20, 0.22),
    (0.70, 0.62, 0.45),
)
METAL = ((0.72, 0.72, 0.74), (0.32, 0.32, 0.34), (0.55, 0.57, 0.60))


def draw_color(rng: np.random.Generator, palette: tuple[Color, ...], jitter: float) -> Color:
    """A colour of ``palette`` drawn uniformly, each channel scaled by ``1 + jitter * N(0, 1)``
    and clipped to [0, 1]."""
    c = np.asarray(palette[int(rng.integers(len(palette)))], dtype=np.float64)
    c = np.clip(c * (1.0 + jitter * rng.standard_normal(3)), 0.0, 1.0)
    return (float(c[0]), float(c[1]), float(c[2]))


def bright_color(rng: np.random.Generator) -> Color:
    """A random saturated colour: uniform hue, saturation in [0.35, 0.9], value in [0.35, 0.95]."""
    r, g, b = colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.35, 0.9), rng.uniform(0.35, 0.95))
    return (float(r), float(g), float(b))


def shade(c: tuple[float, ...], k: float) -> Color:
    """``c`` (its first three components) scaled by ``k``, clipped to [0, 1]."""
    return tuple(float(np.clip(x * k, 0.0, 1.0)) for x in c[:3])  # type: ignore[return-value]


def kelvin_to_rgb(kelvin: float) -> Color:
    """Approximate linear RGB (max component 1) of a black body at ``kelvin`` (1000-40000 K),
    from the usual fit to the CIE colour-matching data (T. Helland)."""
    t = float(np.clip(kelvin, 1000.0, 40000.0)) / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = 99.4708025861 * np.log(t) - 161.1195681661 if t <= 66 else 288.1221695283 * (t - 60) ** -0.0755148492
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * np.log(t - 10) - 305.0447927307)
    c = np.clip(np.array([r, g, b]) / 255.0, 0.0, 1.0)
    c = c / c.max()
    return (float(c[0]), float(c[1]), float(c[2]))
