"""Colours: palette draws with jitter, bright colours, shading, colour temperatures."""

from __future__ import annotations

import numpy as np
import pytest

from synthgaze.scenes.colors import WOOD, bright_color, draw_color, kelvin_to_rgb, shade


def test_palette_draws() -> None:
    rng = np.random.default_rng(0)
    exact = {draw_color(rng, WOOD, 0.0) for _ in range(200)}
    assert exact == set(WOOD)  # no jitter: the palette's colours, all of them
    jittered = np.array([draw_color(rng, ((0.5, 0.5, 0.5),), 0.1) for _ in range(2000)])
    assert jittered.std(axis=0) == pytest.approx([0.05] * 3, rel=0.1)  # 10 % of 0.5
    assert np.all((jittered >= 0) & (jittered <= 1))
    assert draw_color(rng, ((1.0, 0.0, 0.5),), 5.0)[1] == 0.0  # a zero channel stays zero
    assert max(draw_color(rng, ((1.0, 1.0, 1.0),), 5.0)) <= 1.0


def test_bright_colors_and_shade() -> None:
    rng = np.random.default_rng(1)
    colors = np.array([bright_color(rng) for _ in range(500)])
    value, low = colors.max(axis=1), colors.min(axis=1)
    assert np.all((value >= 0.35 - 1e-9) & (value <= 0.95 + 1e-9))
    sat = (value - low) / value
    assert np.all((sat >= 0.35 - 1e-9) & (sat <= 0.9 + 1e-9))
    assert shade((0.5, 0.2, 0.9, 1.0), 2.0) == (1.0, 0.4, 1.0)  # clipped, alpha dropped


def test_kelvin_to_rgb() -> None:
    assert kelvin_to_rgb(6600.0) == pytest.approx((1.0, 1.0, 1.0), abs=0.02)  # about white
    warm, cool = kelvin_to_rgb(2700.0), kelvin_to_rgb(10000.0)
    assert warm[0] == 1.0 and warm[2] < 0.6  # incandescent: red over blue
    assert cool[2] == 1.0 and cool[0] < 0.9  # overcast sky: blue over red
    assert max(kelvin_to_rgb(500.0)) == 1.0 and kelvin_to_rgb(500.0) == kelvin_to_rgb(1000.0)  # clipped
