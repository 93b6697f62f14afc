"""Evaluation protocol on generated frames: the oracle recovers known targets through retrieval
from the rendered, Kinect-like depth (``tiny_dataset``); the command's outputs and refusals on
a dataset drawn with NumPy (``gfie_dataset``)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gtd import metrics
from gtd.data import DataConfig, GFIEDataset
from gtd.evaluate import evaluate_baseline, evaluate_model, summarize


@pytest.fixture(scope="module")
def test_split(tiny_dataset):
    return GFIEDataset(tiny_dataset, "train", DataConfig(keypoints=None, head_crop_size=None), train=False)


def test_oracle_recovers_known_targets(test_split):
    rows = evaluate_baseline("oracle", test_split, progress=False)
    d = np.array([r["dist_3d"] for r in rows])
    a = np.array([r["angle_deg"] for r in rows])
    assert len(rows) == len(test_split) > 10
    # retrieval from the (noisy, Kinect-like) depth with the true gaze lands on the target,
    # within the footprint of a few pixels at the target's depth (160x90 frames here)
    fx = test_split.load_eval(0)["intrinsics"][0]
    footprint = np.array([test_split.load_eval(r["index"])["target_xyz"][2] for r in rows]) / fx
    assert np.median(d / footprint) < 1.5, np.sort(d / footprint)
    assert np.mean(d / footprint < 4) > 0.8
    assert np.median(a) < 1.0, np.sort(a)
    s = summarize(rows)
    assert s["auc"] > 0.95 and s["dist_2d"] < 0.03 and s["n"] == len(rows)


def test_baselines_are_far_worse_than_oracle(test_split):
    oracle = summarize(evaluate_baseline("oracle", test_split, progress=False))
    for kind in ("center", "random"):
        s = summarize(evaluate_baseline(kind, test_split, seed=1, progress=False))
        assert s["dist_3d"] > 5 * oracle["dist_3d"] and s["angle_deg"] > 10 * oracle["angle_deg"], (kind, s)


def test_random_predictor_is_seeded(test_split):
    a = evaluate_baseline("random", test_split, seed=3, max_samples=5, progress=False)
    b = evaluate_baseline("random", test_split, seed=3, max_samples=5, progress=False)
    c = evaluate_baseline("random", test_split, seed=4, max_samples=5, progress=False)
    assert a == b and a != c


def test_evaluate_cli_writes_json_and_rows(gfie_dataset, tmp_path):
    out, rows = tmp_path / "m.json", tmp_path / "rows.csv"
    r = subprocess.run([sys.executable, "-m", "gtd", "-q", "evaluate", "--root", str(gfie_dataset),
                        "--split", "test", "--predictor", "oracle", "--out", str(out),
                        "--per-sample", str(rows)], capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    m = json.loads(out.read_text())
    assert {"dist_3d", "angle_deg", "auc", "dist_2d", "n"} <= set(m) and m["n"] > 0
    assert len(rows.read_text().strip().splitlines()) == m["n"] + 1
    # beside each mean, its interval over the test layouts, and the counts
    scenes = np.unique(GFIEDataset(gfie_dataset, "test", DataConfig(keypoints=None, head_crop_size=None),
                                   train=False).columns["scene_id"])
    assert m["n_rows"] == m["n"] and m["n_layouts"] == len(scenes)
    for k in ("dist_3d", "angle_deg", "auc", "dist_2d"):
        if len(scenes) > 1:
            lo, hi = m[f"{k}_ci"]
            assert lo <= hi and lo - 1e-12 <= m[k] <= hi + 1e-12 or k == "auc", (k, m)
        else:
            assert m[f"{k}_ci"] is None
    # the default print is a table for a person: a line per metric with its mean, then the counts
    lines = r.stdout.splitlines()
    assert lines[0].split() == ["predictor", "oracle"] and not r.stdout.lstrip().startswith("{")
    row = next(line for line in lines if line.startswith("3D distance (m)"))
    assert f"{m['dist_3d']:.3f}" in row
    layouts = "1 layout" if m["n_layouts"] == 1 else f"{m['n_layouts']} layouts"
    assert f"{m['n']} samples, {layouts} (intervals" in r.stdout
    r = subprocess.run([sys.executable, "-m", "gtd", "-q", "evaluate", "--root", str(gfie_dataset),
                        "--split", "test", "--predictor", "oracle", "--json"],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == m  # --json: the printed line is the same summary


@pytest.mark.parametrize("args, msg", [
    (["--predictor", "nope.pt"], "does not exist"),
    (["--predictor", "oracle", "--split", "nosuch"], "nosuch_annotation.txt"),
])
def test_evaluate_cli_bad_input_one_line(gfie_dataset, args, msg):
    r = subprocess.run([sys.executable, "-m", "gtd", "-q", "evaluate", "--root", str(gfie_dataset), *args],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and msg in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("damage, msg", [("cut", "truncated JPEG"), ("bomb", "more than 67108864 pixels")])
def test_evaluate_cli_names_a_truncated_jpeg_before_computing(damage, msg, gfie_dataset, tmp_path):
    import shutil

    from gfie import annotations as gfie_annotations
    from gfie import layout
    from tests.gfie.test_gfie import claim_size

    root = tmp_path / "data"
    shutil.copytree(gfie_dataset, root)
    rows = gfie_annotations.read_annotations(root / layout.annotation_file("test"))
    jpg = layout.frame_file(root, "rgb", "test", int(rows["scene_id"][-1]), int(rows["frame_id"][-1]), ".jpg")
    data = jpg.read_bytes()
    jpg.write_bytes(data[:-200] if damage == "cut" else claim_size(data, 30000, 30000))
    out = tmp_path / "m.json"
    r = subprocess.run([sys.executable, "-m", "gtd", "-q", "evaluate", "--root", str(root), "--split", "test",
                        "--predictor", "oracle", "--out", str(out)], capture_output=True, text=True, check=False)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert str(jpg) in lines[0] and msg in lines[0]
    assert not out.exists()


def test_evaluate_cli_rejects_non_checkpoint(gfie_dataset, tmp_path):
    bad = tmp_path / "model.pt"
    bad.write_bytes(b"\x00not a checkpoint")
    r = subprocess.run([sys.executable, "-m", "gtd", "-q", "evaluate", "--root", str(gfie_dataset),
                        "--predictor", str(bad)], capture_output=True, text=True, check=False)
    assert r.returncode == 2 and "cannot read checkpoint" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_on_sample_hook_sees_what_was_scored(test_split):
    seen = []
    rows = evaluate_baseline("oracle", test_split, max_samples=6, progress=False, on_sample=seen.append)
    assert [p["row"] for p in seen] == rows and [p["index"] for p in seen] == list(range(6))
    for p in seen:
        r, ev = p["row"], test_split.load_eval(p["index"])
        assert p["heatmap"].shape == (64, 64)
        np.testing.assert_allclose(p["gaze"], ev["gaze_vec"])  # the oracle's gaze is the truth
        assert p["point"].tolist() == [r["pred_X"], r["pred_Y"], r["pred_Z"]]
        assert p["direction"].tolist() == [r["pred_gx"], r["pred_gy"], r["pred_gz"]]
        assert metrics.dist_2d(p["heatmap"], ev["target_uv"]) == r["dist_2d"]


@pytest.mark.slow
def test_on_sample_hook_of_models(tiny_dataset, full_checkpoint, gaze_checkpoint):
    from gtd.checkpoint import model_from_checkpoint, read_checkpoint

    for path, kind in ((full_checkpoint, "full"), (gaze_checkpoint, "gaze")):
        ck = read_checkpoint(path)
        assert ck["kind"] == kind
        ds = GFIEDataset(tiny_dataset, "test", DataConfig(**ck["data_config"]), train=False)
        seen = []
        rows = evaluate_model(model_from_checkpoint(ck), ds, kind, batch_size=4, max_samples=5,
                              progress=False, on_sample=seen.append)
        assert [p["row"] for p in seen] == rows and len(rows) == min(5, len(ds)) > 0
        for p in seen:
            angle = metrics.angle_error_deg(p["gaze"], ds.load_eval(p["index"])["gaze_vec"])
            assert angle == pytest.approx(p["row"]["gaze_angle_deg"], abs=1e-3)
            if kind == "full":
                assert p["heatmap"].ndim == 2 and "gaze_angle_deg" in p["row"] and "dist_3d" in p["row"]
                target_uv = ds.load_eval(p["index"])["target_uv"]
                assert metrics.dist_2d(p["heatmap"], target_uv) == p["row"]["dist_2d"]
            else:
                assert p["heatmap"] is None and p["point"] is None
                assert set(p["row"]) == {"index", "scene_id", "gaze_angle_deg"}  # the scene: for intervals
