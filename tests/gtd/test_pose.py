"""The pose stage: rtmlib's crop and SimCC conventions, detectors, extras writing, resume, errors.

The ONNX models are built by the tests (``onnx_models``) with exactly RTMPose's and rtmlib's
detectors' I/O; their outputs are known functions of the image, so every joint and box has
a known place in frame pixels. Expected places come from rtmlib's definitions written out
in the tests, not from ``gtd.pose``.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

import gtd.models  # noqa: F401  (loads torchvision before the tiny dataset renders; see conftest)
from gfie.annotations import read_annotations
from gfie.checker import check_dataset
from gfie.extras import read_extras
from gfie.integrity import SEAL_KEY
from gtd import cli
from gtd.data import DataConfig, GFIEDataset
from gtd.pose import (
    PersonDetector,
    PoseError,
    RTMPose,
    box_center_scale,
    box_for_head,
    crop_matrix,
    decode_simcc,
    head_prior_box,
    person_boxes,
)
from gtd.pose_compare import _summary

sys.path.insert(0, str(Path(__file__).parent))
from onnx_models import (
    BAND,
    POSE_H,
    POSE_W,
    band_pose_model,
    constant_pose_model,
    crop_pixel_of,
    detector_model,
)

BINS_X = np.arange(17) * 20 + 7  # odd bins: half-pixel crop positions
BINS_Y = np.arange(17) * 28 + 11


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("onnx")
    return {
        "const": constant_pose_model(d / "const.onnx", BINS_X, BINS_Y),
        "band": band_pose_model(d / "band.onnx"),
        "red": band_pose_model(d / "red.onnx", channel_weights=(1.0, 0.0, 0.0)),
        "det": detector_model(d / "det.onnx", decoys=[[500, 20, 620, 300, 0.95], [0, 0, 639, 639, 0.2]]),
        "det6": detector_model(d / "det6.onnx", output_dim=6),
        "joints16": constant_pose_model(d / "j16.onnx", BINS_X[:16], BINS_Y[:16], joints=16),
    }


def frame_from_crop(crop_xy: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Inverse of :func:`onnx_models.crop_pixel_of` (rtmlib's back-mapping), written out."""
    x0, y0, x1, y1 = box
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    w, h = (x1 - x0) * 1.25, (y1 - y0) * 1.25
    w, h = (w, w / 0.75) if w > h * 0.75 else (h * 0.75, h)
    return (np.asarray(crop_xy, float) - [POSE_W / 2, POSE_H / 2]) * (w / POSE_W) + c


# --------------------------------------------------------------------------- crop and decoding


def test_center_scale_follows_rtmlib_padding_and_aspect_fix():
    c, s = box_center_scale(np.array([100, 50, 196, 306]), (192, 256))  # 96 x 256 -> 120 x 320 -> 240 x 320
    assert c.tolist() == [148, 178] and s.tolist() == [240, 320]
    c, s = box_center_scale(np.array([0, 0, 300, 100]), (192, 256))  # 375 x 125 -> 375 x 500
    assert c.tolist() == [150, 50] and s.tolist() == [375, 500]
    m = crop_matrix(np.array([148.0, 178.0]), np.array([240.0, 320.0]), (192, 256))
    assert np.allclose(m, [[0.8, 0, 96 - 0.8 * 148], [0, 0.8, 128 - 0.8 * 178]])
    p = np.array([123.4, 200.5])
    assert np.allclose(m[:, :2] @ p + m[:, 2], crop_pixel_of(p, [100, 50, 196, 306]))


def test_simcc_decoding_takes_argmax_over_split_ratio_and_min_score():
    sx = np.zeros((17, 384))
    sy = np.zeros((17, 512))
    sx[np.arange(17), BINS_X] = np.linspace(0.2, 0.9, 17)
    sy[np.arange(17), BINS_Y] = 0.5
    sx[3] = -1.0  # no positive response: missing
    locs, scores = decode_simcc(sx, sy)
    ok = np.arange(17) != 3
    assert np.allclose(locs[ok], np.stack([BINS_X / 2, BINS_Y / 2], 1)[ok])
    assert np.allclose(scores[ok], np.minimum(np.linspace(0.2, 0.9, 17), 0.5)[ok])
    assert np.isnan(locs[3]).all() and scores[3] == -1.0


def test_constant_model_decodes_back_to_frame_pixels_exactly(models):
    pose = RTMPose(models["const"])
    frame = np.zeros((480, 640, 3), np.uint8)
    boxes = np.array([[100.0, 50.0, 196.0, 306.0], [300.5, 20.25, 620.0, 200.0]])
    kp = pose(frame, boxes)
    for n, box in enumerate(boxes):
        want = frame_from_crop(np.stack([BINS_X / 2, BINS_Y / 2], 1), box)
        assert np.allclose(kp[n, :, :2], want, atol=1e-9)
        assert np.allclose(kp[n, :, 2], 0.9, atol=1e-6)


