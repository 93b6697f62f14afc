"""Known-answer and statistical tests of the sensor models (depth, RGB, keypoints)."""

from __future__ import annotations

import numpy as np
import pytest

from synthgaze.sensor import models
from synthgaze.sensor.models import (
    DEPTH_NOISE_MODELS,
    KINECT_RANGE_M,
    detect_keypoints,
    kinect_noise_std,
    simulate_depth,
    simulate_rgb,
)

GREY = np.full((120, 160, 3), 128, dtype=np.uint8)


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def flat(z: float, shape: tuple[int, int] = (120, 160)) -> np.ndarray:
    return np.full(shape, z, dtype=np.float32)


# ------------------------------------------------------------------------------- depth
def test_standard_normal_has_the_normal_statistics() -> None:
    g = rng(11)
    x = models.standard_normal(g, (400, 1000)).astype(np.float64)
    assert x.shape == (400, 1000)
    se = 1 / np.sqrt(x.size)
    assert abs(x.mean()) < 4 * se and abs(x.std() - 1) < 4 * se * np.sqrt(0.5)
    assert abs(np.mean(x**4) - 3.0) < 0.05  # kurtosis of a normal
    assert np.mean(np.abs(x) < 1) == pytest.approx(0.6827, abs=0.003)
    assert np.mean(np.abs(x) < 2) == pytest.approx(0.9545, abs=0.002)
    table = models._normal_table()
    assert table.shape == (models.NORMAL_LEVELS,) and np.all(np.diff(table) > 0)
    np.testing.assert_array_equal(table, -table[::-1])  # symmetric
    assert float(np.mean(table.astype(np.float64) ** 2)) == pytest.approx(1.0, abs=1e-6)
    assert 4.3 < table.max() < 4.35  # the tails are cut at the last bin's centre (p = 1 - 2**-17)


def test_standard_normal_draws_a_quarter_word_per_value() -> None:
    a, b = rng(12), rng(12)
    x = models.standard_normal(a, (7, 3))  # 21 values: 6 raw 64-bit words
    b.bit_generator.random_raw(6)
    assert a.bit_generator.state == b.bit_generator.state
    np.testing.assert_array_equal(x, models.standard_normal(rng(12), (7, 3)))
    assert x.dtype == np.float32


def test_none_is_an_exact_copy() -> None:
    d = np.linspace(0.1, 9.0, 120 * 160, dtype=np.float64).reshape(120, 160)
    d[5:9, 7:20] = np.nan
    out = simulate_depth(d, GREY, "none", rng())
    assert out.dtype == np.float32 and out.shape == d.shape
    np.testing.assert_array_equal(out, d.astype(np.float32))
    out[0, 0] = -1.0
    assert d[0, 0] == pytest.approx(0.1)  # a copy, not a view


def test_unknown_model_lists_the_valid_ones() -> None:
    with pytest.raises(ValueError, match="valid: none, kinect"):
        simulate_depth(flat(2.0), GREY, "realsense", rng())
    assert DEPTH_NOISE_MODELS == ("none", "kinect")


def test_the_model_table_drives_the_cli_and_the_config(monkeypatch: pytest.MonkeyPatch) -> None:
    # A model added to the table is accepted by --depth-noise, the configuration and
    # simulate_depth, and --help describes it; names not in the table are refused by all three.
    from gfie.errors import ConfigError
    from synthgaze import cli
    from synthgaze.run.settings import GeneratorConfig

    def flat_metre(depth: np.ndarray, rgb: np.ndarray, r: np.random.Generator) -> np.ndarray:
        return np.ones(depth.shape, dtype=np.float32)

    with pytest.raises(cli.UsageError, match="unknown depth noise model 'flat'; choose one of none, kinect"):
        cli.build_generate_parser().parse_args(["--n", "1", "--depth-noise", "flat"])
    with pytest.raises(ConfigError, match="unknown depth noise model 'flat'"):
        GeneratorConfig(n=1, depth_noise="flat").validate()
    monkeypatch.setitem(models.DEPTH_MODELS, "flat", models.DepthModel("every pixel 1 m away", flat_metre))
    parser = cli.build_generate_parser("generate.py")
    assert parser.parse_args(["--n", "1", "--depth-noise", "flat"]).depth_noise == "flat"
    assert "flat: every pixel 1 m away" in " ".join(parser.format_help().split())
    GeneratorConfig(n=1, depth_noise="flat").validate()
    np.testing.assert_array_equal(simulate_depth(flat(2.0), GREY, "flat", rng()), np.ones((120, 160)))


