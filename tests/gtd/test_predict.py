"""gtd predict: known-answer eye estimates, the protocol's retrieval from an exact eye, privacy
of the written pictures, resume, and the bad-input table."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from gfie.depth import read_depth
from gfie.extras import KEYPOINT_KEYS, person_keypoints, read_extras
from gtd import cli
from gtd.data import DataConfig, GFIEDataset, decode_rgb, decode_scale
from gtd.evaluate import evaluate_model
from gtd.person import (
    EYE_BEHIND_SURFACE_M,
    HEAD_BOX_HEIGHT_M,
    HEAD_BOX_WIDTH_M,
    RIGHT_EYE,
    PersonEstimate,
    estimate_person,
)
from gtd.predict import load_pipeline, predict_frame
from gtd.train import train
from gtd.train_config import TrainConfig

FAST = {"preset": "cpu", "epochs": 1, "batch_size": 4, "max_train": 8, "max_val": 4, "threads": 1}
K = np.array([100.0, 100.0, 80.0, 45.0])  # intrinsics of the synthetic 160 x 90 frames


@pytest.fixture(scope="module")
def runs(full_checkpoint, gaze_checkpoint, tiny_dataset, tmp_path_factory):
    """Tiny checkpoints: a pose+depth pipeline, a gaze module alone and a head-crop pipeline."""
    out = tmp_path_factory.mktemp("predict_runs") / "headcrop"
    train(TrainConfig(root=str(tiny_dataset), out=str(out), stage="full", variant="headcrop", **FAST),
          progress=False)
    return {"full": full_checkpoint, "gaze": gaze_checkpoint, "headcrop": out / "model.pt"}


def face(eyes=((76.0, 30.0), (70.0, 30.0)), nose=(73.0, 34.0), ears=((80.0, 31.0), (66.0, 31.0)), conf=0.9):
    """(17, 3) key points with only the face (and shoulders) set: a person facing the camera
    (their left eye and ear on the image's right)."""
    kp = np.full((17, 3), np.nan)
    kp[:, 2] = 0.0
    for j, p in zip((1, 2), eyes, strict=False):
        if p is not None:
            kp[j] = (*p, conf)
    if nose is not None:
        kp[0] = (*nose, conf)
    for j, p in zip((3, 4), ears, strict=False):
        if p is not None:
            kp[j] = (*p, conf)
    kp[5], kp[6] = (86.0, 50.0, conf), (60.0, 50.0, conf)
    return kp


def plane(z=2.0):
    return np.full((90, 160), z, np.float32)


def front_eye_xyz():
    """The 3D eye of :func:`face` on a plane at 2 m: x -0.14 m (u 73), the eye row between the
    eyes' (v 30) and the ears' (31)."""
    e = estimate_person(face(), plane(2.0), K, 0.3)
    assert e.eye_xyz[0] == pytest.approx(-0.14) and -0.30 <= e.eye_xyz[1] < -0.28 and e.eye_xyz[2] == 2.0
    return e.eye_xyz


# --------------------------------------------------------------------------- eye and head box


def test_eye_on_a_plane_of_known_depth():
    e = estimate_person(face(), plane(2.0), K, 0.3)
    assert e.reason is None and e.eye_uv_source == "eyes" and e.eye_depth_source == "eyes"
    # the head model's eye, between the eyes and pulled a little towards the ears' row (31)
    assert e.eye_uv[0] == pytest.approx(73) and 30 <= e.eye_uv[1] < 31
    u, v = e.eye_uv
    assert np.allclose(e.eye_xyz, [(u - 80) * 2 / 100, (v - 45) * 2 / 100, 2.0])
    # the head box: 0.22 x 0.25 m at 2 m (11 x 12.5 px) about the eye, grown to hold the ears
    x0, y0, x1, y1 = e.head_box
    assert np.isclose(y1 - y0, HEAD_BOX_HEIGHT_M * 100 / 2) and np.isclose((y0 + y1) / 2, v)
    assert x1 - x0 > HEAD_BOX_WIDTH_M * 100 / 2 and x0 < 66 and x1 > 80


def test_eye_depth_is_robust_to_holes_and_flying_pixels():
    d = plane(2.0)
    d[29, 69], d[30, 70], d[31, 75] = np.nan, 0.0, np.nan  # holes
    d[28, 70], d[32, 76], d[30, 72], d[30, 77] = 9.0, 0.4, 7.0, 8.0  # flying pixels
    e = estimate_person(face(), d, K, 0.3)
    assert e.eye_depth_source == "eyes" and e.eye_xyz[2] == pytest.approx(2.0)


def test_eye_depth_is_the_face_not_the_background_behind_it():
    d = plane(5.0)  # a wall at 5 m
    yy, xx = np.mgrid[0:90, 0:160]
    disk = (xx - 73) ** 2 + (yy - 30) ** 2 <= 3.2 ** 2
    d[disk] = 2.0 + 0.01 * (xx[disk] - 73)  # a small face at 2 m, a minority of the windows' pixels
    e = estimate_person(face(), d, K, 0.3)
    assert e.eye_xyz[2] == pytest.approx(2.0, abs=0.03)
    r = 4  # the windows' radius here: round(0.15 * 14 / 0.6)
    pooled = np.concatenate([d[30 - r:30 + r + 1, u - r:u + r + 1].ravel() for u in (70, 76)])
    assert np.median(pooled) == 5.0  # the plain median would give the wall


def window(d, u, v, r=4):
    """The depth window (radius 4 here) of a key point at (u, v), as a view."""
    return d[v - r:v + r + 1, u - r:u + r + 1]


def test_eye_depth_fallbacks_nose_ears_head_box_then_rejection():
    d = plane(2.5)
    for u in (70, 76):
        window(d, u, 30)[:] = np.nan  # the eyes' windows
    d[35:39, 69:78] = 3.0  # the part of the nose's window below them
    e = estimate_person(face(), d, K, 0.3)
    assert e.eye_depth_source == "nose" and e.eye_xyz[2] == pytest.approx(3.0)
    assert e.eye_uv[0] == pytest.approx(73) and 30 <= e.eye_uv[1] < 31.5
    window(d, 73, 34)[:] = np.nan
    d[27:36, 62:66] = d[27:36, 81:85] = 1.5  # the parts of the ears' windows beside the eyes'
    e = estimate_person(face(), d, K, 0.3)
    assert e.eye_depth_source == "ears" and e.eye_xyz[2] == pytest.approx(1.5)
    d = plane(2.5)
    for u, v in ((70, 30), (76, 30), (73, 34), (66, 31), (80, 31)):
        window(d, u, v)[:] = np.nan  # every face window; the rest of the head is valid
    e = estimate_person(face(), d, K, 0.3)
    assert e.eye_depth_source == "head_box" and e.eye_xyz[2] == pytest.approx(2.5)
    e = estimate_person(face(), np.full((90, 160), np.nan, np.float32), K, 0.3)
    assert e.reason == "no valid depth at the head" and e.eye_xyz is None
    assert e.head_box_source == "face_spread" and e.head_box[0] <= 66 and e.head_box[2] >= 80


def head(yaw_deg, face_conf, shoulder_conf=0.9, s=300.0, center=(200.0, 150.0)):
    """(17, 3) key points of the head model (:data:`HEAD_MODEL_M`) turned by ``yaw_deg`` (0:
    facing the camera, 180: its back to it), upright, ``s`` px per metre about ``center``,
    and the shoulders (0.36 m apart, 0.25 m below)."""
    from gtd.person import HEAD_MODEL_M

    y = np.deg2rad(yaw_deg)
    kp = np.full((17, 3), np.nan)
    kp[:, 2] = 0.0
    for j, (a, b, up) in enumerate(HEAD_MODEL_M):
        x = a * np.cos(y) + b * np.sin(y)  # camera x of a*left + b*forward
        kp[j] = (center[0] + s * x, center[1] - s * up, face_conf if j < 3 else 0.9)
    for j, a in ((5, 0.18), (6, -0.18)):
        kp[j] = (center[0] + s * a * np.cos(y), center[1] + s * 0.25, shoulder_conf)
    return kp


def head_scene():
    """A wall at 4 m and the head's visible side at 2 m, 0.1 m radius about (200, 150); intrinsics
    of 600 px per metre at 1 m (300 at the head, as :func:`head` draws it)."""
    d = np.full((300, 400), 4.0, np.float32)
    yy, xx = np.mgrid[0:300, 0:400]
    d[(xx - 200) ** 2 + (yy - 150) ** 2 <= 30 ** 2] = 2.0
    return d, np.array([600.0, 600.0, 200.0, 150.0])


def test_eye_depth_behind_the_back_of_the_head():
    """The label is on the face: seen from behind, the depth at the 2D eye is the back of the
    head and the eye lies a head's depth behind it; seen from the front it is the face itself."""
    d, k = head_scene()
    front = estimate_person(head(0, 0.9), d, k, 0.3)
    assert np.allclose(front.eye_uv, [200, 150], atol=0.5) and front.eye_xyz[2] == pytest.approx(2.0)
    back = estimate_person(head(180, 0.4), d, k, 0.3)  # eyes and nose hidden: low confidence
    assert np.allclose(back.eye_uv, [200, 150], atol=2.0)
    # the old rule read 2.0 (the surface); the eye is about a head's depth further
    assert 2.10 < back.eye_xyz[2] < 2.0 + EYE_BEHIND_SURFACE_M[-1] + 1e-9
    side = estimate_person(head(90, 0.9), d, k, 0.3)  # profile: between the two
    assert front.eye_xyz[2] < side.eye_xyz[2] < back.eye_xyz[2]


def test_a_pair_read_left_for_right_does_not_turn_the_face_away():
    """A pose estimator swaps left and right now and then: the eye pair alone, or the shoulders
    alone, swapped on a face towards the camera leave it towards the camera (the eye on the
    surface); every pair swapped is the same key points as a head seen from behind."""
    d, k = head_scene()
    for pairs in (((1, 2),), ((3, 4),), ((5, 6),)):
        kp = head(0, 0.9)
        for a, b in pairs:
            kp[[a, b]] = kp[[b, a]]
        e = estimate_person(kp, d, k, 0.3)
        assert np.allclose(e.eye_uv, [200, 150], atol=0.5) and e.eye_xyz[2] == pytest.approx(2.0), pairs
    kp = head(0, 0.9)
    for a, b in ((1, 2), (3, 4), (5, 6)):
        kp[[a, b]] = kp[[b, a]]
    back = estimate_person(head(180, 0.9), d, k, 0.3)
    assert estimate_person(kp, d, k, 0.3).eye_xyz[2] == pytest.approx(back.eye_xyz[2], abs=1e-6)
    assert back.eye_xyz[2] == pytest.approx(2.0 + EYE_BEHIND_SURFACE_M[-1], abs=0.01)


def test_a_face_without_its_nose_and_eyes_is_likelier_seen_from_behind():
    """Nose and eyes below the validity threshold (missing) are likelier hidden: with the same
    ears and shoulders, the eye is placed behind the head rather than on the surface seen."""
    d, k = head_scene()
    kp = head(0, 0.9)
    front = estimate_person(kp, d, k, 0.3)
    kp[:3, 2] = 0.1
    hidden = estimate_person(kp, d, k, 0.3)
    assert front.eye_xyz[2] == pytest.approx(2.0) and hidden.eye_uv_source == "ears"
    assert hidden.eye_xyz[2] > 2.0 + 0.5 * EYE_BEHIND_SURFACE_M[-1]


def test_face_readings_and_the_posterior_median_behind_the_surface():
    from gtd.person import _HEAD, eye_behind_posterior, face_readings

    valid = np.ones(17, bool)
    readings = face_readings(valid)
    assert [o for o, _ in readings] == [[0, 1, 2, 3, 4], [0, 1, 2, 4, 3], [0, 2, 1, 3, 4], [0, 2, 1, 4, 3]]
    assert sum(np.exp(w) for _, w in readings) == pytest.approx(1.0)
    valid[RIGHT_EYE] = False  # a pair with one point: never swapped
    assert [o for o, _ in face_readings(valid)] == [[0, 1, 2, 3, 4], [0, 1, 2, 4, 3]]
    cos = _HEAD[2]
    front, back = int(np.argmin(cos)), int(np.argmax(cos))
    assert cos[front] == pytest.approx(-1.0) and cos[back] == pytest.approx(1.0)
    w = np.zeros(cos.size)
    w[front], w[back] = 0.6, 0.4  # the median takes the likelier side, not the mean's 6.5 cm
    assert eye_behind_posterior(w) == 0.0
    w[front], w[back] = 0.4, 0.6
    assert eye_behind_posterior(w) == pytest.approx(EYE_BEHIND_SURFACE_M[-1])
    assert eye_behind_posterior(3 * w) == pytest.approx(EYE_BEHIND_SURFACE_M[-1])  # unnormalised


def test_eye_position_fallbacks_and_the_validity_rule():
    # with fewer than two eyes the 2D eye is the head model's, fitted to every face key point:
    # nearer the point between the eyes (73, 30) than the one eye or the nose
    e = estimate_person(face(eyes=((70.0, 30.0), None)), plane(), K, 0.3)
    assert e.eye_uv_source == "eyes" and np.linalg.norm(e.eye_uv - [73, 30]) < 2.5
    e = estimate_person(face(eyes=(None, None)), plane(), K, 0.3)
    assert e.eye_uv_source == "nose" and e.eye_depth_source == "nose"
    assert np.isclose(e.eye_uv[0], 73) and 30 <= e.eye_uv[1] < 32
    e = estimate_person(face(eyes=(None, None), nose=None), plane(), K, 0.3)
    assert e.eye_uv_source == "ears" and np.allclose(e.eye_uv, [73, 31])
    # one eye 3 px off (a detector's misplaced point): the head model's eye, which the rest of
    # the face places, stays near (73, 30), not at the two eyes' midpoint (71.5, 30)
    kp = face()
    kp[RIGHT_EYE] = (67.0, 30.0, 0.9)
    e = estimate_person(kp, plane(), K, 0.3)
    assert e.eye_uv_source == "eyes" and np.linalg.norm(e.eye_uv - [73, 30.5]) < 1.0
    e = estimate_person(face(conf=0.29), plane(), K, 0.3)  # below the one validity threshold
    assert e.reason.startswith("no face key point") and e.head_box is None
    assert estimate_person(face(conf=0.3), plane(), K, 0.3).reason is None


# --------------------------------------------------------------------------- the protocol


def test_retrieval_from_the_exact_eye_equals_the_protocol(runs, tiny_dataset):
    """With the ground-truth eye and head boxes, predict's inputs, heatmap, gaze and retrieved
    target are those of gtd.evaluate on the same rows: predict sees what training saw."""
    model, cfg, ckpt = load_pipeline(runs["full"], torch.device("cpu"))
    ds = GFIEDataset(tiny_dataset, "valid", DataConfig(**ckpt["data_config"]), train=False)
    rows = {r["index"]: r for r in evaluate_model(model, ds, "full", batch_size=4, progress=False)}
    c = ds.columns
    frames = sorted({(int(s), int(f)) for s, f in zip(c["scene_id"], c["frame_id"], strict=True)})
    checked = 0
    for s, f in frames:
        idx = [i for i in range(len(ds)) if (c["scene_id"][i], c["frame_id"][i]) == (s, f)]
        idx.sort(key=lambda i: c["person_index"][i])
        extras = read_extras(tiny_dataset / "extras" / "valid" / f"scene{s}" / f"{f:04d}.json")
        ev = [ds.load_eval(i) for i in idx]
        w, h = ev[0]["image_size"][1], ev[0]["image_size"][0]
        ests = [PersonEstimate(person_keypoints(extras, int(c["person_index"][i]), KEYPOINT_KEYS["detected"]),
                               e["head_box"] * [w, h, w, h], "gt", e["eye_uv"] * [w, h], "gt", e["eye_xyz"], "gt",
                               1.0, None) for i, e in zip(idx, ev, strict=True)]
        bgr = decode_rgb(tiny_dataset / "rgb" / "valid" / f"scene{s}" / f"{f:04d}.jpg", decode_scale(w, h, cfg))
        depth = read_depth(tiny_dataset / "depth" / "valid" / f"scene{s}" / f"{f:04d}.npy")
        res, heat = predict_frame(model, cfg, bgr, depth, ev[0]["intrinsics"], ests, torch.device("cpu"))
        for i, r in zip(idx, res, strict=True):
            want = rows[i]
            assert np.allclose(r["target_xyz"], [want["pred_X"], want["pred_Y"], want["pred_Z"]], atol=1e-5)
            assert np.allclose(r["direction"], [want["pred_gx"], want["pred_gy"], want["pred_gz"]], atol=1e-5)
            sample = ds.sample(i)
            with torch.no_grad():
                out = model({k: v[None] for k, v in sample.items()})
            assert np.allclose(heat[idx.index(i)], out["heatmap"][0, 0].numpy(), atol=1e-5)
            checked += 1
    assert checked == len(ds) > len(frames)  # frames with two persons: each blurs the other's head


# --------------------------------------------------------------------------- the CLI


def _run(argv, capsys):
    code = cli.main(["-q", *[str(a) for a in argv]])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def checkerboard(h=90, w=160, square=6):
    yy, xx = np.mgrid[0:h, 0:w]
    board = (((yy // square) + (xx // square)) % 2 * 255).astype(np.uint8)
    return np.repeat(board[:, :, None], 3, axis=2)


def write_pair(folder: Path, name: str, rgb: np.ndarray, depth: np.ndarray, persons=None) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / f"{name}.png"), rgb)
    np.save(folder / f"{name}.npy", depth)
    if persons is not None:
        kps = [{"keypoints_2d_detected": [[None if not np.isfinite(v) else float(v) for v in j] for j in p]}
               for p in persons]
        (folder / f"{name}.json").write_text(json.dumps({"persons": kps}))


@pytest.fixture
def pairs(tmp_path):
    """Two checkerboard frames: frame a with two persons (the second over a depth hole, so
    rejected), frame b with nobody."""
    d = plane(2.0)
    d[0:25, 105:140] = np.nan  # the second person's whole head box (valid from 10 % of its depth)
    second = face(eyes=((118.0, 14.0), (124.0, 14.0)), nose=(121.0, 18.0), ears=((114.0, 15.0), (128.0, 15.0)))
    write_pair(tmp_path / "in", "a", checkerboard(), d, [face(), second])
    write_pair(tmp_path / "in", "b", checkerboard(), plane(2.0), [])
    return tmp_path / "in"


def test_predict_on_pairs_writes_json_and_blurred_pictures(runs, pairs, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["predict", "--predictor", runs["full"], "--input", pairs, "--keypoints-from", pairs, "--intrinsics",
            "100,100,80,45", "--out", out, "--vis", "--save-heatmaps"]
    code, stdout, err = _run(argv, capsys)
    assert code == 0, err
    counts = json.loads(stdout)
    assert counts["frames"] == counts["written"] == 2 and counts["persons"] == 1 and counts["rejected"] == 1
    a = json.loads((out / "a.json").read_text())
    (p,), (r,) = a["persons"], a["rejected"]
    assert np.allclose(p["eye_xyz"], front_eye_xyz(), atol=1e-4) and p["eye_depth_source"] == "eyes"
    assert np.isclose(np.linalg.norm(p["gaze"]), 1, atol=1e-3) and 0 <= p["confidence"] <= 1
    assert len(p["target_xyz"]) == 3 and len(p["target_uv"]) == 2 and len(p["keypoints"]) == 17
    assert r["rejected"] == "no valid depth at the head" and r["head_box"] is not None
    assert np.load(out / "a.heatmaps.npy").shape[0] == 1
    b = json.loads((out / "b.json").read_text())
    assert b["persons"] == [] and b["rejected"] == []  # nobody: an empty result, no error

    # privacy: inside every head box found (accepted or rejected) the picture holds no unblurred pixel
    pic = cv2.imread(str(out / "a.jpg")).astype(int)
    orig = checkerboard().astype(int)
    for box in (p["head_box"], r["head_box"]):
        x0, y0, x1, y1 = (round(v) for v in box)
        inside = np.abs(pic[y0 + 2:y1 - 1, x0 + 2:x1 - 1] - orig[y0 + 2:y1 - 1, x0 + 2:x1 - 1]).max(axis=2)
        assert inside.size and (inside < 40).mean() < 0.2, (inside < 40).mean()
    corner = np.abs(pic[60:88, 2:40] - orig[60:88, 2:40]).max(axis=2)  # far from everyone: untouched
    assert (corner < 40).mean() > 0.9

    # a rerun resumes; other settings are refused; --overwrite recomputes
    code, stdout, _ = _run(argv, capsys)
    assert code == 0 and json.loads(stdout)["skipped"] == 2
    code, _, err = _run([*argv[:-2], "--depth-scale", "0.002"], capsys)
    assert code == 2 and "other settings" in err and "depth_scale" in err
    code, stdout, _ = _run([*argv, "--overwrite"], capsys)
    assert code == 0 and json.loads(stdout)["written"] == 2


def test_predict_on_a_gfie_folder_and_a_single_pair(runs, tiny_dataset, pairs, tmp_path, capsys):
    out = tmp_path / "gfie"
    code, _, err = _run(["predict", "--predictor", runs["full"], "--input", tiny_dataset, "--keypoints-from",
                              tiny_dataset, "--split", "test", "--out", out], capsys)
    assert code == 0, err
    files = sorted(out.rglob("*.json"))
    frames = sorted((tiny_dataset / "rgb" / "test").rglob("*.jpg"))
    assert len(files) == len(frames) + 1  # + predict_run.json
    for fr in frames:
        rel = fr.relative_to(tiny_dataset / "rgb").with_suffix(".json")
        doc = json.loads((out / rel).read_text())
        n = len(read_extras(tiny_dataset / "extras" / rel)["persons"])
        assert len(doc["persons"]) + len(doc["rejected"]) == n
    single = tmp_path / "single"
    code, _stdout, err = _run(["predict", "--predictor", runs["full"], "--input", pairs / "a.png", "--keypoints-from",
                              pairs, "--intrinsics", "100,100,80,45", "--out", single], capsys)
    assert code == 0 and (single / "a.json").is_file(), err


def test_predict_with_the_pose_stage_on_the_whole_frame(runs, pairs, tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    sys.path.insert(0, str(Path(__file__).parent))
    from onnx_models import constant_pose_model

    # joints at the crop's centre column; the face on the plane: whole frame 160 x 90 -> crop size (160, 213.3)
    bins_x = np.full(17, 192)
    bins_y = np.array([200, 190, 190, 194, 194] + [300] * 12)
    weights = constant_pose_model(tmp_path / "pose.onnx", bins_x, bins_y)
    out = tmp_path / "pose_out"
    code, _stdout, err = _run(["predict", "--predictor", runs["full"], "--input", pairs, "--pose-weights", weights,
                              "--intrinsics", "100,100,80,45", "--out", out], capsys)
    assert code == 0, err
    a = json.loads((out / "a.json").read_text())
    (p,) = a["persons"]
    assert p["person_box"] == [0, 0, 160, 90]
    s = 160 * 1.25 / 192  # crop pixel -> frame pixels
    assert np.allclose(p["keypoints"][0][:2], [80 + (96 - 96) * s, 45 + (100 - 128) * s], atol=1e-3)


@pytest.mark.parametrize("case", ["sizes", "no_intrinsics", "bad_intrinsics", "gaze_ckpt", "headcrop",
                                  "not_ckpt", "no_input", "no_depth", "no_keypoint_source", "missing_kp",
                                  "mm_as_float_npy", "huge_image", "deep_json", "pose_box_type", "npy_header"])
def test_bad_input_is_one_line(case, runs, pairs, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    argv = ["predict", "--predictor", runs["full"], "--input", pairs, "--keypoints-from", pairs, "--intrinsics",
            "100,100,80,45", "--out", out]
    want = {"sizes": "register the depth", "no_intrinsics": "missing intrinsics", "bad_intrinsics": "--intrinsics",
            "gaze_ckpt": "a whole pipeline", "headcrop": "head-crop pipeline", "not_ckpt": "not a torch file",
            "no_input": "does not exist", "no_depth": "no depth for", "no_keypoint_source": "bash scripts/setup.sh pose",
            "missing_kp": "lacks 1 key-point file", "mm_as_float_npy": "implausible for metres",
            "huge_image": "more than 67108864 pixels", "deep_json": "nested more than 32 levels",
            "pose_box_type": "pose_box of person 0 must be a list of 4 finite numbers",
            "npy_header": "truncated or not a .npy file"}[case]
    if case == "sizes":
        np.save(pairs / "b.npy", np.full((45, 80), 2.0, np.float32))
    elif case == "no_intrinsics":
        argv = argv[:-4] + argv[-2:]
    elif case == "bad_intrinsics":
        argv[-3] = "100,100,80"
    elif case in ("gaze_ckpt", "headcrop"):
        argv[2] = runs["gaze" if case == "gaze_ckpt" else "headcrop"]
    elif case == "not_ckpt":
        argv[2] = pairs / "a.json"
        want = "cannot read checkpoint"
    elif case == "no_input":
        argv[4] = tmp_path / "nothing"
    elif case == "no_depth":
        (pairs / "b.npy").unlink()
    elif case == "no_keypoint_source":  # the default pose stage, BlazePose, without its model files
        argv = argv[:5] + argv[7:]
        monkeypatch.setenv("SYNTHGAZE_MODELS", str(tmp_path / "no_models"))
    elif case == "missing_kp":
        (pairs / "b.json").unlink()
    elif case == "mm_as_float_npy":  # millimetres saved as float: an eye at 2,000 m otherwise
        d = np.load(pairs / "a.npy")
        np.save(pairs / "a.npy", d * 1000)
    elif case == "huge_image":  # Pillow: DecompressionBombError
        from tests.gfie.test_gfie import claim_size

        (pairs / "b.png").write_bytes(claim_size((pairs / "b.png").read_bytes(), 30000, 30000))
    elif case == "deep_json":
        (pairs / "b.json").write_text('{"persons": ' + "[" * 100_000 + "]" * 100_000 + "}")
    elif case == "pose_box_type":
        doc = json.loads((pairs / "a.json").read_text())
        doc["persons"][0]["pose_box"] = {"x": 1}
        (pairs / "a.json").write_text(json.dumps(doc))
    elif case == "npy_header":  # a header claiming 149 GiB
        header = np.lib.format.header_data_from_array_1_0(np.load(pairs / "b.npy"))
        header["shape"] = (200_000, 200_000)
        with open(pairs / "b.npy", "wb") as f:
            np.lib.format.write_array_header_1_0(f, header)
    code, _stdout, err = _run(argv, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and want in err, err
    assert "Traceback" not in err and not out.exists()


def test_integer_npy_depth_is_millimetres_times_depth_scale(runs, pairs, tmp_path, capsys):
    d = np.load(pairs / "a.npy")
    np.save(pairs / "a.npy", np.nan_to_num(np.round(d * 1000), nan=0).astype(np.uint16))  # mm, 0 = hole
    np.save(pairs / "b.npy", np.full((90, 160), 2000, np.int32))
    out = tmp_path / "out"
    code, _stdout, err = _run(["predict", "--predictor", runs["full"], "--input", pairs, "--keypoints-from", pairs,
                               "--intrinsics", "100,100,80,45", "--out", out], capsys)
    assert code == 0, err
    a = json.loads((out / "a.json").read_text())
    (p,), (r,) = a["persons"], a["rejected"]  # as with float metres: the hole still rejects the second
    assert np.allclose(p["eye_xyz"], front_eye_xyz(), atol=1e-4) and r["rejected"] == "no valid depth at the head"
    out2 = tmp_path / "out2"
    code, _stdout, err = _run(["predict", "--predictor", runs["full"], "--input", pairs, "--keypoints-from", pairs,
                               "--intrinsics", "100,100,80,45", "--out", out2, "--depth-scale", "0.002"], capsys)
    assert code == 0, err
    (p,) = json.loads((out2 / "a.json").read_text())["persons"]
    assert np.isclose(p["eye_xyz"][2], 4.0)


def test_an_out_among_the_inputs_is_refused_and_nothing_is_overwritten(runs, pairs, tmp_path, capsys):
    before = {p.name: p.read_bytes() for p in pairs.iterdir()}
    argv = ["predict", "--predictor", runs["full"], "--keypoints-from", pairs, "--intrinsics", "100,100,80,45",
            "--vis", "--overwrite"]
    for inp, out, word in ((pairs, pairs, "is the input folder"),
                           (pairs, tmp_path, "contains the input folder"),
                           (pairs, pairs / "preds", "lies inside the input folder"),
                           (pairs / "a.png", pairs, "is the input folder")):  # via --keypoints-from
        code, _stdout, err = _run([*argv, "--input", inp, "--out", out], capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1 and word in err, err
    assert {p.name: p.read_bytes() for p in pairs.iterdir()} == before  # key points and pictures intact
    kp = tmp_path / "kp"
    shutil.copytree(pairs, kp, ignore=shutil.ignore_patterns("*.png", "*.npy"))
    code, _stdout, err = _run(["predict", "--predictor", runs["full"], "--keypoints-from", kp, "--intrinsics",
                               "100,100,80,45", "--input", pairs / "a.png", "--out", tmp_path], capsys)
    assert code == 2 and "contains the input" in err, err


def test_a_deeply_nested_run_record_is_other_settings(runs, pairs, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "predict_run.json").write_text("[" * 100_000 + "]" * 100_000)  # RecursionError before
    code, _stdout, err = _run(["predict", "--predictor", runs["full"], "--input", pairs, "--keypoints-from", pairs,
                               "--intrinsics", "100,100,80,45", "--out", out], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "other settings" in err, err