def test_a_point_comes_back_at_its_frame_pixel_within_the_simcc_resolution(models):
    pose = RTMPose(models["band"])
    box = np.array([130.0, 60.0, 380.0, 420.0])  # crop scale 192 / 337.5 (about 0.57)
    k = POSE_W / (360 * 1.25 * 0.75)
    frame = np.zeros((480, 640, 3), np.uint8)
    rng = np.random.default_rng(0)
    want = []
    for j in range(17):  # one dot per joint, inside that joint's band of crop rows
        crop = np.array([rng.uniform(10, POSE_W - 10), BAND * j + BAND / 2])
        p = np.round(frame_from_crop(crop, box)).astype(int)
        frame[p[1], p[0]] = 255
        want.append(p)
    kp = pose(frame, box[None])[0]
    err = np.abs(kp[:, :2] - np.array(want))
    assert (err <= 0.5 / k + 1e-9).all(), err  # half a crop pixel = one SimCC bin
    assert (kp[:, 2] > 0).all()
    kp_empty = pose(np.zeros_like(frame), box[None])[0]  # nothing bright: every joint missing
    assert np.isnan(kp_empty[:, :2]).all() and (kp_empty[:, 2] == 0).all()


def test_channel_order_rgb_by_default_bgr_as_rtmlib(models):
    box = np.array([0.0, 0.0, 153.6, 204.8])  # crop scale 1
    red, blue = np.zeros((240, 200, 3), np.uint8), np.zeros((240, 200, 3), np.uint8)
    y = round(frame_from_crop([0, BAND * 2 + 7], box)[1])
    red[y, 50] = (0, 0, 255)  # OpenCV BGR
    blue[y, 50] = (255, 0, 0)
    rgb_model, bgr_model = RTMPose(models["red"]), RTMPose(models["red"], channel_order="bgr")
    assert rgb_model(red, box[None])[0, 2, 2] > 0 and np.isnan(rgb_model(blue, box[None])[0, 2, 0])
    assert bgr_model(blue, box[None])[0, 2, 2] > 0 and np.isnan(bgr_model(red, box[None])[0, 2, 0])
    assert np.abs(rgb_model(red, box[None])[0, 2, :2] - [50, y]).max() <= 0.5  # crop scale 1: half a pixel


# --------------------------------------------------------------------------- person boxes


def test_detector_letterbox_maps_boxes_back_and_drops_low_scores(models):
    det = PersonDetector(models["det"])
    frame = np.zeros((720, 1280, 3), np.uint8)  # ratio 0.5: 640 x 360 at the top of the input
    frame[200:500, 300:420] = 255
    d = det(frame)
    assert d.shape == (2, 5)  # the 0.2 decoy is dropped
    assert np.allclose(d[0, :4], [300, 200, 420, 500], atol=2.0)  # one input pixel = 2 frame pixels
    assert np.allclose(d[1], [1000, 40, 1240, 600, 0.95], atol=1e-4)  # the decoy, divided by the ratio
    x, ratio = det.preprocess(frame)
    assert ratio == 0.5 and x.shape == (1, 3, 640, 640) and (x[0, :, 360:] == 114).all()
    rtm = PersonDetector(models["det"], kind="rtmdet")
    xr, _ = rtm.preprocess(frame)
    assert np.allclose(xr[0, :, 600, 0], (114 - np.array([103.53, 116.28, 123.675])) / [57.375, 57.12, 58.395])


def test_the_person_is_the_detection_holding_the_head(models):
    det = PersonDetector(models["det"])
    frame = np.zeros((720, 1280, 3), np.uint8)
    frame[200:500, 300:420] = 255
    head_in = np.array([330.0, 210.0, 380.0, 260.0])
    head_decoy = np.array([1050.0, 50.0, 1100.0, 100.0])
    head_none = np.array([700.0, 600.0, 750.0, 650.0])
    boxes, src = person_boxes(frame, [head_in, head_decoy, head_none], det)
    assert src == ["detector", "detector", "head_prior"]
    assert np.allclose(boxes[0], [300, 200, 420, 500], atol=2.0)
    assert np.allclose(boxes[1], [1000, 40, 1240, 600], atol=1e-3)
    assert np.allclose(boxes[2], head_prior_box(head_none, (1280, 720)))


