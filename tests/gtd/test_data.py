"""Known-answer tests of gtd.data / gtd.transforms on hand-built GFIE-layout folders."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from gfie.annotations import read_annotations
from gfie.errors import DatasetError
from gtd import transforms as T
from gtd.data import DataConfig, GFIEDataset, make_loader
from gtd.geometry import normalize_pose

torch.set_num_threads(1)

K = np.array([60.0, 60.0, 47.5, 31.5])  # fx, fy, cx, cy of the 96x64 frames
W, H = 96, 64


def project(xyz: np.ndarray, k: np.ndarray) -> np.ndarray:
    return np.array([k[0] * xyz[0] / xyz[2] + k[2], k[1] * xyz[1] / xyz[2] + k[3]])


def person(eye: tuple, target: tuple, k: np.ndarray, half: tuple = (7.0, 8.0),
           rng: np.random.Generator | None = None) -> dict:
    eye, target = np.array(eye), np.array(target)
    e_uv, t_uv = project(eye, k), project(target, k)
    box = [e_uv[0] - half[0], e_uv[1] - half[1], e_uv[0] + half[0], e_uv[1] + half[1]]
    rng = rng or np.random.default_rng(0)
    kp = np.column_stack([rng.uniform(5, W - 5, 17), rng.uniform(5, H - 5, 17), rng.uniform(0.3, 1, 17)])
    kp_list = kp.tolist()
    kp_list[9] = [None, None, 0.0]  # a missed joint (left wrist)
    exact = np.column_stack([kp[:, :2], np.full(17, 2.0)]).tolist()
    return {"eye_xyz": eye, "target_xyz": target, "eye_uv": e_uv, "target_uv": t_uv, "head_box": box,
            "kp_detected": kp_list, "kp_exact": exact}


def textured(w: int, h: int, seed: int) -> np.ndarray:
    """Smooth colour gradients (survive JPEG) with a fine checkerboard 'face' texture on top."""
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([40 + 150 * x / w, 60 + 120 * y / h, 200 - 100 * (x + y) / (w + h)], -1)
    rng = np.random.default_rng(seed)
    img += rng.normal(0, 2, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)  # (h, w, 3) RGB


def write_dataset(root: Path, frames: list[list[dict]], *, size=(W, H), k=K, depth_format="npy",
                  extras=True, frame_intrinsics=None, split="train", columns=None, extra_column=True,
                  face=True, quality=100) -> dict:
    """Write a GFIE-layout folder. frames: per frame, a list of persons (see `person`).
    Returns the arrays written (for known answers)."""
    w, h = size
    np.save(root / "CameraKinect.npy", np.asarray(k, dtype=np.float64))
    cols = columns or ["notes", "gaze_Z", "frame_id", "eye_u", "h_x_min", "gaze_u", "scene_id", "eye_v",
                       "h_y_min", "person_index", "eye_X", "h_x_max", "eye_Y", "h_y_max", "eye_Z",
                       "gaze_v", "gaze_X", "gaze_Y"]
    if not extra_column:
        cols = [c for c in cols if c != "notes"]
    lines = [",".join(cols)]
    written = {"rgb": [], "depth": []}
    for f, persons in enumerate(frames):
        scene = 3 + f // 2  # two frames per scene, scene numbers not padded
        frame = f % 2
        for kind in ("rgb", "depth", "extras"):
            (root / kind / split / f"scene{scene}").mkdir(parents=True, exist_ok=True)
        rgb = textured(w, h, f)
        if face:
            for p in persons:  # high-frequency checkerboard inside each head box
                x0, y0, x1, y1 = (round(v) for v in p["head_box"])
                yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
                rgb[y0:y1 + 1, x0:x1 + 1] = np.where(((xx + yy) % 2 == 0)[..., None], 230, 20)
        stem = f"{frame:04d}"
        cv2.imwrite(str(root / "rgb" / split / f"scene{scene}" / f"{stem}.jpg"), rgb[..., ::-1],
                    [cv2.IMWRITE_JPEG_QUALITY, quality])
        yy, xx = np.mgrid[0:h, 0:w]
        depth = (2.0 + 0.01 * xx + 0.02 * yy).astype(np.float32)
        depth[2:5, 3:7] = np.nan  # an invalid patch
        if depth_format == "npy":
            np.save(root / "depth" / split / f"scene{scene}" / f"{stem}.npy", depth)
        else:
            mm = np.nan_to_num(np.round(depth * 1000), nan=0).astype(np.uint16)
            cv2.imwrite(str(root / "depth" / split / f"scene{scene}" / f"{stem}.png"), mm)
            depth = np.where(mm == 0, np.nan, mm.astype(np.float32) / 1000)
        written["rgb"].append(rgb)
        written["depth"].append(depth)
        if extras:
            js = {"format_version": 1, "image_size": [w, h],
                  "persons": [{"person_index": j, "keypoints_2d_detected": p["kp_detected"],
                               "keypoints_2d": p["kp_exact"]} for j, p in enumerate(persons)]}
            if frame_intrinsics is not None:
                js["intrinsics"] = list(frame_intrinsics)
            (root / "extras" / split / f"scene{scene}" / f"{stem}.json").write_text(json.dumps(js))
        for j, p in enumerate(persons):
            vals = {"notes": "hello", "scene_id": scene, "frame_id": frame, "person_index": j,
                    "h_x_min": p["head_box"][0], "h_y_min": p["head_box"][1], "h_x_max": p["head_box"][2],
                    "h_y_max": p["head_box"][3], "eye_u": p["eye_uv"][0], "eye_v": p["eye_uv"][1],
                    "eye_X": p["eye_xyz"][0], "eye_Y": p["eye_xyz"][1], "eye_Z": p["eye_xyz"][2],
                    "gaze_u": p["target_uv"][0], "gaze_v": p["target_uv"][1], "gaze_X": p["target_xyz"][0],
                    "gaze_Y": p["target_xyz"][1], "gaze_Z": p["target_xyz"][2]}
            lines.append(",".join(repr(float(vals[c])) if not isinstance(vals[c], str) else vals[c]
                                  for c in cols))
    (root / f"{split}_annotation.txt").write_text("\n".join(lines) + "\n")
    return written


P0 = {"eye": (-0.3, -0.2, 2.0), "target": (0.5, 0.3, 2.5)}
P1 = {"eye": (0.6, -0.25, 3.0), "target": (-0.4, 0.2, 2.2)}


@pytest.fixture()
def gfie(tmp_path: Path) -> tuple[Path, list[list[dict]], dict]:
    frames = [[person(**P0, k=K), person(**P1, k=K, half=(5.0, 6.0))], [person(**P1, k=K)]]
    written = write_dataset(tmp_path, frames)
    return tmp_path, frames, written


def cfg(**kw) -> DataConfig:
    base = {"image_size": 32, "heatmap_size": 16, "head_crop_size": None, "keypoints": "detected"}
    base.update(kw)
    return DataConfig(**base)


# ---------------------------------------------------------------------------------------


def test_round_trip_labels_by_column_name(gfie):
    root, frames, _ = gfie
    ds = GFIEDataset(root, "train", cfg(), train=False)
    assert len(ds) == 3
    flat = [p for fr in frames for p in fr]
    for i, p in enumerate(flat):
        s = ds[i]
        np.testing.assert_allclose(s["eye_xyz"], p["eye_xyz"], rtol=1e-6)
        np.testing.assert_allclose(s["target_xyz"], p["target_xyz"], rtol=1e-6)
        np.testing.assert_allclose(s["eye_uv"], p["eye_uv"] / [W, H], rtol=1e-6)
        np.testing.assert_allclose(s["target_uv"], p["target_uv"] / [W, H], rtol=1e-6)
        np.testing.assert_allclose(s["head_box"], np.array(p["head_box"]) / [W, H, W, H], rtol=1e-6)
        g = p["target_xyz"] - p["eye_xyz"]
        np.testing.assert_allclose(s["gaze_vec"], g / np.linalg.norm(g), rtol=1e-6)
        np.testing.assert_allclose(s["intrinsics"], K)
        np.testing.assert_array_equal(s["full_size"], [W, H])
        assert s["index"].dtype == torch.int64 and int(s["index"]) == i
        assert s["image"].shape == (3, 32, 32) and s["depth"].shape == (1, 32, 32)
        assert s["heatmap"].shape == (1, 16, 16) and s["keypoints"].shape == (13, 2)
        assert s["keypoints_valid"].dtype == torch.bool
        kp = np.array([[np.nan if v is None else v for v in j] for j in p["kp_detected"]])
        want_kp, want_valid = normalize_pose(kp, "upper")
        np.testing.assert_allclose(s["keypoints"], want_kp, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(s["keypoints_valid"], want_valid)
        assert not bool(s["keypoints_valid"][9])
    # the person_index column picks the person of the extras; the unknown column is kept
    assert ds.rows[1]["person_index"] == 1 and ds.rows[1]["notes"] == "hello"
    ev = ds.load_eval(1)
    assert (ev["scene_id"], ev["frame_id"], ev["person_index"]) == (3, 0, 1)
    assert ev["image_size"] == (H, W) and ev["depth"].shape == (H, W)


def test_image_and_depth_exact_when_sizes_match(tmp_path):
    k = np.array([40.0, 40.0, 31.5, 31.5])
    p = person(**P0, k=k)
    written = write_dataset(tmp_path, [[p]], size=(64, 64), k=k, face=False)
    ds = GFIEDataset(tmp_path, "train", cfg(image_size=64, blur_head=False), train=False)
    s = ds[0]
    img = s["image"].numpy().transpose(1, 2, 0) * T.IMAGENET_STD + T.IMAGENET_MEAN
    assert np.abs(img * 255 - written["rgb"][0]).mean() < 2.0  # JPEG quality 100
    want = np.nan_to_num(written["depth"][0], nan=0.0)
    np.testing.assert_array_equal(s["depth"][0].numpy(), want)
    assert (s["depth"][0, 2:5, 3:7] == 0).all()
    ev = ds.load_eval(0)
    np.testing.assert_array_equal(ev["depth"], want)
    # head mask: exactly the box's pixels
    c0, r0 = int(np.floor(p["head_box"][0])), int(np.floor(p["head_box"][1]))
    c1, r1 = int(np.ceil(p["head_box"][2])), int(np.ceil(p["head_box"][3]))
    m = np.zeros((64, 64))
    m[r0:r1, c0:c1] = 1
    np.testing.assert_array_equal(s["head_mask"][0].numpy(), m)


def test_nan_depth_is_zero_and_does_not_spread():
    d = np.full((40, 60), 2.5, dtype=np.float32)
    d[10:18, 20:30] = np.nan
    d[30, 5] = -1.0  # invalid too
    out = T.resize_depth(d, 20)
    assert out.dtype == np.float32 and np.isfinite(out).all()
    ok = out > 0
    np.testing.assert_allclose(out[ok], 2.5, rtol=1e-5)  # no value blended with the holes
    assert (~ok).sum() > 0  # the middle of the 8x10 hole has no valid tap
    assert ok.mean() > 0.9  # holes do not swallow the map
    # output pixels far from the holes are valid
    assert ok[0:2, :].all() and ok[:, -3:].all()
    # upsampling works the same way
    up = T.resize_depth(d, 90)
    np.testing.assert_allclose(up[up > 0], 2.5, rtol=1e-5)


def test_speckled_full_hd_depth_survives_the_resize():
    """Real ToF depth is speckled: 1-2 % isolated invalid pixels must not cost valid output."""
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:1080, 0:1920].astype(np.float32)
    clean = (1.5 + xx / 1920 + 0.5 * yy / 1080).astype(np.float32)  # a tilted plane, 1.5-3 m
    ref = T.resize_depth(clean, 224)
    for frac in (0.01, 0.02):
        d = clean.copy()
        d[rng.random(d.shape) < frac] = np.nan
        out = T.resize_depth(d, 224)
        assert (out > 0).mean() == 1.0  # no output pixel lost (it would be 15-28 % if any hole killed it)
        # a convex combination of neighbours of a smooth plane: within a pixel step of the clean value
        assert np.abs(out - ref).max() < 0.01
        lo, hi = np.nanmin(d), np.nanmax(d)
        assert out.min() >= lo - 1e-6 and out.max() <= hi + 1e-6
    # a depth edge next to a hole: the value stays one of the two surfaces' range, never between 0 and them
    d = np.full((8, 8), 2.0, dtype=np.float32)
    d[:, 4:] = 4.0
    d[3, 3] = np.nan
    out = T.resize_depth(d, 3)
    assert ((out >= 2.0 - 1e-5) & (out <= 4.0 + 1e-5)).all()


def test_resize_depth_matches_opencv_bicubic():
    rng = np.random.default_rng(1)
    for h, w, s in ((40, 60, 20), (64, 96, 32), (48, 32, 90), (360, 640, 112)):
        d = (1.0 + 3.0 * rng.random((h, w))).astype(np.float32)
        want = cv2.resize(d, (s, s), interpolation=cv2.INTER_CUBIC)
        np.testing.assert_allclose(T.resize_depth(d, s), np.maximum(want, 0), rtol=0, atol=2e-6)


def test_png16_depth(tmp_path):
    written = write_dataset(tmp_path, [[person(**P0, k=K)]], depth_format="png16")
    ds = GFIEDataset(tmp_path, "train", cfg(image_size=32), train=False)
    ev = ds.load_eval(0)
    want = np.nan_to_num(written["depth"][0], nan=0.0)
    np.testing.assert_allclose(ev["depth"], want, atol=1e-6)
    assert ev["depth"][3, 4] == 0 and abs(ev["depth"][10, 10] - 2.3) < 1e-3
    s = ds[0]
    assert s["depth"].shape == (1, 32, 32) and float(s["depth"].max()) > 2.0


def test_intrinsics_from_camera_file_and_per_frame_extras(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    k2 = np.array([61.0, 59.0, 46.0, 30.0])
    write_dataset(a, [[person(**P0, k=K)]], extras=False)
    write_dataset(b, [[person(**P0, k=k2)]], frame_intrinsics=k2)
    da = GFIEDataset(a, "train", cfg(keypoints=None), train=False)
    db = GFIEDataset(b, "train", cfg(), train=False)
    np.testing.assert_allclose(da[0]["intrinsics"], K)
    np.testing.assert_allclose(da.load_eval(0)["intrinsics"], K)
    np.testing.assert_allclose(db[0]["intrinsics"], k2)  # the frame's own, not CameraKinect.npy
    assert "keypoints" not in da[0]


def test_flip_keeps_labels_consistent(gfie):
    root, _, _ = gfie
    ds = GFIEDataset(root, "train", cfg(blur_head=False, joints="full"),
                     train=False)
    a = ds.sample(0)
    b = ds.sample(0, augmentation=T.Augmentation(flip=True))
    size = b["full_size"].numpy().astype(np.float64)
    k = b["intrinsics"].numpy().astype(np.float64)
    np.testing.assert_allclose(k[2], W - 1 - K[2])
    for xyz, uv in (("eye_xyz", "eye_uv"), ("target_xyz", "target_uv")):
        np.testing.assert_allclose(project(b[xyz].numpy().astype(np.float64), k) / size, b[uv], atol=1e-6)
        np.testing.assert_allclose(b[xyz], a[xyz] * torch.tensor([-1.0, 1, 1]))
    np.testing.assert_allclose(b["eye_uv"][0], (W - 1 - a["eye_uv"][0] * W) / W, atol=1e-6)
    np.testing.assert_allclose(b["gaze_vec"], a["gaze_vec"] * torch.tensor([-1.0, 1, 1]), atol=1e-7)
    # key points: mirrored and left/right swapped (left_eye of the flip = mirrored right_eye)
    perm = list(T.COCO17_FLIP)
    np.testing.assert_allclose(b["keypoints"], a["keypoints"][perm] * torch.tensor([-1.0, 1.0]), atol=1e-5)
    np.testing.assert_array_equal(b["keypoints_valid"], a["keypoints_valid"][perm])
    assert not bool(b["keypoints_valid"][10])  # the missed left wrist is now the right wrist
    # pixels mirror exactly
    np.testing.assert_array_equal(b["depth"].numpy(), a["depth"].numpy()[..., ::-1])
    np.testing.assert_allclose(b["image"].numpy(), a["image"].numpy()[..., ::-1], atol=1e-6)
    np.testing.assert_array_equal(b["heatmap"].numpy().argmax(), np.argmax(
        T.gaussian_heatmap(b["target_uv"].numpy(), 16, ds.config.sigma)))
    # the head box mirrored
    hb = a["head_box"].numpy() * [W, H, W, H]
    want_box = [W - 1 - hb[2], hb[1], W - 1 - hb[0], hb[3]]
    np.testing.assert_allclose(b["head_box"].numpy() * [W, H, W, H], want_box, atol=1e-4)


def test_flip_twice_is_identity(gfie):
    root, _, _ = gfie
    ds = GFIEDataset(root, "train", cfg(), train=False)
    g = ds.geometry(0)
    gg = T.flip_geometry(T.flip_geometry(g))
    for name in ("intrinsics", "head_box", "eye_uv", "target_uv", "eye_xyz", "target_xyz", "other_boxes"):
        np.testing.assert_allclose(getattr(gg, name), getattr(g, name), rtol=0, atol=1e-12)
    np.testing.assert_allclose(gg.keypoints, g.keypoints, rtol=0, atol=1e-12)
    assert not np.array_equal(T.flip_geometry(g).eye_uv, g.eye_uv)


def test_crop_keeps_projection_and_content(gfie):
    root, _, written = gfie
    ds = GFIEDataset(root, "train", cfg(image_size=40, blur_head=False), train=False)
    crop = (20, 10, 60, 50)  # 40 x 40
    for flip in (False, True):
        s = ds.sample(0, augmentation=T.Augmentation(crop=crop, flip=flip))
        k = s["intrinsics"].numpy().astype(np.float64)
        np.testing.assert_array_equal(s["full_size"], [40, 40])
        want_cx = K[2] - 20 if not flip else 40 - 1 - (K[2] - 20)
        np.testing.assert_allclose(k[2:], [want_cx, K[3] - 10])
        for xyz, uv in (("eye_xyz", "eye_uv"), ("target_xyz", "target_uv")):
            np.testing.assert_allclose(project(s[xyz].numpy().astype(np.float64), k) / 40, s[uv], atol=1e-6)
        want = np.nan_to_num(written["depth"][0][10:50, 20:60], nan=0.0)
        got = s["depth"][0].numpy()
        np.testing.assert_array_equal(got[:, ::-1] if flip else got, want)  # S == crop: no resampling


def test_random_crops_keep_head_and_target_inside(gfie):
    root, _, _ = gfie
    ds = GFIEDataset(root, "train", cfg(aug_prob=1.0), train=True)
    seen_crops = set()
    for e in range(30):
        ds.set_epoch(e)
        for i in range(len(ds)):
            g0 = ds.geometry(i)
            aug = T.sample_augmentation(ds.rng(i), g0, prob=1.0)
            seen_crops.add(aug.crop)
            g = T.apply_geometry(g0, aug)
            w, h = g.size
            box = g.head_box
            assert 0 <= box[0] <= box[2] <= w - 1 and 0 <= box[1] <= box[3] <= h - 1
            assert 0 <= g.target_uv[0] < w and 0 <= g.target_uv[1] < h
            assert 0 <= g.eye_uv[0] < w and 0 <= g.eye_uv[1] < h
            np.testing.assert_allclose(project(g.target_xyz, g.intrinsics), g.target_uv, atol=1e-9)
            s = ds[i]
            assert (s["head_box"] >= 0).all() and (s["head_box"] <= 1).all()
            assert (s["target_uv"] >= 0).all() and (s["target_uv"] < 1).all()
    assert len(seen_crops) > 20  # the crops do vary


def test_head_blur_only_inside_head_boxes(gfie):
    root, _, _ = gfie
    sharp = GFIEDataset(root, "train", cfg(image_size=64, blur_head=False, head_crop_size=24), train=False)
    blur = GFIEDataset(root, "train", cfg(image_size=64, blur_head=True, head_crop_size=24), train=False)
    a, b = sharp[0], blur[0]
    diff = (a["image"] - b["image"]).abs().sum(0).numpy()  # (S, S)
    m0 = a["head_mask"][0].numpy() > 0
    m1 = sharp[1]["head_mask"][0].numpy() > 0  # the frame's other person is blurred too
    inside = m0 | m1
    assert diff[~inside].max() == 0
    assert diff[m0].mean() > 1.0 and diff[m1].mean() > 1.0
    # the checkerboard face is gone: high-frequency energy inside the box drops by > 90%
    lap_a = np.abs(cv2.Laplacian(a["image"].numpy().transpose(1, 2, 0), cv2.CV_32F)).sum(-1)
    lap_b = np.abs(cv2.Laplacian(b["image"].numpy().transpose(1, 2, 0), cv2.CV_32F)).sum(-1)
    core = np.zeros_like(m0)
    r, c = np.nonzero(m0)
    core[r.min() + 2:r.max() - 1, c.min() + 2:c.max() - 1] = True
    assert lap_b[core].mean() < 0.1 * lap_a[core].mean()
    # the head crop of the face baseline is never blurred
    np.testing.assert_array_equal(a["head_crop"].numpy(), b["head_crop"].numpy())


def test_blur_boxes_unit():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (50, 50, 3), dtype=np.uint8)
    before = img.copy()
    T.blur_boxes(img, np.array([[0.2, 0.3, 0.5, 0.7]]))
    changed = np.any(img != before, axis=-1)
    r, c = np.nonzero(changed)
    assert r.min() >= 15 and r.max() < 35 and c.min() >= 10 and c.max() < 25
    assert changed[15:35, 10:25].mean() > 0.9


def test_head_crop_is_the_expanded_box(tmp_path):
    k = np.array([40.0, 40.0, 31.5, 31.5])
    p = person(**P0, k=k, half=(10.0, 10.0))
    written = write_dataset(tmp_path, [[p]], size=(64, 64), k=k, face=False)
    ds = GFIEDataset(tmp_path, "train", cfg(image_size=64, head_crop_size=22, keypoints=None), train=False)
    hc = ds[0]["head_crop"].numpy().transpose(1, 2, 0) * T.IMAGENET_STD + T.IMAGENET_MEAN
    x0, y0, x1, _ = T.head_crop_box(np.array(p["head_box"]))
    np.testing.assert_allclose(x1 - x0, 22.0)  # 20 px box grown by 10%
    # a 22 px box -> a 22 px crop: output pixel j samples x0 + j + 0.5, an integer pixel here
    c0, r0 = int(x0 + 0.5), int(y0 + 0.5)
    want = written["rgb"][0][r0:r0 + 22, c0:c0 + 22]
    assert np.abs(hc * 255 - want).mean() < 2.0


def test_missing_keypoints_error_says_how_to_make_them(tmp_path):
    write_dataset(tmp_path, [[person(**P0, k=K)]], extras=False)
    with pytest.raises(DatasetError, match="pose estimator.*keypoints_2d_detected"):
        GFIEDataset(tmp_path, "train", cfg(keypoints="detected"), train=False)
    ds = GFIEDataset(tmp_path, "train", cfg(keypoints=None), train=False)  # no key points needed
    assert "keypoints" not in ds[0]


def test_missing_keypoint_key(tmp_path):
    write_dataset(tmp_path, [[person(**P0, k=K)]])
    p = next(tmp_path.glob("extras/train/scene3/0000.json"))
    js = json.loads(p.read_text())
    del js["persons"][0]["keypoints_2d_detected"]
    p.write_text(json.dumps(js))
    with pytest.raises(DatasetError, match="keypoints_2d_detected.*pose estimator"):
        GFIEDataset(tmp_path, "train", cfg(keypoints="detected"), train=False)
    ds = GFIEDataset(tmp_path, "train", cfg(keypoints="exact"), train=False)
    assert bool(ds[0]["keypoints_valid"].all())  # exact: every joint visible (vis 2)


def test_missing_columns_are_named(tmp_path):
    cols = ["scene_id", "frame_id", "h_x_min", "h_y_min", "h_x_max", "h_y_max", "eye_u", "eye_v",
            "eye_X", "eye_Y", "gaze_u", "gaze_v", "gaze_X", "gaze_Y"]
    write_dataset(tmp_path, [[person(**P0, k=K)]], columns=cols)
    with pytest.raises(DatasetError, match=r"eye_Z, gaze_Z"):
        GFIEDataset(tmp_path, "train", cfg(keypoints=None), train=False)


def test_headerless_gfie_file_and_bad_values(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("3,0,1,2,3,4,5,6,0.1,0.2,2.0,7,8,0.3,0.4,2.5\n")
    t = read_annotations(p)
    assert t["scene_id"].dtype == np.int64 and t["eye_Z"][0] == 2.0 and t["gaze_v"][0] == 8.0
    p.write_text("scene_id,frame_id\n1,2\n")
    with pytest.raises(DatasetError, match="h_x_min"):
        read_annotations(p)


def test_header_only_split_is_empty(tmp_path):
    write_dataset(tmp_path, [[person(**P0, k=K)]])
    header = (tmp_path / "train_annotation.txt").read_text().splitlines()[0]
    (tmp_path / "test_annotation.txt").write_text(header + "\n")
    ds = GFIEDataset(tmp_path, "test", cfg(), train=False)
    assert len(ds) == 0 and ds.rows == []
    with pytest.raises(IndexError):
        ds[0]


def test_not_a_gfie_folder(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        GFIEDataset(tmp_path / "nope", "train", cfg(), train=False)
    with pytest.raises(DatasetError, match="not a GFIE-layout folder"):
        GFIEDataset(tmp_path, "train", cfg(), train=False)
    write_dataset(tmp_path, [[person(**P0, k=K)]])
    with pytest.raises(DatasetError, match="no valid_annotation.txt.*train_annotation.txt"):
        GFIEDataset(tmp_path, "valid", cfg(), train=False)
    (tmp_path / "CameraKinect.npy").unlink()
    with pytest.raises(DatasetError, match="CameraKinect.npy"):
        GFIEDataset(tmp_path, "train", cfg(), train=False)


def test_augmentation_is_deterministic_per_seed_and_epoch(gfie):
    root, _, _ = gfie
    c = cfg(aug_prob=1.0, head_crop_size=16)
    a = GFIEDataset(root, "train", c, train=True, seed=5)
    b = GFIEDataset(root, "train", c, train=True, seed=5)
    other = GFIEDataset(root, "train", c, train=True, seed=6)
    for i in range(len(a)):
        sa, sb = a[i], b[i]
        for key in sa:
            torch.testing.assert_close(sa[key], sb[key], rtol=0, atol=0)
    assert not torch.equal(a[0]["image"], other[0]["image"])
    e0 = a[0]["image"]
    a.set_epoch(1)
    assert not torch.equal(a[0]["image"], e0)
    a.set_epoch(0)
    assert torch.equal(a[0]["image"], e0)
    # evaluation datasets never augment
    ev = GFIEDataset(root, "train", c, train=False)
    torch.testing.assert_close(ev[0]["intrinsics"], torch.tensor(K, dtype=torch.float32))


def test_make_loader_is_reproducible(gfie):
    root, _, _ = gfie
    ds = GFIEDataset(root, "train", cfg(), train=True, seed=1)

    def run(workers: int = 0) -> list:
        loader = make_loader(ds, batch_size=2, shuffle=True, num_workers=workers, seed=3)
        out = []
        for e in range(2):
            ds.set_epoch(e)
            out += [(b["index"].tolist(), b["image"].sum().item()) for b in loader]
        return out

    first, second = run(), run()
    assert first == second and len(first) == 4
    assert run(workers=2) == first  # workers see set_epoch and draw the same augmentations
    assert sorted(first[0][0] + first[1][0]) == [0, 1, 2]
    batch = next(iter(make_loader(ds, 3, False, 0, 0)))
    assert batch["image"].shape == (3, 3, 32, 32) and batch["keypoints_valid"].dtype == torch.bool


def test_reduced_decode_keeps_geometry(tmp_path):
    k = np.array([100.0, 100.0, 63.5, 63.5])
    p = person(eye=(-0.2, -0.1, 2.0), target=(0.3, 0.4, 2.5), k=k)
    write_dataset(tmp_path, [[p]], size=(128, 128), k=k, face=False)
    fast = GFIEDataset(tmp_path, "train", cfg(image_size=16, keypoints=None), train=False)
    slow = GFIEDataset(tmp_path, "train", cfg(image_size=16, keypoints=None, reduced_decode=False),
                       train=False)
    for aug in (None, T.Augmentation(crop=(8, 16, 96, 128), flip=True)):
        a, b = fast.sample(0, augmentation=aug), slow.sample(0, augmentation=aug)
        for key in a:
            if key != "image":
                torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
        assert (a["image"] - b["image"]).abs().mean() < 0.05  # same picture (1/4-scale decode)


def test_heatmap_peak():
    hm = T.gaussian_heatmap(np.array([0.3, 0.71]), 64, 3.0)
    r, c = np.unravel_index(hm.argmax(), hm.shape)
    assert (c, r) == (round(0.3 * 64), round(0.71 * 64)) and hm.max() == 1.0
    np.testing.assert_allclose(hm[r, c + 3], np.exp(-((c + 3 - 19.2) ** 2 - (c - 19.2) ** 2) / 18), rtol=1e-5)
    assert DataConfig(heatmap_size=32).sigma == 1.5 and DataConfig().sigma == 3.0


def test_config_validation():
    with pytest.raises(ValueError, match="joints"):
        DataConfig(joints="legs")
    with pytest.raises(ValueError, match="keypoints"):
        DataConfig(keypoints="guessed")
    with pytest.raises(ValueError, match="image_size"):
        DataConfig(image_size=0)


def test_a_truncated_jpeg_is_named_by_the_preflight_and_the_loader(gfie):
    root, _, _ = gfie
    jpg = root / "rgb" / "train" / "scene3" / "0001.jpg"
    jpg.write_bytes(jpg.read_bytes()[:-100])  # OpenCV decodes it (grey below the cut), with a warning only
    ds = GFIEDataset(root, "train", cfg(keypoints=None), train=False)
    with pytest.raises(DatasetError, match=r"0001\.jpg .*truncated JPEG"):
        ds.preflight()
    with pytest.raises(DatasetError, match=r"0001\.jpg: truncated JPEG"):
        ds[len(ds) - 1]
