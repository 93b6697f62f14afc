"""GFIE window retrieval on analytic scenes: a tilted plane, borders, invalid depth."""

from __future__ import annotations

import numpy as np
import pytest

from gfie.camera import Intrinsics, depth_to_points, project
from gtd.metrics import pil_nearest_index, sample_metrics
from gtd.retrieval import retrieve_target, retrieve_targets

K = Intrinsics.kinect(1920, 1080)
KG = K.as_gfie()
EYE = np.array([0.3, -0.2, 0.6])


def _plane_depth(k: Intrinsics = K) -> np.ndarray:
    """(H, W) planar depth of the plane z = 3 + 0.2 x + 0.1 y (metres), tilted towards the camera."""
    cols, rows = np.meshgrid(np.arange(k.width, dtype=np.float64), np.arange(k.height, dtype=np.float64))
    a, b = (cols - k.cx) / k.fx, (rows - k.cy) / k.fy  # ray (a, b, 1) * z
    return 3.0 / (1.0 - 0.2 * a - 0.1 * b)


def _peaked_heatmap(u: float, v: float, k: Intrinsics = K, size: int = 64) -> np.ndarray:
    """A 64 x 64 Gaussian heatmap with its maximum in the cell that holds pixel (u, v)."""
    col, row = int(u / k.width * size), int(v / k.height * size)
    yy, xx = np.mgrid[:size, :size]
    return np.exp(-((xx - col) ** 2 + (yy - row) ** 2) / 18.0).astype(np.float32)


def test_recovers_point_on_plane_exactly_at_integer_pixel() -> None:
    depth = _plane_depth()
    target = depth_to_points(depth, K)[400, 1000]  # pixel (u, v) = (1000, 400)
    out = retrieve_target(_peaked_heatmap(1000, 400), depth, KG, EYE, (target - EYE) * 3.0)
    np.testing.assert_array_equal(out["uv"], [1000, 400])
    np.testing.assert_allclose(out["point"], target, atol=1e-12)
    np.testing.assert_allclose(out["direction"], (target - EYE) / np.linalg.norm(target - EYE), atol=1e-12)
    assert bool(out["valid"])
    np.testing.assert_array_equal(out["argmax_uv_norm"], [int(1000 / 30) / 64, int(400 / 16.875) / 64])


def test_recovers_subpixel_point_within_a_pixel_footprint() -> None:
    depth = _plane_depth()
    rng = np.random.default_rng(0)
    for _ in range(5):
        uv = rng.uniform([100, 100], [1800, 1000])
        z = 3.0 / (1.0 - 0.2 * (uv[0] - K.cx) / K.fx - 0.1 * (uv[1] - K.cy) / K.fy)
        target = np.array([(uv[0] - K.cx) / K.fx * z, (uv[1] - K.cy) / K.fy * z, z])
        np.testing.assert_allclose(project(target, K), uv, atol=1e-9)
        out = retrieve_target(_peaked_heatmap(*uv), depth, KG, EYE, target - EYE)
        assert np.all(np.abs(out["uv"] - uv) <= 1.0)
        assert np.linalg.norm(out["point"] - target) < 2.0 * z / K.fx  # about one pixel's footprint


def test_window_arithmetic_and_border_shift() -> None:
    depth = np.full((1080, 1920), 2.0)
    g = np.array([0.0, 0.0, 1.0])

    def window(col: int, row: int) -> list[int]:
        hm = np.zeros((64, 64))
        hm[row, col] = 1.0
        return retrieve_target(hm, depth, KG, EYE, g)["window"].tolist()

    assert window(32, 32) == [864, 486, 1056, 594]  # u = 960, v = 540: 192 x 108 around them
    assert window(0, 0) == [0, 0, 192, 108]  # shifted right and down
    # u = 1890, v = 63 * 16.875 = 1063.125: shifted left and up to end at the image border
    assert window(63, 63) == [1728, 972, 1920, 1080]
    assert window(5, 40) == [54, 621, 246, 729]  # v = 675: [621, 729)
    # odd size: W = 101, H = 57, window 10.1 x 5.7 px; u = 63 * 101 / 64 = 99.42 -> [90.9, 101)
    hm = np.zeros((64, 64))
    hm[0, 63] = 1.0
    out = retrieve_target(hm, np.full((57, 101), 2.0), [80.0, 80.0, 50.0, 28.0], EYE, g)
    assert out["window"].tolist() == [90, 0, 101, 5]