def test_head_prior_box_and_clipping():
    hb = np.array([100.0, 50.0, 140.0, 100.0])  # s = 50, cx = 120
    assert head_prior_box(hb, (1920, 1080)).tolist() == [20.0, 37.5, 220.0, 450.0]
    assert head_prior_box(hb, (200, 300)).tolist() == [20.0, 37.5, 199.0, 299.0]


def test_box_for_head_prefers_full_containment_then_the_box_whose_top_is_at_the_head():
    hb = np.array([100.0, 100.0, 120.0, 120.0])
    dets = np.array([[90, 110, 200, 300, 0.99],  # holds half the head
                     [0, 0, 400, 400, 0.98],  # holds it all, top far above the head
                     [95, 95, 130, 300, 0.5],  # holds it all, top at the head
                     [500, 500, 600, 600, 1.0]])
    assert box_for_head(dets, hb) == 2
    assert box_for_head(dets[[0, 3]], hb) == 0
    assert box_for_head(dets[[3]], hb) is None


# --------------------------------------------------------------------------- models with other I/O


def test_models_with_other_io_are_refused(models):
    with pytest.raises(PoseError, match="not an RTMPose COCO-17"):
        RTMPose(models["det"])
    with pytest.raises(PoseError, match="not an RTMPose COCO-17"):
        RTMPose(models["joints16"])
    with pytest.raises(PoseError, match="not a person detector"):
        PersonDetector(models["band"])
    with pytest.raises(PoseError, match="not a person detector"):
        PersonDetector(models["det6"])


# --------------------------------------------------------------------------- the CLI on folders


def _run(argv, capsys):
    code = cli.main(["-q", *[str(a) for a in argv]])
    out = capsys.readouterr()
    return code, out.out, out.err


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture
def synth(tiny_dataset, tmp_path):
    root = tmp_path / "synth"
    shutil.copytree(tiny_dataset, root)
    return root


@pytest.fixture
def gfie_like(tiny_dataset, tmp_path):
    """The tiny dataset as the real GFIE ships: no extras, masks or manifest."""
    root = tmp_path / "gfie"
    shutil.copytree(tiny_dataset, root, ignore=shutil.ignore_patterns("extras", "mask", "manifest.json"))
    return root


