"""The evaluation report: known-answer groupings, and a report whose numbers are metrics.json's."""

from __future__ import annotations

import base64
import csv
import datetime
import json
import re
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from gtd.report import (
    HIST_BINS,
    REPORT_WORST,
    distance_bin,
    gaze_yaw_deg,
    group_stats,
    sample_attributes,
    yaw_class,
)
from tests.gtd.conftest import user_folder


def test_gaze_yaw_relative_to_the_camera():
    eye = np.array([[0.0, 0.0, 3.0]] * 4 + [[1.0, 0.0, 3.0]])
    target = np.array([[0.0, 0.5, 2.0],  # towards the camera (and down): front
                       [0.0, 0.0, 4.0],  # straight away: back
                       [1.0, 0.0, 3.0],  # sideways
                       [-1.0, 0.0, 2.0],  # 45 degrees off the camera direction
                       [1.0, -1.0, 3.0]])  # vertical: counted as 90
    np.testing.assert_allclose(gaze_yaw_deg(eye, target), [0.0, 180.0, 90.0, 45.0, 90.0], atol=1e-9)
    assert [yaw_class(y) for y in (0.0, 59.9, 60.0, 119.9, 120.0, 180.0)] == [
        "front", "front", "side", "side", "back", "back"]


def test_distance_bins_and_group_stats():
    assert [distance_bin(d) for d in (0.2, 2.0, 2.49, 2.5)] == [
        "0.0-0.5 m", "2.0-2.5 m", "2.0-2.5 m", "2.5-3.0 m"]
    g = group_stats({"m": np.array([1.0, 2.0, 3.0, 4.0, 10.0])}, ["b", "a", "b", "a", "c"], "activity")
    assert g["labels"] == ["a", "b", "c"] and g["n"] == [2, 2, 1]
    assert g["mean"]["m"] == [3.0, 2.0, 10.0]
    np.testing.assert_allclose(g["sem"]["m"][:2], [1.0, 1.0])  # std(ddof=1) / sqrt(2) of two values 2 apart
    assert g["sem"]["m"][2] is None  # a group of one has no standard error (and no error bar)
    y = group_stats({"m": np.arange(3.0)}, ["back", "front", "side"], "yaw_class")
    assert y["labels"] == ["front", "side", "back"] and y["mean"]["m"] == [1.0, 2.0, 0.0]


def _evaluate(root, out, *extra):
    args = [sys.executable, "-m", "gtd", "-q", "evaluate", "--root", str(root), "--split", "train",
            "--out", str(out / "metrics.json"), "--per-sample", str(out / "rows.csv"),
            "--report", str(out / "report"), *extra]
    return subprocess.run(args, capture_output=True, text=True, check=False)


def _rows(path):
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in r.items() if v not in ("",)} for r in csv.DictReader(f)]


