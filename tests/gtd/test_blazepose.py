"""BlazePose through LiteRT: MediaPipe's anchors, decoding, NMS and ROI written out; the model
files' set-up and its errors; the real models on real photographs (scikit-image's sample
images, files in its wheel) and on synthgaze frames through ``gtd pose`` and ``gtd predict``.

The tests that run the real models skip only where LiteRT or the model files are absent
(``bash scripts/setup.sh test`` installs both, so they run in CI). Nothing is downloaded.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

import gtd.models  # noqa: F401  (loads torchvision before the tiny dataset renders; see conftest)
from gfie.extras import KEYPOINT_KEYS, read_extras
from gfie.integrity import SEAL_KEY
from gtd import blazepose as bp
from gtd import cli
from gtd.pose import PoseError

HAVE_MODELS = bp.models_available()
needs_models = pytest.mark.skipif(not HAVE_MODELS, reason="BlazePose's files or LiteRT absent "
                                                          "(bash scripts/setup.sh test installs them)")


def _run(argv, capsys):
    code = cli.main(["-q", *[str(a) for a in argv]])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


# --------------------------------------------------------------------------- MediaPipe's processing


def test_anchors_are_mediapipes_2254():
    a = bp.ssd_anchors()
    assert a.shape == (bp.NUM_ANCHORS, 2)
    # stride 8: 28 x 28 cells x 2 anchors; stride 16: 14 x 14 x 2; strides 32 (3 layers): 7 x 7 x 6
    assert np.allclose(a[0], [0.5 / 28, 0.5 / 28]) and np.allclose(a[1], a[0])
    assert np.allclose(a[2], [1.5 / 28, 0.5 / 28])
    assert np.allclose(a[1568], [0.5 / 14, 0.5 / 14]) and np.allclose(a[1568 + 392], [0.5 / 7, 0.5 / 7])
    assert np.allclose(a[1568 + 392 + 5], a[1568 + 392]) and np.allclose(a[1568 + 392 + 6], [1.5 / 7, 0.5 / 7])


def test_decode_detections_known_answer():
    anchors = np.array([[0.25, 0.5], [0.75, 0.75]])
    raw = np.zeros((2, 12))
    raw[0] = [22.4, -11.2, 44.8, 89.6, 0, 0, 0, -22.4, 11.2, 0, 0, 0]  # in 224ths of the input
    logits = np.array([0.0, -3.0])  # sigmoid 0.5 kept; 0.047 below 0.2 dropped
    d = bp.decode_detections(raw, logits, anchors)
    assert d.shape == (1, 13) and d[0, 0] == pytest.approx(0.5)
    xc, yc, w, h = 0.25 + 0.1, 0.5 - 0.05, 0.2, 0.4
    assert np.allclose(d[0, 1:5], [xc - w / 2, yc - h / 2, xc + w / 2, yc + h / 2])
    assert np.allclose(d[0, 5:9], [0.25, 0.5, 0.25, 0.4]) and np.allclose(d[0, 9:11], [0.3, 0.5])
    assert bp.decode_detections(raw, np.array([1e6, 1e6]), anchors)[:, 0] == pytest.approx([1 / (1 + np.exp(-100))] * 2)


def test_weighted_nms_merges_overlaps_by_score():
    det = np.zeros((3, 13))
    det[0, :5] = [0.9, 0.0, 0.0, 1.0, 1.0]
    det[1, :5] = [0.3, 0.1, 0.0, 1.1, 1.0]  # IoU 0.82 with the first: merged into it
    det[2, :5] = [0.6, 2.0, 2.0, 3.0, 3.0]  # apart: kept
    det[:, 5:] = np.arange(3)[:, None]
    out = bp.weighted_nms(det)
    assert len(out) == 2 and out[0, 0] == 0.9 and out[1, 0] == 0.6
    assert np.allclose(out[0, 1:5], [0.3 * 0.1 / 1.2, 0.0, 1.0 + 0.3 * 0.1 / 1.2, 1.0])
    assert np.allclose(out[0, 5:], 0.3 / 1.2) and np.allclose(out[1, 5:], 2.0)


def test_roi_from_keypoints_rotation_and_scale():
    up = bp.roi_from_keypoints([100.0, 200.0], [100.0, 120.0])  # circle point straight above the hips
    assert up.rotation == pytest.approx(0.0) and up.size == pytest.approx(2 * 80 * 1.25)
    assert np.allclose(up.center, [100, 200])
    right = bp.roi_from_keypoints([100.0, 200.0], [180.0, 200.0])  # lying, head to the right
    assert right.rotation == pytest.approx(np.pi / 2)
    # the crop's top centre (its "up") lies to the right of the centre in the frame
    assert np.allclose(right.to_frame(np.array([128.0, 0.0]), 256), [100 + 100, 200])
    m = right.matrix(256)
    p = right.to_frame(np.array([[10.0, 30.0], [200.0, 90.0]]), 256)
    assert np.allclose(p @ m[:, :2].T + m[:, 2], [[10, 30], [200, 90]], atol=1e-3)
    box = bp.roi_from_box(np.array([10.0, 20.0, 50.0, 120.0]))
    assert box.rotation == 0 and box.size == 125 and np.allclose(box.center, [30, 70])
    assert np.allclose(box.box(), [-32.5, 7.5, 92.5, 132.5])


def test_heatmap_refinement_known_answer():
    hm = np.full((64, 64, 2), -20.0)
    hm[10, 20, 0] = hm[10, 22, 0] = 20.0  # two equal peaks: the mean is between them
    xy = bp.refine_from_heatmap(np.array([[21.2 / 64, 10.4 / 64], [0.5, 0.5]]), hm)
    assert np.allclose(xy[0], [21 / 64, 10 / 64], atol=1e-6)
    assert np.allclose(xy[1], [0.5, 0.5])  # a flat heatmap (max < 0.5) leaves the landmark


# --------------------------------------------------------------------------- model files and errors


def test_missing_and_corrupt_files_name_the_setup_command(tmp_path):
    with pytest.raises(PoseError, match="missing: run bash scripts/setup.sh pose"):
        bp.check_models(tmp_path)
    for name in bp.MODEL_FILES:
        (tmp_path / name).write_bytes(b"not a model")
    with pytest.raises(PoseError, match="corrupt.*bash scripts/setup.sh pose"):
        bp.check_models(tmp_path)
    assert not bp.models_available(tmp_path)


def _fake_wheel(path: Path, payloads: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        for name, data in payloads.items():
            z.writestr(bp.MODEL_FILES[name][0], data)
        z.writestr(bp.LICENSE_IN_WHEEL, "Apache License\nVersion 2.0\n")
    return path


def test_extract_checks_digests_and_fetch_is_idempotent(tmp_path, monkeypatch):
    bad = _fake_wheel(tmp_path / "bad.whl", {n: b"x" for n in bp.MODEL_FILES})
    with pytest.raises(PoseError, match="does not match its pinned SHA-256"):
        bp.extract_models(bad, tmp_path / "out")
    with pytest.raises(PoseError, match="cannot read the wheel"):
        bp.extract_models(tmp_path / "none.whl", tmp_path / "out")
    # pinned digests of stand-in bytes: extraction copies, fetch then skips (no pip call)
    payloads = {n: n.encode() * 3 for n in bp.MODEL_FILES}
    monkeypatch.setattr(bp, "MODEL_FILES", {n: (inner, hashlib.sha256(payloads[n]).hexdigest())
                                            for n, (inner, _) in bp.MODEL_FILES.items()})
    d = bp.fetch_models(tmp_path / "models", _fake_wheel(tmp_path / "good.whl", payloads), quiet=True)
    assert sorted(p.name for p in d.iterdir()) == sorted([*payloads, bp.LICENSE_FILE])
    assert "Apache License" in (d / bp.LICENSE_FILE).read_text()

    def no_pip(*a, **k):
        raise AssertionError("fetch must not download when the files check out")

    monkeypatch.setattr(bp.subprocess, "run", no_pip)
    assert bp.fetch_models(tmp_path / "models", quiet=True) == d


def test_models_dir_precedence(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv(bp.MODELS_ENV, raising=False)
    assert bp.models_dir() == tmp_path / "cache" / "synthgaze" / "blazepose"
    monkeypatch.setenv(bp.MODELS_ENV, str(tmp_path / "env"))
    assert bp.models_dir() == tmp_path / "env" and bp.models_dir(tmp_path / "flag") == tmp_path / "flag"


@pytest.mark.parametrize("case", ["no_files", "corrupt", "no_litert", "weights_to_blazepose", "rtmpose_no_weights"])
def test_pose_cli_bad_setup_is_one_line_exit_2(case, tiny_dataset, tmp_path, capsys, monkeypatch):
    models = tmp_path / "models"
    models.mkdir()
    argv = ["pose", "--root", tiny_dataset, "--estimator", "blazepose", "--compare", "--report", tmp_path / "r.json"]
    want = "bash scripts/setup.sh pose"
    if case == "no_files":
        monkeypatch.setenv(bp.MODELS_ENV, str(models))
    elif case == "corrupt":
        for name in bp.MODEL_FILES:
            (models / name).write_bytes(b"\0" * 100)
        argv += ["--pose-models", models]
        want = "corrupt"
    elif case == "no_litert":
        if bp.model_problem() is not None:
            pytest.skip("needs the model files, so that LiteRT is what is missing")
        monkeypatch.setitem(sys.modules, "ai_edge_litert.interpreter", None)
        want = "needs LiteRT (ai-edge-litert): run bash scripts/setup.sh pose"
    elif case == "weights_to_blazepose":
        argv += ["--pose-weights", tmp_path / "x.onnx"]
        want = "--estimator blazepose uses its own model files"
    else:
        argv[4] = "rtmpose"
        want = "--estimator rtmpose needs its ONNX file"
    code, _, err = _run(argv, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and want in err, err
    assert not (tmp_path / "r.json").exists()


# --------------------------------------------------------------------------- real photographs

# Points measured by hand on scikit-image's photographs (a 5x enlarged crop with a 10-px grid),
# frame pixels (x, y). The astronaut (Eileen Collins, frontal): the nose tip and the two
# pupils; her right eye is on the image's left. The cameraman (profile, facing image right:
# his right side towards the camera): the nose tip and his visible (right) eye.
ASTRONAUT = {"nose": (222, 128), "right_eye": (203, 101), "left_eye": (246, 103)}
CAMERAMAN = {"nose": (252, 164), "right_eye": (234, 147)}
# How near BlazePose lands, px, for ROIs from its own detector: its error on these faces as
# measured (astronaut nose 1.6, right eye 2.4, left eye 10.4 px: the detector's ROI is 1256 px
# wide here, so the face is about 20 px in the 256-px crop; cameraman nose 12.2, eye 10.0 px in
# profile) plus 3 px. The faces are about 100 px wide.
TOLERANCE = {("astronaut", "nose"): 5, ("astronaut", "right_eye"): 5, ("astronaut", "left_eye"): 13,
             ("camera", "nose"): 15, ("camera", "right_eye"): 13}
COCO = {"nose": 0, "left_eye": 1, "right_eye": 2}


def photo(name: str) -> Path:
    skimage = pytest.importorskip("skimage")
    p = Path(skimage.__file__).parent / "data" / f"{name}.png"
    if not p.is_file():
        pytest.skip(f"scikit-image ships no {p.name}")
    return p


@pytest.fixture(scope="module")
def models():
    if not HAVE_MODELS:
        pytest.skip("BlazePose's files or LiteRT absent (bash scripts/setup.sh test installs them)")
    return bp.BlazePoseDetector(), bp.BlazePose()


@needs_models
@pytest.mark.parametrize("name, points", [("astronaut", ASTRONAUT), ("camera", CAMERAMAN)])
def test_face_keypoints_land_on_the_face(name, points, models):
    det, pose = models
    bgr = cv2.imread(str(photo(name)), cv2.IMREAD_COLOR)
    found = det.detect(bgr)
    assert len(found) == 1 and found[0].score > 0.5  # one person in each photograph
    fb = found[0].face_box
    nose = points["nose"]
    # the detector's box is the face's (on these photographs it sits about half a face low)
    assert np.hypot(*((fb[:2] + fb[2:]) / 2 - nose)) < fb[2] - fb[0]
    kp = pose(bgr, None, [found[0].roi])[0]
    for joint, xy in points.items():
        err = float(np.hypot(*(kp[COCO[joint], :2] - xy)))
        assert err <= TOLERANCE[(name, joint)], (joint, kp[COCO[joint]], err)
    assert (kp[:5, 2] > 0.5).all()  # the face joints are confident (visible in both photographs)
    if name == "astronaut":  # frontal: the person's left eye is on the image's right
        assert kp[COCO["left_eye"], 0] > kp[COCO["right_eye"], 0] + 20
    # the same interface as RTMPose: an upright person box (drawn by hand) gives the face too
    box = {"astronaut": [0, 0, 511, 511], "camera": [0, 60, 340, 511]}[name]
    upright = pose(bgr, np.array([box], dtype=float))[0]
    assert np.hypot(*(upright[0, :2] - nose)) <= 15


@needs_models
def test_detector_finds_nobody_in_a_photo_without_people(models):
    det, _ = models
    bgr = cv2.imread(str(photo("coffee")), cv2.IMREAD_COLOR)
    assert det(bgr).shape == (0, 5)


@needs_models
@pytest.mark.slow
def test_predict_on_a_photograph_with_no_pose_flags(full_checkpoint, tmp_path, capsys):
    src = tmp_path / "in"
    src.mkdir()
    shutil.copy(photo("astronaut"), src / "astronaut.png")
    np.save(src / "astronaut.npy", np.full((512, 512), 2.0, np.float32))  # a plane 2 m away
    out = tmp_path / "out"
    code, stdout, err = _run(["predict", "--predictor", full_checkpoint, "--input", src, "--intrinsics",
                              "500,500,256,256", "--out", out], capsys)
    assert code == 0, err
    doc = json.loads((out / "astronaut.json").read_text())
    (p,) = doc["persons"]
    assert np.hypot(*(np.array(p["keypoints"][0][:2]) - ASTRONAUT["nose"])) <= 5
    eye = np.array(p["eye_uv"])
    assert 195 <= eye[0] <= 255 and 95 <= eye[1] <= 120  # between the eyes
    assert p["eye_xyz"][2] == pytest.approx(2.0, abs=0.05) and len(p["target_xyz"]) == 3
    assert np.isfinite(p["target_xyz"]).all() and json.loads(stdout)["persons"] == 1
    run = json.loads((out / "predict_run.json").read_text())
    assert run["estimator"] == "BlazePose" and run["det_kind"] == "blazepose"


# --------------------------------------------------------------------------- gtd pose on synthgaze


@needs_models
@pytest.mark.slow
def test_pose_overwrite_replaces_only_detected_keypoints_in_every_split(tiny_dataset, tmp_path, capsys):
    root = tmp_path / "synth"
    shutil.copytree(tiny_dataset, root)
    before = {p.relative_to(root): read_extras(p) for p in (root / "extras").rglob("*.json")}
    splits = {p.parts[1] for p in before}  # extras/{split}/...
    assert len(splits) >= 2
    code, _, err = _run(["pose", "--root", root, "--estimator", "blazepose"], capsys)
    assert code == 2 and "--overwrite" in err  # synthgaze's own key points are not replaced silently
    code, out, err = _run(["pose", "--root", root, "--estimator", "blazepose", "--overwrite"], capsys)
    assert code == 0, err
    counts = json.loads(out)
    assert counts["written"] == counts["frames"] and counts["persons"] > 0
    key = KEYPOINT_KEYS["detected"]
    changed = 0
    for rel, old in before.items():
        new = read_extras(root / rel)
        assert new["pose_stage"]["estimator"] == "pose_landmark_full.tflite"
        assert set(new) - {"pose_stage"} == set(old) - {"pose_stage"}
        for k in old:
            if k not in ("persons", "pose_stage", SEAL_KEY):  # the seal is renewed (synthgaze check)
                assert new[k] == old[k], (rel, k)
        for po, pn in zip(old["persons"], new["persons"], strict=True):
            assert {k: v for k, v in pn.items() if k not in (key, "pose_box", "pose_box_source")} == \
                {k: v for k, v in po.items() if k not in (key, "pose_box", "pose_box_source")}
            if key in pn:
                assert len(pn[key]) == 17
                changed += pn[key] != po.get(key)
    assert changed > 0
    code, out, _ = _run(["pose", "--root", root, "--estimator", "blazepose"], capsys)  # resumes: all done
    assert code == 0 and json.loads(out)["skipped"] == counts["frames"]


@needs_models
@pytest.mark.slow
def test_compare_reports_flips_and_confidence_auc(tiny_dataset, tmp_path, capsys):
    report = tmp_path / "cmp.json"
    code, out, err = _run(["pose", "--root", tiny_dataset, "--estimator", "blazepose", "--compare", "--report",
                           report, "--split", "train"], capsys)
    assert code == 0, err
    r = json.loads(report.read_text())
    for who in ("estimator", "synthgaze_detector_like"):
        s = r[who]
        assert 0 < s["found"] <= 1 and 0 <= s["flip_rate"] <= 1 and s["conf_auc"] is not None
        assert s["per_joint"]["left_shoulder"]["flip_rate"] == s["flip_rate"]
    # the tiny dataset's frames are small (people a few dozen pixels tall): the estimator runs,
    # its accuracy is measured on the default dataset (README)
    assert r["estimator"]["pck"] > 0 and r["estimator"]["mean_px"] > 0
    assert "flips" in out and "AUC" in out


def test_flip_and_auc_known_answers():
    from gtd.pose_compare import pair_flips, rank_auc

    assert rank_auc(np.array([0.1, 0.4, 0.35, 0.8]), np.array([0, 0, 1, 1], bool)) == pytest.approx(0.75)
    assert rank_auc(np.array([0.5, 0.5]), np.array([0, 1], bool)) == pytest.approx(0.5)
    assert rank_auc(np.array([0.5]), np.array([1], bool)) is None
    exact = np.zeros((17, 3))
    exact[:, 2] = 2
    exact[5, :2], exact[6, :2] = [100, 50], [60, 50]  # shoulders
    cand = exact.copy()
    cand[5, :2], cand[6, :2] = [62, 51], [98, 49]  # swapped
    cand[9, :2] = np.nan  # a wrist not found: its pair is not counted
    f = pair_flips(cand, exact)
    assert f[5] == f[6] == 1.0 and f[1] == 0.0 and np.isnan(f[9]) and np.isnan(f[10]) and np.isnan(f[0])