def test_the_docs_list_every_model() -> None:
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    assert f"`--depth-noise {{{','.join(DEPTH_NOISE_MODELS)}}}`" in readme


def test_shape_checks() -> None:
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        simulate_depth(np.zeros((4, 4, 1)), GREY, "kinect", rng())
    with pytest.raises(ValueError, match="matching depth"):
        simulate_depth(flat(2.0), GREY[:10], "kinect", rng())


def test_noise_std_grows_with_distance_as_specified() -> None:
    # Fronto-parallel planes (no edges, mid-grey): the error is the axial noise alone, with std
    # 0.5 mm + 1 mm per metre beyond 0.5 m.
    for z, expected in ((0.6, 0.0006), (1.0, 0.001), (2.0, 0.002), (3.5, 0.0035), (5.0, 0.005)):
        assert kinect_noise_std(np.array(z)) == pytest.approx(expected)
        out = simulate_depth(flat(z), GREY, "kinect", rng(int(z * 10)))
        err = out[2:-2, 2:-2] - z  # the image border counts as an edge neighbourhood of nothing
        assert np.isfinite(err).all()
        assert np.std(err) == pytest.approx(expected, rel=0.05)
        assert abs(np.mean(err)) < 4 * expected / np.sqrt(err.size)
    assert kinect_noise_std(np.array(0.3)) == pytest.approx(0.0005)


def test_out_of_range_is_nan() -> None:
    lo, hi = KINECT_RANGE_M
    assert (lo, hi) == (0.5, 5.46)
    assert np.isnan(simulate_depth(flat(0.3), GREY, "kinect", rng())).all()
    assert np.isnan(simulate_depth(flat(6.0), GREY, "kinect", rng())).all()
    assert np.isfinite(simulate_depth(flat(5.0), GREY, "kinect", rng())).mean() > 0.95


def test_depth_edges_become_holes_or_flying_pixels() -> None:
    d = flat(1.5)
    d[:, 80:] = 3.0
    out = simulate_depth(d, GREY, "kinect", rng(3))
    # The two columns beside the step are edge pixels (3x3 spread above 5 cm), give or take
    # the pixel shift: 80 % become holes, the rest a mix of the two depths.
    band = out[5:-5, 79:81]
    assert np.isnan(band).mean() == pytest.approx(models.KINECT_EDGE_DROP_PROB, abs=0.1)
    flying = out[5:-5, 77:83][np.isfinite(out[5:-5, 77:83])]
    assert flying.min() > 1.5 - 0.01 and flying.max() < 3.0 + 0.02
    assert np.any((flying > 1.6) & (flying < 2.9))  # some in between: flying pixels
    # Far from the step nothing is lost.
    assert np.isfinite(out[5:-5, 10:77]).all() and np.isfinite(out[5:-5, 83:150]).all()


def test_slanted_planes_are_not_edges() -> None:
    # A wall seen 67 to 79 degrees from its normal (z from 1 to 2 m) at 640 x 360 through
    # Kinect intrinsics: its depth changes by up to 3 cm per pixel, yet it is one smooth
    # surface, so nothing is lost.
    from gfie.camera import Intrinsics

    k = Intrinsics.kinect(640, 360)
    u = np.arange(640, dtype=np.float64)
    dx = (u - k.cx) / k.fx
    b = np.tan(np.deg2rad(75.0))
    z = 1.5 / (1.0 + b * dx)  # the plane z = 1.5 - b x
    z = np.where((z > 1.0) & (z < 2.0) & (1.0 + b * dx > 0), z, np.nan)
    depth = np.tile(z, (360, 1)).astype(np.float32)
    assert np.nanmax(np.abs(np.diff(depth[0]))) > 0.02  # steep: > 2 cm per pixel somewhere
    out = simulate_depth(depth, np.full((360, 640, 3), 128, np.uint8), "kinect", rng(9))
    inner = (np.isfinite(depth) & np.isfinite(np.roll(depth, 3, axis=1))
             & np.isfinite(np.roll(depth, -3, axis=1)))
    inner[:3] = inner[-3:] = False
    assert np.isnan(out[inner]).mean() < 0.002