def test_invalid_depth_excluded() -> None:
    depth = _plane_depth()
    target = depth_to_points(depth, K)[400, 1000]
    depth[400, 1000] = np.nan
    depth[400, 1001] = 0.0
    depth[401, 1000] = -1.0
    out = retrieve_target(_peaked_heatmap(1000, 400), depth, KG, EYE, target - EYE)
    assert bool(out["valid"]) and np.all(np.isfinite(out["point"]))
    assert out["uv"].tolist() not in ([1000, 400], [1001, 400], [1000, 401])
    assert np.all(np.abs(out["uv"] - [1000, 400]) <= 1.0)  # a valid neighbour
    assert np.linalg.norm(out["direction"]) == pytest.approx(1.0)


def test_all_invalid_window_and_gfie_zero_score_rule() -> None:
    hm = _peaked_heatmap(960, 540)
    empty = retrieve_target(hm, np.full((1080, 1920), np.nan), KG, EYE, [0, 0, 1.0])
    assert not bool(empty["valid"])
    np.testing.assert_array_equal(empty["point"], 0.0)
    np.testing.assert_array_equal(empty["direction"], 0.0)
    # Gaze pointing back at the camera: every valid pixel scores < 0, so (as in GFIE) the
    # invalid pixel (T = 0, score 0) wins.
    depth = np.full((1080, 1920), 2.0)
    depth[550, 970] = np.nan
    out = retrieve_target(hm, depth, KG, EYE, [0, 0, -1.0])
    assert out["uv"].tolist() == [970, 550] and not bool(out["valid"])


def test_batched_matches_single() -> None:
    depth = _plane_depth()
    rng = np.random.default_rng(3)
    hms = rng.random((3, 64, 64)).astype(np.float32)
    eyes = EYE + rng.normal(0, 0.1, (3, 3))
    gazes = rng.normal(0, 1, (3, 3)) + [0, 0, 3]
    batch = retrieve_targets(hms, [depth] * 3, KG, eyes, gazes)
    assert batch["point"].shape == (3, 3) and batch["valid"].shape == (3,)
    for i in range(3):
        one = retrieve_target(hms[i], depth, KG, eyes[i], gazes[i])
        for key, value in one.items():
            np.testing.assert_array_equal(batch[key][i], value)
    empty = retrieve_targets(np.zeros((0, 64, 64)), [], KG, np.zeros((0, 3)), np.zeros((0, 3)))
    assert empty["point"].shape == (0, 3) and empty["window"].shape == (0, 4)
    with pytest.raises(ValueError, match="batch mismatch"):
        retrieve_targets(hms, [depth] * 2, KG, eyes, gazes)


def test_bad_input() -> None:
    hm, depth = np.ones((64, 64)), np.ones((108, 192))
    with pytest.raises(ValueError, match="gaze_pred"):
        retrieve_target(hm, depth, KG, EYE, np.zeros(3))
    with pytest.raises(ValueError, match="intrinsics"):
        retrieve_target(hm, depth, [0.0, 1.0, 2.0, 3.0], EYE, [0, 0, 1.0])
    with pytest.raises(ValueError, match="depth"):
        retrieve_target(hm, np.ones(10), KG, EYE, [0, 0, 1.0])
    with pytest.raises(ValueError, match="window"):
        retrieve_target(hm, depth, KG, EYE, [0, 0, 1.0], window=0.0)


def test_sample_metrics_perfect_prediction() -> None:
    depth = _plane_depth()
    target = depth_to_points(depth, K)[400, 1000]
    hm = _peaked_heatmap(1000, 400)
    row = sample_metrics(hm, depth, KG, EYE, target - EYE, target, (1000 / 1920, 400 / 1080))
    assert row["dist_3d"] == pytest.approx(0.0, abs=1e-9)
    assert row["angle_deg"] == pytest.approx(0.0, abs=1e-5)
    assert row["dist_2d"] == pytest.approx(np.hypot(1000 / 1920 - 33 / 64, 400 / 1080 - 23 / 64), abs=1e-12)
    # The positive ties only with the other pixels of its own peak cell (33, 23).
    cell = np.count_nonzero(pil_nearest_index(64, 1920) == 33) * np.count_nonzero(
        pil_nearest_index(64, 1080) == 23
    )
    assert row["auc"] == pytest.approx(1.0 - 0.5 * (cell - 1) / (1920 * 1080 - 1), abs=1e-12)