def _expected_const(head_box: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Where the constant model's joints land for the head box's body prior (prior written out)."""
    x0, y0, x1, y1 = head_box
    s, cx = max(x1 - x0, y1 - y0), (x0 + x1) / 2
    box = np.clip([cx - 2 * s, y0 - 0.25 * s, cx + 2 * s, y0 + 8 * s], 0, [size[0] - 1, size[1] - 1] * 2)
    return frame_from_crop(np.stack([BINS_X / 2, BINS_Y / 2], 1), box)


def test_synthgaze_keypoints_are_replaced_only_with_overwrite(synth, models, capsys):
    before = _tree(synth)
    code, _, err = _run(["pose", "--root", synth, "--pose-weights", models["const"], "--split", "test"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--overwrite" in err
    assert _tree(synth) == before

    code, out, err = _run(["pose", "--root", synth, "--pose-weights", models["const"], "--split", "test",
                           "--overwrite"], capsys)
    assert code == 0, err
    after = _tree(synth)
    changed = {k for k in after if after[k] != before.get(k)}
    assert changed and all(k.startswith("extras/test/") for k in changed)  # nothing else changes
    ann = read_annotations(synth / "test_annotation.txt")
    for i in range(len(ann["scene_id"])):
        rel = f"extras/test/scene{ann['scene_id'][i]}/{ann['frame_id'][i]:04d}.json"
        new, old = json.loads(after[rel]), json.loads(before[rel])
        slot = int(ann["person_index"][i])
        size = tuple(old["image_size"])
        hb = np.array([ann[c][i] for c in ("h_x_min", "h_y_min", "h_x_max", "h_y_max")])
        kp = np.array(new["persons"][slot]["keypoints_2d_detected"], dtype=float)
        assert np.allclose(kp[:, :2], _expected_const(hb, size), atol=1e-3) and np.allclose(kp[:, 2], 0.9)
        assert new["persons"][slot]["pose_box_source"] == "head_prior"
        # every other key is kept, in its order
        assert [k for k in new if k != "pose_stage"] == list(old)
        for k in old:
            if k not in ("persons", SEAL_KEY):
                assert new[k] == old[k]
        assert new[SEAL_KEY] != old[SEAL_KEY]  # sealed again over the new content
        for p_new, p_old in zip(new["persons"], old["persons"], strict=True):
            assert {k: v for k, v in p_new.items() if k not in ("keypoints_2d_detected", "pose_box",
                                                                "pose_box_source")} == \
                {k: v for k, v in p_old.items() if k != "keypoints_2d_detected"}
    ds = GFIEDataset(synth, "test", DataConfig(head_crop_size=None), train=False)
    assert ds.sample(0)["keypoints_valid"].any()
    report = check_dataset(synth, progress=False)  # the frames stay verifiable
    assert report.corrupt == [] and report.n_failures == 0

    # a rerun resumes: nothing to do, nothing rewritten
    code, out, _ = _run(["pose", "--root", synth, "--pose-weights", models["const"], "--split", "test"], capsys)
    assert code == 0 and json.loads(out)["skipped"] == json.loads(out)["frames"] and _tree(synth) == after


def test_gfie_folder_gets_new_extras_that_the_loader_reads(gfie_like, models, capsys):
    before = _tree(gfie_like)
    code, out, err = _run(["pose", "--root", gfie_like, "--pose-weights", models["band"], "--det-weights",
                           models["det"]], capsys)
    assert code == 0, err
    counts = json.loads(out)
    after = _tree(gfie_like)
    assert {k for k in after if k not in before} == {k for k in after if k.startswith("extras/")}
    assert all(after[k] == before[k] for k in before)  # GFIE's own files do not change
    n_frames = 0
    for split in ("train", "valid", "test"):
        ann = read_annotations(gfie_like / f"{split}_annotation.txt")
        frames = {(int(s), int(f)) for s, f in zip(ann["scene_id"], ann["frame_id"], strict=True)}
        n_frames += len(frames)
        for s, f in frames:
            ex = read_extras(gfie_like / "extras" / split / f"scene{s}" / f"{f:04d}.json")
            slots = sorted(int(p) for p, s2, f2 in zip(ann["person_index"], ann["scene_id"], ann["frame_id"],
                                                       strict=True) if (s2, f2) == (s, f))
            assert len(ex["persons"]) == max(slots) + 1
            assert all(len(ex["persons"][k]["keypoints_2d_detected"]) == 17 for k in slots)
            assert ex["pose_stage"]["detector"] == "det.onnx"
    assert counts["frames"] == counts["written"] == n_frames
    ds = GFIEDataset(gfie_like, "train", DataConfig(head_crop_size=None), train=False)
    assert ds.sample(0)["keypoints"].shape == (13, 2)


def test_an_unreadable_image_stops_the_run_whole_and_a_rerun_resumes(gfie_like, models, capsys):
    ann = read_annotations(gfie_like / "train_annotation.txt")
    bad = gfie_like / "rgb" / "train" / f"scene{ann['scene_id'][-1]}" / f"{ann['frame_id'][-1]:04d}.jpg"
    good = bad.read_bytes()
    bad.write_bytes(b"not a jpeg")
    code, _, err = _run(["pose", "--root", gfie_like, "--pose-weights", models["const"], "--split", "train"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "cannot read image" in err and str(bad) in err
    written = sorted((gfie_like / "extras").rglob("*.json"))
    assert written and not list((gfie_like / "extras").rglob("*.tmp"))
    for p in written:
        assert len(read_extras(p)["persons"][0]["keypoints_2d_detected"]) == 17
    bad.write_bytes(good)
    code, out, _ = _run(["pose", "--root", gfie_like, "--pose-weights", models["const"], "--split", "train"], capsys)
    counts = json.loads(out)
    assert code == 0 and counts["skipped"] == len(written) and counts["written"] == counts["frames"] - len(written)


def test_compare_reports_pck_and_writes_no_extras(synth, models, tmp_path, capsys):
    before = _tree(synth)
    report = tmp_path / "cmp.json"
    code, out, err = _run(["pose", "--root", synth, "--pose-weights", models["band"], "--compare", "--report", report,
                           "--split", "train"], capsys)
    assert code == 0, err
    assert _tree(synth) == before
    r = json.loads(report.read_text())
    assert r["pck_threshold"] == 0.05 and len(r["estimator"]["per_joint"]) == 17 and r["persons"] > 0
    sim = r["synthgaze_detector_like"]
    assert sim["pck"] > r["estimator"]["pck"]  # the synthetic detector sits near the truth; the dot model does not
    assert "PCK@0.05" in out and "left_shoulder" in out


def test_pck_summary_known_answer():
    err = [np.array([1.0, 4.0, np.nan, np.inf] + [np.nan] * 13)]
    norm = [np.array([40.0, 40.0, np.nan, 40.0] + [np.nan] * 13)]  # threshold 2 px; joint 2 unlabelled
    valid = [np.array([True, False, True, False] + [False] * 13)]
    s = _summary(err, norm, valid)
    assert s["joints"] == 3 and s["pck"] == pytest.approx(1 / 3) and s["mean_px"] == pytest.approx(2.5)
    assert s["missing"] == 1 and s["valid_fraction"] == pytest.approx(1 / 3)
    assert s["per_joint"]["nose"]["pck"] == 1.0 and s["per_joint"]["left_eye"]["pck"] == 0.0
    assert s["per_joint"]["right_eye"]["pck"] is None


@pytest.mark.parametrize("case", ["missing_weights", "other_io", "det_other_io", "bad_split", "absent_split",
                                  "not_gfie", "no_onnxruntime"])
def test_bad_input_is_one_line_and_writes_nothing(case, synth, models, capsys, monkeypatch, tmp_path):
    argv = ["pose", "--root", synth, "--pose-weights", models["const"], "--overwrite"]
    want = {"missing_weights": "do not exist", "other_io": "not an RTMPose", "det_other_io": "not a person detector",
            "bad_split": "--split must be one of", "absent_split": "has no test_annotation.txt",
            "not_gfie": "not a GFIE-layout folder", "no_onnxruntime": "pip install 'synthgaze[pose]'"}[case]
    if case == "missing_weights":
        argv[4] = tmp_path / "none.onnx"
    elif case == "other_io":
        argv[4] = models["det"]
    elif case == "det_other_io":
        argv += ["--det-weights", models["const"]]
    elif case == "bad_split":
        argv += ["--split", "val"]
    elif case == "absent_split":
        (synth / "test_annotation.txt").unlink()
        argv += ["--split", "test"]
    elif case == "not_gfie":
        argv[2] = tmp_path
    elif case == "no_onnxruntime":
        monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import fails as when not installed
    before = _tree(synth)
    code, _, err = _run(argv, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and want in err, err
    assert "Traceback" not in err and _tree(synth) == before


def test_extras_round_trip_keeps_the_generator_bytes(tiny_dataset, tmp_path):
    from gfie.extras import write_extras

    src = next((tiny_dataset / "extras").rglob("*.json"))
    write_extras(tmp_path / "x.json", read_extras(src))
    assert (tmp_path / "x.json").read_bytes() == src.read_bytes()


def test_cuda_without_onnxruntime_gpu_is_one_line(models, capsys):
    import onnxruntime

    if "CUDAExecutionProvider" in onnxruntime.get_available_providers():
        pytest.skip("onnxruntime-gpu is installed")
    with pytest.raises(PoseError, match="onnxruntime-gpu"):
        RTMPose(models["const"], device="cuda")


def test_jpeg_frame_with_a_known_feature(models, tmp_path):
    """The whole read path on a real JPEG file: a bright blob comes back near its pixel."""
    frame = np.zeros((360, 640, 3), np.uint8)
    box = np.array([200.0, 40.0, 353.6, 244.8])  # crop scale 1
    p = np.round(frame_from_crop([60, BAND * 5 + 7], box)).astype(int)
    cv2.circle(frame, (int(p[0]), int(p[1])), 2, (255, 255, 255), -1)
    path = tmp_path / "f.jpg"
    cv2.imwrite(str(path), frame, [cv2.IMWRITE_JPEG_QUALITY, 95])
    kp = RTMPose(models["band"])(cv2.imread(str(path)), box[None])[0]
    assert np.abs(kp[5, :2] - p).max() <= 1.0


def test_compare_checks_its_report_path_before_comparing(synth, models, tmp_path, capsys, monkeypatch):
    import gtd.pose_compare

    def never(*args, **kwargs):
        raise AssertionError("the comparison ran before its --report path was checked")

    monkeypatch.setattr(gtd.pose_compare, "compare_pose", never)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for report, msg in ((a_file / "cmp.json", "is a file, not a folder"), (tmp_path, "is a folder")):
        code, _, err = _run(["pose", "--root", synth, "--pose-weights", models["band"], "--compare", "--report",
                             report, "--split", "train"], capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1 and msg in err, err
    assert a_file.read_text() == "x"


def test_input_sizes_read_from_an_onnx_file_are_bounded(tmp_path):
    big = constant_pose_model(tmp_path / "big.onnx", np.zeros(17, int), np.zeros(17, int), input_hw=(5000, 40000))
    with pytest.raises(PoseError, match=r"big.onnx: the model's input is 40000x5000 pixels, more than the 4096"):
        RTMPose(big)
    with pytest.raises(PoseError, match=r"det.onnx: the model's input is 9000x9000 pixels"):
        PersonDetector(detector_model(tmp_path / "det.onnx", size=9000))
