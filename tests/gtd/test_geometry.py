"""Unprojection, field-of-view maps and pose normalisation: analytic known answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gfie.camera import Intrinsics, project
from gtd.geometry import fov_maps, normalize_pose, unproject_depth

torch.set_num_threads(1)

K = Intrinsics.kinect(160, 90)


def _k_tensor(b: int = 1) -> torch.Tensor:
    return torch.tensor([[K.fx, K.fy, K.cx, K.cy]] * b, dtype=torch.float64)


def _size(b: int = 1) -> torch.Tensor:
    return torch.tensor([[K.width, K.height]] * b)


def test_unproject_round_trip_with_project() -> None:
    rng = np.random.default_rng(0)
    depth = torch.from_numpy(rng.uniform(0.5, 6.0, size=(2, 1, K.height, K.width)))
    pts = unproject_depth(depth, _k_tensor(2), _size(2))  # (2, 3, H, W)
    assert pts.shape == (2, 3, K.height, K.width)
    xyz = pts.permute(0, 2, 3, 1).numpy()  # (2, H, W, 3)
    uv = project(xyz, K)
    cols, rows = np.meshgrid(np.arange(K.width), np.arange(K.height))
    np.testing.assert_allclose(uv[..., 0], np.broadcast_to(cols, uv.shape[:-1]), atol=1e-9)
    np.testing.assert_allclose(uv[..., 1], np.broadcast_to(rows, uv.shape[:-1]), atol=1e-9)
    np.testing.assert_allclose(xyz[..., 2], depth[:, 0].numpy())


def test_unproject_resized_grid_scales_like_gfie() -> None:
    # A 9 x 16 grid over the 90 x 160 image: cell (y, x) sits at pixel (10 x, 10 y), no +0.5.
    depth = torch.full((1, 1, 9, 16), 2.0, dtype=torch.float64)
    pts = unproject_depth(depth, _k_tensor(), _size())
    y, x = 4, 11
    expected = np.array([(10 * x - K.cx) / K.fx * 2.0, (10 * y - K.cy) / K.fy * 2.0, 2.0])
    np.testing.assert_allclose(pts[0, :, y, x].numpy(), expected, atol=1e-12)


def test_unproject_shape_errors() -> None:
    with pytest.raises(ValueError, match=r"depth must have shape \(\*, 1, \*, \*\)"):
        unproject_depth(torch.ones(1, 2, 4, 4), _k_tensor(), _size())
    with pytest.raises(ValueError, match="intrinsics"):
        unproject_depth(torch.ones(2, 1, 4, 4), _k_tensor(1), _size(2))
    with pytest.raises(ValueError, match="full_size"):
        unproject_depth(torch.ones(1, 1, 4, 4), _k_tensor(), torch.ones(1, 3))


def test_fov_maps_peak_along_gaze() -> None:
    depth = torch.full((1, 1, K.height, K.width), 3.0, dtype=torch.float64)
    eye = torch.tensor([[0.2, -0.1, 1.0]], dtype=torch.float64)
    target_px = (113, 27)  # (u, v)
    target = torch.tensor([[(113 - K.cx) / K.fx * 3.0, (27 - K.cy) / K.fy * 3.0, 3.0]], dtype=torch.float64)
    gaze = (target - eye) * 7.0  # unnormalised on purpose
    maps = fov_maps(depth, eye, gaze, _k_tensor(), _size())
    assert maps.shape == (1, 2, K.height, K.width)
    v, v3 = maps[0, 0], maps[0, 1]
    row, col = np.unravel_index(int(torch.argmax(v)), v.shape)
    assert (col, row) == target_px
    assert float(v[row, col]) == pytest.approx(1.0, abs=1e-12)
    assert float(v.min()) >= 0.0 and float(v.max()) <= 1.0 + 1e-12
    torch.testing.assert_close(v3, v**3)


def test_fov_maps_relu_and_invalid_depth_masked() -> None:
    depth = torch.full((1, 1, 6, 8), 2.0)
    depth[0, 0, 0, 0] = 0.0
    depth[0, 0, 1, 1] = float("nan")
    eye = torch.tensor([[0.0, 0.0, 1.0]])
    away = fov_maps(depth, eye, torch.tensor([[0.0, 0.0, -1.0]]), _k_tensor().float(), _size())
    # The eye at z = 1 looks back at the camera: every scene point (z = 2) lies behind the gaze
    # and scores 0; the invalid pixels (which GFIE would unproject to the camera origin,
    # straight along this gaze) score 0 too.
    assert torch.isfinite(away).all() and float(away.max()) == 0.0
    towards = fov_maps(depth, eye, torch.tensor([[0.0, 0.0, 1.0]]), _k_tensor().float(), _size())
    assert float(towards[0, 0, 0, 0]) == 0.0 and float(towards[0, 0, 1, 1]) == 0.0
    assert float(towards[0, 0, 3, 4]) > 0.9


def test_fov_maps_gradient_flows_to_gaze() -> None:
    depth = torch.rand(2, 1, 12, 16, generator=torch.Generator().manual_seed(0)) * 3 + 1
    eye = torch.tensor([[0.1, 0.0, 0.5], [-0.2, 0.1, 0.8]])
    gaze = torch.tensor([[0.1, 0.2, 1.0], [-0.3, 0.1, 1.0]], requires_grad=True)
    maps = fov_maps(depth, eye, gaze, _k_tensor(2).float(), _size(2))
    maps.sum().backward()
    assert gaze.grad is not None and torch.isfinite(gaze.grad).all() and gaze.grad.abs().sum() > 0


def test_fov_maps_bad_input() -> None:
    with pytest.raises(ValueError, match="gaze"):
        fov_maps(torch.ones(1, 1, 4, 4), torch.zeros(1, 3), torch.zeros(1, 2), _k_tensor(), _size())
    with pytest.raises(ValueError, match="alpha"):
        fov_maps(torch.ones(1, 1, 4, 4), torch.zeros(1, 3), torch.ones(1, 3), _k_tensor(), _size(), alpha=0.5)


def _skeleton() -> np.ndarray:
    """A frontal upright COCO-17 skeleton in pixels, conf 0.9 everywhere."""
    uv = np.array([
        [100, 40], [95, 35], [105, 35], [90, 38], [110, 38],  # nose, eyes, ears
        [80, 70], [120, 70],  # shoulders -> neck (100, 70)
        [75, 100], [125, 100], [72, 130], [128, 130],  # elbows, wrists
        [88, 150], [112, 150],  # hips -> hip (100, 150): neck-hip 80 px
        [88, 200], [112, 200], [88, 250], [112, 250],
    ], dtype=np.float64)
    return np.concatenate([uv, np.full((17, 1), 0.9)], axis=1)


def test_normalize_pose_neck_origin_unit_torso() -> None:
    out, valid = normalize_pose(_skeleton())
    assert out.shape == (13, 2) and out.dtype == np.float32 and valid.all()
    neck = (out[5] + out[6]) / 2
    hip = (out[11] + out[12]) / 2
    np.testing.assert_allclose(neck, [0, 0], atol=1e-6)
    assert np.linalg.norm(hip - neck) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(out[0], [0.0, -30 / 80], atol=1e-6)
    full, valid_full = normalize_pose(_skeleton(), joints="full")
    assert full.shape == (17, 2) and valid_full.all()
    np.testing.assert_allclose(full[:13], out)


def test_normalize_pose_translation_scale_invariant_and_batched() -> None:
    kp = _skeleton()
    moved = kp.copy()
    moved[:, :2] = kp[:, :2] * 3.7 + np.array([500.0, -20.0])
    batch = np.stack([kp, moved])[None]  # (1, 2, 17, 3)
    out, valid = normalize_pose(batch)
    assert out.shape == (1, 2, 13, 2) and valid.shape == (1, 2, 13)
    np.testing.assert_allclose(out[0, 0], out[0, 1], atol=1e-5)


def test_normalize_pose_missing_joints() -> None:
    kp = _skeleton()
    kp[9] = [np.nan, np.nan, 0.0]  # missed joint, as synthgaze writes it
    kp[10, 2] = 0.0  # zero confidence
    kp[7, 2] = np.nan  # NaN confidence
    out, valid = normalize_pose(kp)
    assert not valid[[7, 9, 10]].any() and valid[[0, 5, 6, 11, 12]].all()
    np.testing.assert_array_equal(out[[7, 9, 10]], 0.0)
    ref, _ = normalize_pose(_skeleton())
    np.testing.assert_allclose(out[valid], ref[valid], atol=1e-6)


def test_normalize_pose_one_shoulder_one_hip() -> None:
    kp = _skeleton()
    kp[6, 2] = 0.0  # right shoulder missing -> anchor is the left shoulder (80, 70)
    kp[12, 2] = 0.0  # right hip missing -> hip is the left hip (88, 150)
    out, valid = normalize_pose(kp)
    np.testing.assert_allclose(out[5], [0, 0], atol=1e-6)
    assert np.linalg.norm(out[11]) == pytest.approx(1.0, abs=1e-6)
    assert np.isfinite(out).all() and not valid[[6, 12]].any()


def test_normalize_pose_no_hips_uses_shoulder_width() -> None:
    kp = _skeleton()
    kp[11:, 2] = 0.0
    out, _ = normalize_pose(kp)
    # scale = shoulder width 40 px / 0.7
    np.testing.assert_allclose(out[6], [40 / (40 / 0.7) / 2, 0.0], atol=1e-6)


def test_normalize_pose_degenerate_never_nan() -> None:
    kp = _skeleton()
    collapsed = kp.copy()
    collapsed[:, :2] = [50.0, 50.0]  # every joint at one point
    torso_zero = kp.copy()
    torso_zero[[11, 12], :2] = kp[[5, 6], :2]  # hips on the shoulders: neck-hip = 0
    no_shoulders = kp.copy()
    no_shoulders[[5, 6], 2] = 0.0
    single = np.zeros((17, 3))
    single[0] = [10.0, 10.0, 1.0]
    nothing = np.full((17, 3), np.nan)
    out, valid = normalize_pose(np.stack([collapsed, torso_zero, no_shoulders, single, nothing]))
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out[0], 0.0)
    assert valid[0].all()
    # torso 0 -> shoulder-width fall-back: shoulders at -/+ 0.35
    np.testing.assert_allclose(out[1, 6], [0.35, 0.0], atol=1e-6)
    # no shoulders -> anchor at the centroid of valid joints
    np.testing.assert_allclose(out[2][valid[2]].mean(axis=0), [0, 0], atol=1e-6)
    np.testing.assert_array_equal(out[3], 0.0)
    assert valid[3].sum() == 1
    np.testing.assert_array_equal(out[4], 0.0)
    assert not valid[4].any()


def test_normalize_pose_torch_and_errors() -> None:
    kp = torch.from_numpy(_skeleton()).float()
    out, valid = normalize_pose(kp)
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32 and valid.dtype == torch.bool
    np.testing.assert_allclose(out.numpy(), normalize_pose(_skeleton())[0], atol=1e-5)
    with pytest.raises(ValueError, match=r"\(\.\.\., 17, 3\)"):
        normalize_pose(np.zeros((13, 3)))
    with pytest.raises(ValueError, match="joints"):
        normalize_pose(_skeleton(), joints="lower")