def test_report_numbers_are_those_of_metrics_json(tiny_dataset, tmp_path):
    from gtd.data import DataConfig, GFIEDataset

    r = _evaluate(tiny_dataset, tmp_path, "--predictor", "center")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    rep = tmp_path / "report"
    data = json.loads((rep / "report.json").read_text())
    assert data["summary"] == m
    page = (rep / "index.html").read_text()
    shown = dict(re.findall(r'<tr data-metric="(\w+)"><th>[^<]*</th><td data-value="([^"]+)"', page))
    assert set(shown) == {"dist_3d", "angle_deg", "auc", "dist_2d"}
    assert all(float(v) == m[k] for k, v in shown.items())
    # one self-contained page: every picture inline (a PNG data URI), no other file beside it
    assert sorted(p.name for p in rep.iterdir()) == ["index.html", "report.json"]
    imgs = dict(re.findall(r'<img data-name="([^"]+)" alt="[^"]*" src="([^"]+)"', page))
    assert len(imgs) == page.count("<img ") and "data:image/png;base64," in page
    panels = {"hist_dist_3d", "by_distance", "by_yaw", "by_activity", "by_persons"}
    assert panels <= set(imgs)
    assert all(src.startswith("data:image/png;base64,") for src in imgs.values())
    for src in imgs.values():
        png = base64.b64decode(src.split(",", 1)[1], validate=True)
        assert cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR) is not None
    assert not re.search(r'(src|href)="(?!data:|#)', page)  # no reference to any other file
    # the stamp: date, version, commit, command line, dataset
    st = data["stamp"]
    when = datetime.datetime.fromisoformat(st["date"])
    assert abs((datetime.datetime.now(datetime.timezone.utc) - when).total_seconds()) < 24 * 3600
    assert st["version"] and re.fullmatch(r"[0-9a-f]{40}( \+ uncommitted changes)?|unknown", st["commit"])
    assert st["command"].endswith(f"evaluate --root {tiny_dataset} --split train --out {tmp_path / 'metrics.json'} "
                                  f"--per-sample {tmp_path / 'rows.csv'} --report {rep} --predictor center")
    assert st["dataset"] == {"root": str(tiny_dataset), "split": "train", "rows": len(
        GFIEDataset(tiny_dataset, "train", DataConfig(keypoints=None, head_crop_size=None), train=False)),
        "evaluated": m["n"]}
    for field in ("date", "version", "commit", "command", "rows"):
        assert f'<tr data-field="{field}">' in page
    assert st["commit"] in page and "--predictor center" in page
    # the panels' numbers, recomputed from the per-sample rows and the annotation
    rows = _rows(tmp_path / "rows.csv")
    assert len(rows) == m["n"]
    d3 = np.array([r["dist_3d"] for r in rows])
    counts, _ = np.histogram(d3, bins=data["histograms"]["dist_3d"]["edges"])
    assert counts.tolist() == data["histograms"]["dist_3d"]["counts"] and len(counts) == HIST_BINS
    ds = GFIEDataset(tiny_dataset, "train", DataConfig(keypoints=None, head_crop_size=None), train=False)
    idx = [int(r["index"]) for r in rows]
    c = ds.columns
    eye = np.stack([c["eye_X"][idx], c["eye_Y"][idx], c["eye_Z"][idx]], 1)
    tgt = np.stack([c["gaze_X"][idx], c["gaze_Y"][idx], c["gaze_Z"][idx]], 1)
    yaw = gaze_yaw_deg(eye, tgt)
    by_yaw = data["groups"]["yaw"]
    for name, lo, hi in (("front", 0, 60), ("side", 60, 120), ("back", 120, 181)):
        sel = (yaw >= lo) & (yaw < hi)
        if sel.any():
            k = by_yaw["labels"].index(name)
            assert by_yaw["n"][k] == sel.sum()
            assert by_yaw["mean"]["dist_3d"][k] == pytest.approx(d3[sel].mean(), rel=1e-12)
    dist = data["groups"]["distance"]
    assert sum(dist["n"]) == m["n"]
    assert np.dot(dist["n"], dist["mean"]["angle_deg"]) / m["n"] == pytest.approx(m["angle_deg"], rel=1e-12)
    persons = data["groups"]["persons"]
    n_rows_per_frame = {}
    for s, f in zip(c["scene_id"], c["frame_id"], strict=True):
        n_rows_per_frame[(s, f)] = n_rows_per_frame.get((s, f), 0) + 1
    want = sorted({str(v) for v in n_rows_per_frame.values()})
    assert persons["labels"] == want and sum(persons["n"]) == m["n"]
    # the worst cases are the worst rows, in order, each with its thumbnail
    worst = sorted(rows, key=lambda r: (-r["dist_3d"], r["index"]))[:REPORT_WORST]
    assert [w["index"] for w in data["worst"]] == [int(r["index"]) for r in worst]
    assert all(w["thumbnail"] in imgs for w in data["worst"])


def test_report_without_extras_omits_those_panels(tiny_dataset, tmp_path):
    root = tmp_path / "gfie_like"
    shutil.copytree(tiny_dataset, root, ignore=shutil.ignore_patterns("extras"))
    r = _evaluate(root, tmp_path, "--predictor", "oracle", "--max-samples", "6")
    assert r.returncode == 0, r.stderr
    rep = tmp_path / "report"
    data = json.loads((rep / "report.json").read_text())
    assert set(data["groups"]) == {"distance", "yaw"} and data["summary"]["n"] == 6
    assert 'data-name="by_activity"' not in (rep / "index.html").read_text()
    assert "omitted" in (rep / "index.html").read_text()
    assert len(data["worst"]) == 6


