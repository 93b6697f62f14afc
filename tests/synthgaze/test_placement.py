"""Placement: plan rectangles and circles, headings, image bounds, draws from ranges
and weights, with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from gfie.camera import Intrinsics
from synthgaze.scenes.placement import (
    circle_rect_distance,
    draw_weighted,
    facing_yaw,
    in_image,
    plan_dir,
    rect_of,
    rects_overlap,
    uniform_in,
    yaw_transform,
)


def test_rectangles_and_circles() -> None:
    np.testing.assert_allclose(rect_of(np.array([1.0, 2.0]), 0.0, 0.4, 0.2), [0.8, 1.9, 1.2, 2.1])
    np.testing.assert_allclose(rect_of(np.array([1.0, 2.0]), np.pi / 2, 0.4, 0.2), [0.9, 1.8, 1.1, 2.2])
    diag = rect_of(np.zeros(2), np.pi / 4, 1.0, 1.0)
    np.testing.assert_allclose(diag, [-np.sqrt(0.5), -np.sqrt(0.5), np.sqrt(0.5), np.sqrt(0.5)])
    rects = np.array([[0.0, 0.0, 1.0, 1.0], [2.0, 0.0, 3.0, 1.0]])
    assert rects_overlap(np.array([0.9, 0.5, 1.5, 0.6]), rects, 0.0)
    assert not rects_overlap(np.array([1.2, 0.5, 1.8, 0.6]), rects, 0.1)
    assert rects_overlap(np.array([1.2, 0.5, 1.8, 0.6]), rects, 0.25)
    assert not rects_overlap(np.array([0.0, 0.0, 1.0, 1.0]), np.zeros((0, 4)), 1.0)
    np.testing.assert_allclose(circle_rect_distance(np.array([0.5, 0.5]), rects), [0.0, 1.5])
    far = circle_rect_distance(np.array([4.0, 2.0]), rects)
    np.testing.assert_allclose(far, [np.hypot(3, 1), np.hypot(1, 1)])


def test_headings() -> None:
    for yaw in (0.0, 0.4, -2.0, 3.0):
        d = plan_dir(yaw)
        assert facing_yaw(np.zeros(2), d) == pytest.approx(np.angle(np.exp(1j * yaw)))
        T = yaw_transform(yaw, (1.0, 2.0, 3.0))
        np.testing.assert_allclose(T[:2, :3] @ [0.0, 1.0, 0.0], d)  # local +y turns to plan_dir
        np.testing.assert_allclose(T[:3, 3], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(plan_dir(np.pi / 2), [-1.0, 0.0], atol=1e-12)  # positive yaw turns left


def test_in_image_margins() -> None:
    K = Intrinsics(100.0, 100.0, 15.5, 9.5, 32, 20)
    uv = np.array([[0.0, 0.0], [3.0, 3.0], [28.0, 16.0], [28.5, 16.0], [np.nan, 5.0]])
    assert in_image(uv, K, 3.0).tolist() == [False, True, True, False, False]
    assert in_image(np.array([31.0, 19.0]), K, 0.0).tolist() == [True]


def test_draws_from_ranges_and_weights() -> None:
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    assert uniform_in(rng, (2.0, 2.0)) == 2.0 and rng.bit_generator.state == state  # no draw
    assert 1.0 <= uniform_in(rng, (1.0, 3.0)) <= 3.0
    weights = (("a", 1.0), ("b", 3.0), ("c", 0.0))
    draws = [draw_weighted(rng, weights) for _ in range(4000)]
    assert "c" not in draws and draws.count("b") / len(draws) == pytest.approx(0.75, abs=0.03)
    assert {draw_weighted(rng, weights, {"a", "c"}) for _ in range(50)} == {"a"}
    assert draw_weighted(rng, weights, {"c"}) is None
