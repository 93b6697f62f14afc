"""GFIE metrics: known answers, and the fast AUC against the literal PIL + sklearn protocol."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from gtd import metrics
from gtd.metrics import (
    angle_error_deg,
    auc,
    auc_naive,
    dist_2d,
    dist_3d,
    pil_nearest_index,
    summarize,
)
from gtd.retrieval import argmax_2d


def _pil_resize_index(n_src: int, n_dst: int) -> np.ndarray:
    """Source index per destination pixel, read off Pillow resizing an index ramp (mode "F")."""
    ramp = Image.fromarray(np.arange(n_src, dtype=np.float32)[None, :])
    assert ramp.mode == "F"
    return np.asarray(ramp.resize((n_dst, 1), resample=Image.NEAREST))[0].astype(np.int64)


def test_pil_nearest_index_matches_pillow() -> None:
    rng = np.random.default_rng(0)
    pairs = [(64, 1920), (64, 1080), (64, 640), (64, 360), (64, 64), (64, 1921), (7, 13), (13, 7), (1, 5)]
    pairs += [(int(a), int(b)) for a, b in rng.integers(1, 2200, size=(150, 2))]
    for n_src, n_dst in pairs:
        np.testing.assert_array_equal(pil_nearest_index(n_src, n_dst), _pil_resize_index(n_src, n_dst),
                                      err_msg=f"{n_src} -> {n_dst}")


def test_pil_nearest_index_vertical_axis_same_rule() -> None:
    for n_src, n_dst in [(64, 1080), (64, 360), (5, 17)]:
        ramp = Image.fromarray(np.arange(n_src, dtype=np.float32)[:, None])
        got = np.asarray(ramp.resize((1, n_dst), resample=Image.NEAREST))[:, 0].astype(np.int64)
        np.testing.assert_array_equal(pil_nearest_index(n_src, n_dst), got)


def test_pil_nearest_index_accumulates_like_pillow_not_closed_form() -> None:
    # Positions 1/7, 3/7, 5/7, 7/7 - rounding, ...: the fourth truncates to 0, while
    # floor((3 + 0.5) * 2 / 7) = 1. Pillow gives 0.
    assert pil_nearest_index(2, 7).tolist() == [0, 0, 0, 0, 1, 1, 1]
    assert _pil_resize_index(2, 7).tolist() == [0, 0, 0, 0, 1, 1, 1]
    closed = np.floor((np.arange(1080) + 0.5) * 64 / 1080).astype(np.int64)
    assert np.count_nonzero(closed != pil_nearest_index(64, 1080)) > 0


def test_auc_known_values() -> None:
    hm = np.array([[0.0, 1.0], [2.0, 3.0]])
    # 4 x 4 image: each cell covers 2 x 2 pixels; 15 negatives.
    assert auc(hm, (0.9, 0.9), (4, 4)) == pytest.approx((12 + 1.5) / 15, abs=1e-15)  # best cell, 3 ties
    assert auc(hm, (0.0, 0.0), (4, 4)) == pytest.approx(1.5 / 15, abs=1e-15)  # worst cell, 3 ties
    assert auc(hm, (0.6, 0.1), (4, 4)) == pytest.approx((4 + 1.5) / 15, abs=1e-15)


def test_auc_constant_heatmap_is_half() -> None:
    hm = np.full((64, 64), 0.25, dtype=np.float32)
    assert auc(hm, (0.3, 0.7), (1080, 1920)) == 0.5
    assert auc_naive(hm, (0.3, 0.7), (90, 160)) == pytest.approx(0.5, abs=1e-12)


@pytest.mark.parametrize("image_size", [(37, 53), (64, 64), (50, 30), (360, 640), (361, 643)])
def test_auc_equals_sklearn_random(image_size: tuple[int, int]) -> None:
    rng = np.random.default_rng(image_size[0] * 1000 + image_size[1])
    for _ in range(3):
        hm = rng.random((64, 64)).astype(np.float32)
        uv = rng.random(2)
        assert auc(hm, uv, image_size) == pytest.approx(auc_naive(hm, uv, image_size), abs=1e-12)


def test_auc_equals_sklearn_full_hd() -> None:
    rng = np.random.default_rng(1)
    hm = rng.random((64, 64)).astype(np.float32)
    uv = rng.random(2)
    assert auc(hm, uv, (1080, 1920)) == pytest.approx(auc_naive(hm, uv, (1080, 1920)), abs=1e-12)
    quantised = np.round(hm * 5) / 5  # float64, heavy ties
    uv = np.array([0.41, 0.77])
    expected = auc_naive(quantised, uv, (1080, 1920))
    assert auc(quantised, uv, (1080, 1920)) == pytest.approx(expected, abs=1e-12)


def test_auc_ties_and_borders_equal_sklearn() -> None:
    rng = np.random.default_rng(2)
    size = (181, 321)
    for uv in [(1.0, 1.0), (0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (0.999999, 0.5)]:
        hm = np.floor(rng.random((64, 64)) * 3)  # float64, three levels
        assert auc(hm, uv, size) == pytest.approx(auc_naive(hm, uv, size), abs=1e-12), uv


def test_auc_float64_cast_like_pil() -> None:
    # Two values distinct in float64 but equal in float32 tie, as in PIL's "F" mode.
    hm = np.zeros((4, 4))
    hm[0, 0] = 1.0
    hm[3, 3] = 1.0 + 1e-12
    uv = (0.0, 0.0)
    assert auc(hm, uv, (8, 8)) == pytest.approx(auc_naive(hm, uv, (8, 8)), abs=1e-12)
    assert auc(hm, uv, (8, 8)) == pytest.approx((56 + 0.5 * 7) / 63, abs=1e-15)  # 7 ties


def test_auc_bad_input() -> None:
    hm = np.ones((4, 4))
    with pytest.raises(ValueError, match="NaN"):
        auc(np.full((4, 4), np.nan), (0.5, 0.5), (8, 8))
    with pytest.raises(ValueError, match="left of or above"):
        auc(hm, (-0.5, 0.5), (8, 8))
    with pytest.raises(ValueError, match="at least 2 pixels"):
        auc(hm, (0.5, 0.5), (1, 1))
    with pytest.raises(ValueError, match=r"\(h, w\)"):
        auc(np.ones(4), (0.5, 0.5), (8, 8))


def test_argmax_and_dist_2d_row_major_first() -> None:
    hm = np.zeros((64, 64), dtype=np.float32)
    hm[2, 5] = 1.0
    hm[1, 7] = 1.0  # same value, earlier in row-major order
    np.testing.assert_array_equal(argmax_2d(hm), [7 / 64, 1 / 64])
    assert dist_2d(hm, (7 / 64 + 0.3, 1 / 64 + 0.4)) == pytest.approx(0.5, abs=1e-12)
    hm2 = np.zeros((4, 8))
    hm2[3, 0] = 2.0
    np.testing.assert_array_equal(argmax_2d(hm2), [0.0, 0.75])


def test_angle_error_known_values() -> None:
    assert angle_error_deg(np.array([1.0, 0, 0]), np.array([0, 3.0, 0])) == pytest.approx(90.0)
    assert angle_error_deg(np.array([0, 0, 2.0]), np.array([0, 0, 5.0])) == pytest.approx(0.0, abs=1e-6)
    assert angle_error_deg(np.array([1.0, 1, 0]), np.array([-2.0, -2, 0])) == pytest.approx(180.0)
    assert angle_error_deg(np.array([1.0, 0, 0]), np.array([1.0, 1.0, 0])) == pytest.approx(45.0)
    assert angle_error_deg(np.zeros(3), np.array([0, 0, 1.0])) == pytest.approx(90.0)  # zero T, as GFIE
    batch = angle_error_deg(np.array([[1.0, 0, 0], [0, 1.0, 0]]), np.array([0, 1.0, 0]))
    np.testing.assert_allclose(batch, [90.0, 0.0], atol=1e-6)
    with pytest.raises(ValueError):
        angle_error_deg(np.ones(2), np.ones(2))


def test_dist_3d() -> None:
    np.testing.assert_allclose(dist_3d(np.array([[0, 0, 0], [1, 1, 1.0]]), np.array([3.0, 4, 0])),
                               [5.0, np.sqrt(4 + 9 + 1)])


def test_summarize() -> None:
    rows = [
        {"dist_3d": 1.0, "angle_deg": 10.0, "auc": 0.9, "dist_2d": 0.1, "point": np.zeros(3)},
        {"dist_3d": 3.0, "angle_deg": 30.0, "auc": 0.7, "dist_2d": 0.3, "point": np.zeros(3)},
    ]
    out = summarize(rows)
    assert out == pytest.approx({"dist_3d": 2.0, "angle_deg": 20.0, "auc": 0.8, "dist_2d": 0.2, "n": 2})
    assert summarize([{"angle_deg": 5.0}]) == {"angle_deg": 5.0, "n": 1}
    with pytest.raises(ValueError, match="1 of 2 rows"):
        summarize([{"auc": 0.5, "dist_2d": 0.1}, {"dist_2d": 0.2}])
    with pytest.raises(ValueError):
        summarize([])


# -- cluster-bootstrap intervals ---------------------------------------------------------


def test_bootstrap_identical_groups_give_a_zero_width_interval():
    # every group has the same rows: any resample has the same mean
    values = np.tile([1.0, 2.0, 6.0], 5)
    groups = np.repeat(np.arange(5), 3)
    lo, hi = metrics.cluster_bootstrap_ci(values, groups, n_boot=200, seed=0)
    assert lo == pytest.approx(3.0) and hi == pytest.approx(3.0)


def test_bootstrap_one_group_gives_no_interval():
    assert metrics.cluster_bootstrap_ci(np.arange(10.0), np.zeros(10, int)) is None
    assert metrics.cluster_bootstrap_means(np.arange(10.0), np.full(10, "scene")) is None


def test_bootstrap_interval_covers_the_mean_and_is_seeded():
    rng = np.random.default_rng(1)
    groups = np.repeat(np.arange(12), rng.integers(3, 9, size=12))
    values = rng.normal(size=groups.size) + groups * 0.3  # groups differ: a real spread
    lo, hi = metrics.cluster_bootstrap_ci(values, groups, n_boot=500, seed=7)
    assert lo < values.mean() < hi
    assert metrics.cluster_bootstrap_ci(values, groups, n_boot=500, seed=7) == (lo, hi)
    assert metrics.cluster_bootstrap_ci(values, groups, n_boot=500, seed=8) != (lo, hi)
    wide = metrics.cluster_bootstrap_ci(values, groups, n_boot=500, seed=7, level=0.99)
    assert wide[0] <= lo and wide[1] >= hi


def test_bootstrap_resamples_whole_groups_like_a_loop():
    # brute force: the same draws, each resample's rows gathered group by group
    rng = np.random.default_rng(2)
    groups = np.array([5, 5, 9, 9, 9, 2, 7, 7])
    values = rng.normal(size=groups.size)
    n_boot, seed = 50, 3
    fast = metrics.cluster_bootstrap_means(values, groups, n_boot, seed)
    labels = np.unique(groups)
    draws = np.random.default_rng(seed).integers(0, len(labels), size=(n_boot, len(labels)))
    slow = [np.mean(np.concatenate([values[groups == labels[k]] for k in d])) for d in draws]
    np.testing.assert_allclose(fast, slow, rtol=1e-12)


def test_bootstrap_matches_the_exact_distribution_of_a_small_case():
    # 3 groups: all 27 equally likely ordered draws give the exact bootstrap distribution
    import itertools

    groups = np.array([0, 0, 1, 2, 2, 2])
    values = np.array([0.0, 1.0, 5.0, 2.0, 3.0, 4.0])
    exact = np.array([np.mean(np.concatenate([values[groups == k] for k in d]))
                      for d in itertools.product(range(3), repeat=3)])
    means = metrics.cluster_bootstrap_means(values, groups, n_boot=20000, seed=0)
    assert means.mean() == pytest.approx(exact.mean(), abs=0.02)
    lo, hi = metrics.cluster_bootstrap_ci(values, groups, n_boot=20000, seed=0, level=0.8)
    assert lo == pytest.approx(np.quantile(exact, 0.1), abs=0.15)
    assert hi == pytest.approx(np.quantile(exact, 0.9), abs=0.15)


def test_summarize_with_ci_counts_rows_and_layouts():
    rows = [{"dist_3d": float(i), "angle_deg": 1.0, "scene_id": i % 4} for i in range(20)]
    s = metrics.summarize_with_ci(rows)
    assert s["n_rows"] == 20 and s["n_layouts"] == 4
    assert s["angle_deg_ci"] == [1.0, 1.0] and s["dist_3d_ci"][0] < 9.5 < s["dist_3d_ci"][1]
    assert "auc_ci" not in s
    one = metrics.summarize_with_ci([{**r, "scene_id": 0} for r in rows])
    assert one["n_layouts"] == 1 and one["dist_3d_ci"] is None


@pytest.mark.parametrize("values, groups, kw, msg", [
    ([1.0, 2.0], [0], {}, "same length"),
    ([], [], {}, "at least one"),
    ([1.0, np.nan], [0, 1], {}, "finite"),
    ([1.0, 2.0], [0, 1], {"n_boot": 0}, "n_boot"),
])
def test_bootstrap_bad_input(values, groups, kw, msg):
    with pytest.raises(ValueError, match=msg):
        metrics.cluster_bootstrap_means(np.array(values), np.array(groups), **kw)
    with pytest.raises(ValueError, match="level"):
        metrics.cluster_bootstrap_ci(np.ones(3), np.arange(3), level=1.0)


# -- paired differences of two predictors on the same rows ------------------------------


def _layout_rows(seed: int = 4) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    groups = np.repeat(np.arange(10), rng.integers(2, 7, size=10))
    values = rng.normal(size=groups.size) + 2.0 * groups  # layouts differ a lot: wide unpaired intervals
    return values, groups


def test_paired_identical_predictors_differ_by_zero():
    values, groups = _layout_rows()
    p = metrics.paired_cluster_bootstrap(np.stack([values, values]), np.stack([values, values]), groups, n_boot=300)
    assert p["diff"] == 0.0 and p["ci"] == [0.0, 0.0] and not p["excludes_0"]
    assert [s["ci"] for s in p["per_seed"]] == [[0.0, 0.0], [0.0, 0.0]]
    assert p["n_seeds"] == 2 and p["n_rows"] == groups.size and p["n_layouts"] == 10


def test_paired_constant_shift_is_that_shift_however_hard_the_layouts():
    values, groups = _layout_rows()
    p = metrics.paired_cluster_bootstrap(values + 0.25, values, groups, n_boot=300)
    assert p["diff"] == pytest.approx(0.25) and p["ci"] == pytest.approx([0.25, 0.25]) and p["excludes_0"]
    assert p["per_seed"][0]["ci"] == pytest.approx([0.25, 0.25]) and p["n_seeds"] == 1
    # unpaired, each mean's own interval is many times wider than the shift
    lo, hi = metrics.cluster_bootstrap_ci(values, groups, n_boot=300)
    assert hi - lo > 10 * 0.25
    assert metrics.paired_cluster_bootstrap(values - 0.25, values, groups, n_boot=300)["excludes_0"]


def test_paired_per_seed_interval_is_the_bootstrap_of_the_row_differences():
    values, groups = _layout_rows()
    rng = np.random.default_rng(5)
    other = values + rng.normal(0.1, 0.5, size=values.size)
    p = metrics.paired_cluster_bootstrap(other, values, groups, n_boot=400, seed=3)
    ci = metrics.cluster_bootstrap_ci(other - values, groups, n_boot=400, seed=3)
    assert p["per_seed"][0]["ci"] == pytest.approx(list(ci)) and p["ci"] == pytest.approx(list(ci))
    assert p["diff"] == pytest.approx(other.mean() - values.mean())


def test_paired_across_seeds_reflects_the_seed_spread():
    # seeds shift by 0, 0.2, 0.4 on every row: no layout spread, only the seeds'
    values, groups = _layout_rows()
    b = np.stack([values] * 3)
    a = b + np.array([[0.0], [0.2], [0.4]])
    p = metrics.paired_cluster_bootstrap(a, b, groups, n_boot=2000)
    assert p["diff"] == pytest.approx(0.2)
    assert [s["diff"] for s in p["per_seed"]] == pytest.approx([0.0, 0.2, 0.4])
    assert p["per_seed"][1]["ci"] == pytest.approx([0.2, 0.2]) and not p["per_seed"][0]["excludes_0"]
    lo, hi = p["ci"]
    assert 0.0 <= lo < 0.1 and 0.3 < hi <= 0.4  # the means of three seeds drawn with replacement
    assert not metrics.paired_cluster_bootstrap(a - 0.2, b, groups, n_boot=2000)["excludes_0"]


def test_paired_bad_input_and_one_layout():
    values, groups = _layout_rows()
    one = metrics.paired_cluster_bootstrap(values + 1.0, values, np.zeros(values.size, int))
    assert one["ci"] is None and not one["excludes_0"] and one["diff"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="same"):
        metrics.paired_cluster_bootstrap(values, values[:-1], groups[:-1])
    with pytest.raises(ValueError, match="groups"):
        metrics.paired_cluster_bootstrap(values, values, groups[:-1])