def test_invalid_input_stays_invalid_and_grows_by_one_pixel() -> None:
    d = flat(2.0)
    d[50:60, 50:60] = np.nan
    out = simulate_depth(d, GREY, "kinect", rng(4))
    assert np.isnan(out[51:59, 51:59]).all()
    assert np.isfinite(out[:40]).all()


def test_dark_surfaces_drop_out() -> None:
    rgb = GREY.copy()
    rgb[:, :40] = 0  # black: always lost
    rgb[:, 40:80] = 14  # between the thresholds (8..20): about half lost
    rgb[:, 80:120] = 30  # dark but reflective enough: kept
    out = simulate_depth(flat(2.0), rgb, "kinect", rng(5))
    assert np.isnan(out[2:-2, 2:38]).all()
    frac = np.isnan(out[2:-2, 42:78]).mean()
    expected = (models.KINECT_DARK_LUMA - 14) / (models.KINECT_DARK_LUMA - models.KINECT_BLACK_LUMA)
    assert frac == pytest.approx(expected, abs=0.05)
    assert np.isfinite(out[2:-2, 82:158]).all()


def test_pixel_shift_moves_few_pixels_by_one() -> None:
    d = np.arange(200 * 300, dtype=np.float64).reshape(200, 300)
    out = models._pixel_shift(d, rng(6))
    moved = out != d
    p = 2 * 0.02275  # P(|N(0, 0.25)| > 0.5) per axis
    assert moved.mean() == pytest.approx(1 - (1 - p) ** 2, abs=0.01)
    r, c = np.nonzero(moved)
    src_r, src_c = np.divmod(out[moved].astype(np.int64), 300)
    assert np.all(np.abs(src_r - r) <= 1) and np.all(np.abs(src_c - c) <= 1)


def test_kinect_is_deterministic_per_generator() -> None:
    d = flat(2.0)
    d[:, 80:] = 3.0
    a = simulate_depth(d, GREY, "kinect", rng(7))
    b = simulate_depth(d, GREY, "kinect", rng(7))
    c = simulate_depth(d, GREY, "kinect", rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c, equal_nan=True)
    assert a.dtype == np.float32


# --------------------------------------------------------------------------------- rgb
def test_rgb_noise_level_and_mean() -> None:
    out = simulate_rgb(GREY, rng(1))
    assert out.dtype == np.uint8 and out.shape == GREY.shape
    diff = out.astype(np.float64) - 128.0
    # Luminance noise: the same value in all three channels; std between sqrt(0.5^2 + 0.04 * 128)
    # and sqrt(2^2 + 0.04 * 128).
    np.testing.assert_array_equal(diff[..., 0], diff[..., 1])
    assert np.sqrt(0.25 + 5.12) * 0.95 < diff.std() < np.sqrt(4.0 + 5.12) * 1.05
    assert abs(diff.mean()) < 0.1
    np.testing.assert_array_equal(simulate_rgb(GREY, rng(1)), out)
    assert not np.array_equal(simulate_rgb(GREY, rng(2)), out)


def test_rgb_saturates_and_rejects_bad_input() -> None:
    white = np.full((20, 20, 3), 255, dtype=np.uint8)
    out = simulate_rgb(white, rng(0))
    assert out.min() > 230
    with pytest.raises(ValueError, match="uint8"):
        simulate_rgb(white.astype(np.float32), rng(0))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        simulate_rgb(white[..., 0], rng(0))


def test_rgb_blur_is_occasional() -> None:
    img = np.zeros((16, 32, 3), dtype=np.uint8)
    img[:, 16:] = 255
    blurred = 0
    for seed in range(100):
        out = simulate_rgb(img, rng(seed)).astype(np.int64)
        # Across the edge, a blurred image has intermediate values well beyond noise.
        blurred += int(np.mean(out[:, 15]) > 20 or np.mean(out[:, 16]) < 235)
    assert 8 <= blurred <= 35  # probability 0.2


