"""Evaluation protocol on generated frames: the oracle recovers known targets through retrieval."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gtd.data import DataConfig, GFIEDataset
from gtd.evaluate import evaluate_baseline, summarize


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


def test_evaluate_cli_writes_json_and_rows(tiny_dataset, tmp_path):
    out, rows = tmp_path / "m.json", tmp_path / "rows.csv"
    r = subprocess.run([sys.executable, "-m", "gtd", "-q", "evaluate", "--root", str(tiny_dataset),
                        "--split", "test", "--predictor", "oracle", "--out", str(out),
                        "--per-sample", str(rows)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    m = json.loads(out.read_text())
    assert {"dist_3d", "angle_deg", "auc", "dist_2d", "n"} <= set(m) and m["n"] > 0
    assert len(rows.read_text().strip().splitlines()) == m["n"] + 1


@pytest.mark.parametrize("args, msg", [
    (["--predictor", "nope.pt"], "does not exist"),
    (["--predictor", "oracle", "--split", "nosuch"], "nosuch_annotation.txt"),
])
def test_evaluate_cli_bad_input_one_line(tiny_dataset, args, msg):
    r = subprocess.run([sys.executable, "-m", "gtd", "-q", "evaluate", "--root", str(tiny_dataset), *args],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and msg in r.stderr and "Traceback" not in r.stderr


def test_evaluate_cli_rejects_non_checkpoint(tiny_dataset, tmp_path):
    bad = tmp_path / "model.pt"
    bad.write_bytes(b"\x00not a checkpoint")
    r = subprocess.run([sys.executable, "-m", "gtd", "-q", "evaluate", "--root", str(tiny_dataset),
                        "--predictor", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2 and "cannot read checkpoint" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