@pytest.mark.slow
def test_report_of_a_gaze_only_checkpoint(tiny_dataset, gaze_checkpoint, tmp_path):
    r = _evaluate(tiny_dataset, tmp_path, "--predictor", str(gaze_checkpoint), "--max-samples", "8")
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "report" / "report.json").read_text())
    assert data["metrics"] == ["gaze_angle_deg"] and data["worst_by"] == "gaze_angle_deg"
    angles = [w["gaze_angle_deg"] for w in data["worst"]]
    assert angles == sorted(angles, reverse=True) and len(angles) == 8
    assert data["summary"]["gaze_angle_deg"] == pytest.approx(
        np.mean([r["gaze_angle_deg"] for r in _rows(tmp_path / "rows.csv")]), rel=1e-12)


def test_report_folder_is_checked_before_evaluating(gfie_dataset, tmp_path):
    (tmp_path / "report").mkdir()
    (tmp_path / "report" / "notes.txt").write_text("mine")
    r = _evaluate(gfie_dataset, tmp_path, "--predictor", "oracle")
    assert r.returncode == 2 and "did not write" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "metrics.json").exists()
    assert [p.name for p in (tmp_path / "report").iterdir()] == ["notes.txt"]


def test_sample_attributes_read_activity_from_extras(tiny_dataset):
    from gtd.data import DataConfig, GFIEDataset

    ds = GFIEDataset(tiny_dataset, "train", DataConfig(keypoints=None, head_crop_size=None), train=False)
    a = sample_attributes(ds, [0, 1, 2])
    for j, i in enumerate([0, 1, 2]):
        ex = ds.frame_extras(i)
        k = int(ds.columns["person_index"][i])
        assert a["activity"][j] == ex["persons"][k]["activity"] and a["persons"][j] == str(len(ex["persons"]))
        assert a["distance"][j] == pytest.approx(np.linalg.norm(ex["persons"][k]["eye_xyz"]), abs=1e-6)


def test_a_folder_merely_holding_a_report_json_is_refused_and_kept(gfie_dataset, tmp_path):
    rep = tmp_path / "report"
    mine = user_folder(rep, "report.json", '{"mine": true}')
    r = _evaluate(gfie_dataset, tmp_path, "--predictor", "oracle", "--max-samples", "4")
    assert r.returncode == 2 and "did not write" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert {n: (rep / n).read_text() for n in mine} == mine
    assert not (tmp_path / "metrics.json").exists()
    # a folder the command wrote itself is replaced on a rerun with --overwrite (refused without it)
    shutil.rmtree(rep)
    r = _evaluate(gfie_dataset, tmp_path, "--predictor", "oracle", "--max-samples", "4")
    assert r.returncode == 0, r.stderr
    r = _evaluate(gfie_dataset, tmp_path, "--predictor", "oracle", "--max-samples", "4")
    assert r.returncode == 2 and "--overwrite" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = _evaluate(gfie_dataset, tmp_path, "--predictor", "oracle", "--max-samples", "4", "--overwrite")
    assert r.returncode == 0, r.stderr
    assert json.loads((rep / "report.json").read_text())["written_by"]["command"] == "gtd evaluate --report"


def test_a_report_folder_that_cannot_be_created_is_refused_before_evaluating(tiny_dataset, tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    args = [sys.executable, "-m", "gtd", "-q", "evaluate", "--root", str(tiny_dataset), "--split", "train",
            "--predictor", "oracle", "--out", str(tmp_path / "metrics.json"), "--report", str(a_file / "report")]
    r = subprocess.run(args, capture_output=True, text=True, check=False)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "is a file, not a folder" in r.stderr
    assert not (tmp_path / "metrics.json").exists() and a_file.read_text() == "x"