# --------------------------------------------------------------------------- keypoints
def _person(scale: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    r = np.random.default_rng(0)
    kp = np.column_stack([r.uniform(200, 400, 17), r.uniform(100, 300, 17)])
    vis = np.full(17, 2)
    return kp, vis


def test_keypoint_output_format_and_misses() -> None:
    kp, vis = _person()
    vis[13:] = 0
    kp[15] = (900.0, 50.0)  # outside a 640 x 480 image
    kp[16] = (np.nan, np.nan)
    out = detect_keypoints(kp, vis, 100.0, (640, 480), rng(0))
    assert out.shape == (17, 3)
    missed = np.isnan(out[:, 0])
    np.testing.assert_array_equal(np.isnan(out[:, 1]), missed)
    assert np.all(out[missed, 2] == 0.0)
    assert missed[16]  # a NaN input is always missed
    ok = ~missed
    assert np.all((out[ok, 2] >= 0.05) & (out[ok, 2] <= 1.0))
    assert np.all((out[ok, 0] >= 0) & (out[ok, 0] <= 639) & (out[ok, 1] >= 0) & (out[ok, 1] <= 479))
    np.testing.assert_array_equal(detect_keypoints(kp, vis, 100.0, (640, 480), rng(0)), out)


def test_keypoint_statistics() -> None:
    kp, _ = _person()
    vis = np.array([2, 2, 2, 2, 2, 2, 2, 1, 1, 1, 1, 2, 2, 0, 0, 0, 0])
    scale = 100.0
    errs, confs, miss = [], [], []
    g = rng(11)
    for _ in range(600):
        out = detect_keypoints(kp, vis, scale, (640, 480), g)
        errs.append(np.linalg.norm(out[:, :2] - kp, axis=1))
        confs.append(out[:, 2])
        miss.append(np.isnan(out[:, 0]))
    errs, confs, miss = np.array(errs), np.array(confs), np.array(miss)
    # Visible joints: radial error of a 2D Gaussian with std sigma * scale per axis, median
    # sigma * scale * sqrt(2 ln 2) (gross errors and swaps are rare).
    for j in (0, 5, 11):
        e = errs[~miss[:, j], j]
        expected = models.COCO_SIGMAS[j] * scale * np.sqrt(2 * np.log(2))
        assert np.median(e) == pytest.approx(expected, rel=0.2)
    vis_e = np.nanmedian(errs[:, vis == 2])
    occ_e = np.nanmedian(errs[:, vis == 1] / models.COCO_SIGMAS[vis == 1])
    assert occ_e > 2.0 * np.nanmedian(errs[:, vis == 2] / models.COCO_SIGMAS[vis == 2])
    assert vis_e > 0
    # Misses: rare when visible, common when occluded, the rule outside (tolerances ~4 sigma).
    assert miss[:, vis == 2].mean() == pytest.approx(0.02, abs=0.01)
    assert miss[:, vis == 1].mean() == pytest.approx(0.2, abs=0.04)
    assert miss[:, vis == 0].mean() == pytest.approx(0.9, abs=0.03)
    # Confidence: falls with visibility and with the error.
    c_vis, c_occ = confs[:, vis == 2][~miss[:, vis == 2]], confs[:, vis == 1][~miss[:, vis == 1]]
    assert c_vis.mean() > c_occ.mean() + 0.2
    e_v = errs[:, vis == 2][~miss[:, vis == 2]] / np.tile(models.COCO_SIGMAS[vis == 2], (600, 1))[
        ~miss[:, vis == 2]]
    assert np.corrcoef(e_v, c_vis)[0, 1] < -0.3


def test_left_right_swaps_are_occasional() -> None:
    kp = np.zeros((17, 2))
    kp[:, 1] = 240.0
    kp[:, 0] = 320.0
    kp[9], kp[10] = (200.0, 300.0), (440.0, 300.0)  # wrists far apart
    vis = np.full(17, 2)
    swaps = 0
    g = rng(5)
    for _ in range(2000):
        out = detect_keypoints(kp, vis, 100.0, (640, 480), g)
        if np.isfinite(out[9, 0]) and np.isfinite(out[10, 0]):
            swaps += int(out[9, 0] > 320 and out[10, 0] < 320)
    assert 10 <= swaps <= 60  # probability 0.015 per pair when both are visible


def test_keypoint_bad_input() -> None:
    kp, vis = _person()
    with pytest.raises(ValueError, match=r"\(17, 2\)"):
        detect_keypoints(kp[:13], vis, 100.0, (640, 480), rng())
    with pytest.raises(ValueError, match=r"\(17,\)"):
        detect_keypoints(kp, vis[:13], 100.0, (640, 480), rng())
    with pytest.raises(ValueError, match="0, 1 or 2"):
        detect_keypoints(kp, np.full(17, 3), 100.0, (640, 480), rng())
    with pytest.raises(ValueError, match="person_scale"):
        detect_keypoints(kp, vis, 0.0, (640, 480), rng())
