"""The four-panel figure: sample selection, panels with known pixels, and the visualize command."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
import trimesh

from gtd.data import DataConfig, GFIEDataset
from gtd.evaluate import evaluate_baseline
from gtd.visualize import (
    EYE_BGR,
    JOINT_RADIUS,
    LEGEND_LINE,
    PANEL_HEIGHT,
    PANEL_LEGENDS,
    PRED_BGR,
    TRUE_BGR,
    PredictionKeeper,
    VisualizeError,
    compose_figure,
    depth_panel,
    display_dataset,
    joint_color,
    legend,
    load_view,
    scene_panel,
    skeleton_panel,
    skeleton_pixels,
)
from tests.gtd.conftest import user_folder


def _pred(i: int, **row) -> dict:
    return {"index": i, "heatmap": np.zeros((4, 4)), "gaze": np.zeros(3), "point": np.zeros(3),
            "direction": np.zeros(3), "row": {"index": i, **row}}


def test_keeper_keeps_the_worst_best_and_random():
    values = [0.5, 3.0, 1.0, 3.0, 0.1, 2.0]
    for select, want in (("worst", [1, 3, 5]), ("best", [4, 0, 2])):
        k = PredictionKeeper(3, select, "dist_3d")
        for i, v in enumerate(values):
            k(_pred(i, dist_3d=v, auc=v / 4))
        assert [p["index"] for p in k.selected()] == want, select  # ties: the lower row first
    k = PredictionKeeper(2, "worst", "auc")  # higher AUC is better: the worst are the lowest
    for i, v in enumerate(values):
        k(_pred(i, auc=v / 4))
    assert [p["index"] for p in k.selected()] == [4, 0]
    picks = []
    for _ in range(2):
        k = PredictionKeeper(3, "random", n_total=len(values), seed=5)
        for i, v in enumerate(values):
            k(_pred(i, dist_3d=v))
        picks.append([p["index"] for p in k.selected()])
    assert picks[0] == picks[1] == sorted(picks[0]) and len(set(picks[0])) == 3
    with pytest.raises(VisualizeError, match="--by"):
        PredictionKeeper(1, "worst", "dist_3d")(_pred(0, gaze_angle_deg=3.0))
    with pytest.raises(VisualizeError):
        PredictionKeeper(0)


# A skeleton with known placement: joints 0 (nose), 5, 6 (shoulders), 11, 12 (hips); the rest missing.
KP = np.zeros((13, 2), dtype=np.float32)
KP[[0, 5, 6, 11, 12]] = [[0.0, -0.6], [-0.5, 0.0], [0.5, 0.0], [-0.3, 1.0], [0.3, 1.0]]
VALID = np.zeros(13, dtype=bool)
VALID[[0, 5, 6, 11, 12]] = True


def test_skeleton_pixels_known_answer():
    # box around the joints and the neck: x -0.5..0.5, y -0.6..1.0 -> extent 1.6, centre (0, 0.2);
    # scale 0.8 * 240 / 1.6 = 120 px per neck-hip distance, centred at (120, 120)
    px = skeleton_pixels(KP, VALID, 240)
    np.testing.assert_allclose(px[[0, 5, 6, 11, 12]], [[120, 24], [60, 96], [180, 96], [84, 216], [156, 216]])


def test_skeleton_panel_draws_joints_where_the_keypoints_say():
    img = skeleton_panel(KP, VALID, 240)
    assert img.shape == (240, 240, 3)
    for j, (x, y) in zip([0, 5, 6, 11, 12], [[120, 24], [60, 96], [180, 96], [84, 216], [156, 216]]):
        assert tuple(img[y, x]) == joint_color(j), j
    assert joint_color(5) != joint_color(6)  # left and right differ
    # a missing joint is not drawn and does not move the others: where joint 9 would be stays black
    kp = KP.copy()
    kp[9] = [0.9, 0.9]
    other = skeleton_panel(kp, VALID, 240)
    assert np.array_equal(other, img) and other[120 + 84, 120 + 108].tolist() == [0, 0, 0]
    assert skeleton_panel(None, None, 100).shape == (100, 100, 3)


def test_skeleton_panel_of_a_dataset_sample(tiny_dataset):
    ds = GFIEDataset(tiny_dataset, "train", DataConfig(image_size=32, head_crop_size=None), train=False)
    checked = 0
    for i in range(4):
        s = ds.sample(i)
        kp, valid = s["keypoints"].numpy(), s["keypoints_valid"].numpy()
        img = skeleton_panel(kp, valid, PANEL_HEIGHT)
        px = skeleton_pixels(kp, valid, PANEL_HEIGHT)
        for j in np.flatnonzero(valid):
            others = [k for k in np.flatnonzero(valid) if k != j]
            if min(np.linalg.norm(px[others] - px[j], axis=1), default=99) < 2 * JOINT_RADIUS + 2:
                continue  # another joint's disc overlaps this one
            x, y = np.round(px[j]).astype(int)
            assert tuple(img[y, x]) == joint_color(int(j)), (i, j)
            checked += 1
    assert checked >= 10


def test_scene_panel_marks_the_targets_and_overlays_the_heatmap():
    scene = np.zeros((90, 160, 3), dtype=np.uint8)
    size = (320, 180)
    eye, target, pred = np.array([0.25, 0.5]), np.array([0.75, 0.5]), np.array([0.5, 0.2])
    img = scene_panel(scene, None, eye, target, pred, None, size)
    assert img.shape == (180, 320, 3)
    assert tuple(img[90, 240]) == TRUE_BGR and tuple(img[36, 160]) == PRED_BGR
    assert tuple(img[90, 80]) == EYE_BGR
    assert tuple(img[150, 20]) == (0, 0, 0)
    heat = np.zeros((64, 64), dtype=np.float32)
    heat[51, 51] = 1.0  # a peak at (0.8, 0.8) of the image
    img = scene_panel(scene, heat, np.array([0.1, 0.1]), np.array([0.1, 0.9]), None, None, size)
    b, _, r = img[int(0.8 * 180), int(0.8 * 320)].astype(int)
    assert r > 100 and r > b  # JET's hot end, over a black scene
    assert tuple(img[30, 300]) == (0, 0, 0)  # no heat: the scene shows through


def test_depth_panel_keeps_invalid_black_and_pixels_square():
    d = np.array([[1.0, 0.0], [2.0, 3.0]], dtype=np.float32)
    img = depth_panel(d, (4, 4))
    assert img.shape == (4, 4, 3)
    assert not img[:2, 2:].any()  # the invalid pixel, upscaled by nearest neighbour
    assert all(img[r, c].any() for r, c in [(0, 0), (3, 0), (3, 3)])
    assert (img[:2, :2] == img[0, 0]).all()


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gtd", "-q", "visualize", *args], capture_output=True,
                          text=True, check=False)


def test_visualize_center_writes_figures_and_plys(tiny_dataset, tmp_path):
    out = tmp_path / "viz"
    r = _run("--root", str(tiny_dataset), "--split", "train", "--predictor", "center", "--out", str(out),
             "--n", "3", "--ply")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "visualize.json").read_text())
    ds = GFIEDataset(tiny_dataset, "train", DataConfig(keypoints=None, head_crop_size=None), train=False)
    rows = evaluate_baseline("center", ds, progress=False)
    worst = sorted(rows, key=lambda r: (-r["dist_3d"], r["index"]))[:3]
    assert [s["index"] for s in m["samples"]] == [r["index"] for r in worst]
    assert m["n_evaluated"] == len(rows) and m["summary"]["n"] == len(rows)
    for s, row in zip(m["samples"], worst, strict=True):
        fig = cv2.imread(str(out / s["figure"]))
        assert fig is not None and fig.shape[0] == 26 + PANEL_HEIGHT + 4
        assert s["dist_3d"] == row["dist_3d"]
        # the rays file: from the annotated eye to the annotated target and to the retrieved target
        ev = ds.load_eval(s["index"])
        rays = trimesh.load(out / s["ply"][1], process=False)
        ends = [rays.vertices[e.points] for e in rays.entities]
        np.testing.assert_allclose(ends[0], [ev["eye_xyz"], ev["target_xyz"]], atol=1e-5)
        np.testing.assert_allclose(ends[1], [ev["eye_xyz"], [row["pred_X"], row["pred_Y"], row["pred_Z"]]],
                                   atol=1e-5)
        cloud = trimesh.load(out / s["ply"][0])
        assert len(cloud.vertices) == int((ev["depth"] > 0).sum())  # every valid pixel of 160 x 90
    assert cv2.imread(str(out / "contact_sheet.png")) is not None
    # rerunning refuses to replace the previous output without --overwrite, and replaces it with it
    again = ("--root", str(tiny_dataset), "--split", "train", "--predictor", "oracle", "--out", str(out),
             "--n", "2", "--select", "random")
    r = _run(*again)
    assert r.returncode == 2 and "--overwrite" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert len(json.loads((out / "visualize.json").read_text())["samples"]) == 3
    r = _run(*again, "--overwrite")
    assert r.returncode == 0, r.stderr
    assert len(json.loads((out / "visualize.json").read_text())["samples"]) == 2
    assert not list(out.glob("*.ply"))


@pytest.mark.slow
def test_visualize_a_checkpoint(tiny_dataset, full_checkpoint, gaze_checkpoint, tmp_path):
    out = tmp_path / "viz"
    r = _run("--root", str(tiny_dataset), "--split", "train", "--predictor", str(full_checkpoint),
             "--out", str(out), "--n", "2", "--select", "best", "--by", "angle_deg", "--max-samples", "10")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "visualize.json").read_text())
    assert m["kind"] == "full" and m["n_evaluated"] == 10 and len(m["samples"]) == 2
    assert m["samples"][0]["angle_deg"] <= m["samples"][1]["angle_deg"]
    r = _run("--root", str(tiny_dataset), "--split", "train", "--predictor", str(gaze_checkpoint),
             "--out", str(tmp_path / "g"))
    assert r.returncode == 2 and "predicts no heatmap" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "g").exists()


@pytest.mark.slow
def test_visualize_takes_the_predictors_evaluate_takes(tiny_dataset, gaze_checkpoint, tmp_path):
    """The one --predictor grammar: the key-point MLP and a gaze-stage checkpoint's cone, which
    visualize used to refuse, are drawn as evaluate scores them."""
    for spec, name in (("kp-mlp", "kp-mlp"), (f"cone:{gaze_checkpoint}", None)):
        out = tmp_path / spec.split(":")[0]
        r = _run("--root", str(tiny_dataset), "--split", "train", "--predictor", spec, "--out", str(out),
                 "--n", "1", "--max-samples", "4")
        assert r.returncode == 0, r.stderr
        m = json.loads((out / "visualize.json").read_text())
        assert m["n_evaluated"] == 4 and len(m["samples"]) == 1 and "dist_3d" in m["summary"]
        assert m["predictor"] == (name or f"cone:{m['predictor'][5:]}") and m["predictor"].startswith(spec[:5])


def test_visualize_bad_input_is_one_line_and_writes_nothing(tiny_dataset, tmp_path):
    base = ["--root", str(tiny_dataset), "--split", "train", "--predictor", "oracle"]
    foreign = tmp_path / "data"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    a_file = tmp_path / "file.png"
    a_file.write_text("x")
    for extra, msg in ((["--out", str(tmp_path / "a"), "--n", "0"], "n must be >= 1"),
                       (["--out", str(foreign)], "did not write"),
                       (["--out", str(a_file)], "not a folder"),
                       (["--out", str(tmp_path / "b"), "--split", "nosuch"], "nosuch_annotation.txt")):
        r = _run(*base, *extra)
        assert r.returncode == 2, (extra, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and msg in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    assert [p.name for p in foreign.iterdir()] == ["keep.txt"] and a_file.read_text() == "x"


def test_visualize_without_opengl_says_so_in_one_line(tiny_dataset, tmp_path):
    import os

    env = {**os.environ, "PYOPENGL_PLATFORM": "nosuchplatform"}
    r = subprocess.run([sys.executable, "-m", "gtd", "-q", "visualize", "--root", str(tiny_dataset),
                        "--split", "train", "--predictor", "oracle", "--out", str(tmp_path / "v")],
                       capture_output=True, text=True, env=env, check=False)
    assert r.returncode == 2 and "needs OpenGL" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "v").exists()


def test_a_folder_merely_holding_a_visualize_json_is_refused_and_kept(tiny_dataset, tmp_path):
    out = tmp_path / "viz"
    mine = user_folder(out, "visualize.json", '{"samples": []}')
    base = ["--root", str(tiny_dataset), "--split", "train", "--predictor", "oracle", "--out", str(out),
            "--n", "1", "--max-samples", "4"]
    r = _run(*base)
    assert r.returncode == 2 and "did not write" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert {n: (out / n).read_text() for n in mine} == mine


def _has(img: np.ndarray, bgr: tuple[int, int, int]) -> bool:
    return bool(np.all(img == np.array(bgr, dtype=np.uint8), axis=-1).any())


def test_legend_draws_every_entry_at_the_bottom_left():
    img = np.full((PANEL_HEIGHT, 300, 3), 200, dtype=np.uint8)
    entries = PANEL_LEGENDS["scene"]
    legend(img, entries)
    top = PANEL_HEIGHT - LEGEND_LINE * len(entries) - 6
    assert np.all(img[:top] == 200)  # nothing above the legend box
    box = img[top:, :40]
    assert all(_has(box, color) for _, color, _ in entries)
    with pytest.raises(ValueError, match="symbol"):
        legend(img, [("star", (1, 2, 3), "x")])


def test_every_panel_of_the_figure_has_its_legend(tiny_dataset):
    ds = GFIEDataset(tiny_dataset, "test", DataConfig(keypoints="detected", head_crop_size=None), train=False)
    seen = []
    evaluate_baseline("center", ds, max_samples=1, progress=False, on_sample=seen.append)
    view = load_view(ds, display_dataset(ds), 0)
    fig = compose_figure(view, seen[0], None)
    h, w = view.scene.shape[:2]
    pw = round(PANEL_HEIGHT * w / h)
    gap, bar = 4, 26
    x, widths = gap, [pw, PANEL_HEIGHT, pw, fig.shape[1] - 3 * pw // 1 - PANEL_HEIGHT - 5 * gap + pw]
    assert set(PANEL_LEGENDS) == {"depth", "pose", "scene", "cloud"}
    for name, width in zip(("depth", "pose", "scene", "cloud"), widths, strict=True):
        entries = PANEL_LEGENDS[name]
        box = fig[bar + PANEL_HEIGHT - LEGEND_LINE * len(entries) - 3:bar + PANEL_HEIGHT, x:x + 30]
        colours = [c for s, c, _ in entries if s != "ramp" and c != (0, 0, 0)]
        assert all(_has(box, c) for c in colours), name
        assert _has(box, (16, 16, 16)), name  # the legend's box
        x += width + gap
    assert {c for _, c, _ in PANEL_LEGENDS["pose"]} >= {joint_color(1), joint_color(2)}  # left, right
    assert [c for _, c, _ in PANEL_LEGENDS["cloud"]] == [TRUE_BGR, PRED_BGR]
