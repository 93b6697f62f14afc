"""The measured detector-like key points (synthgaze.sensor.keypoint_noise): a table measured from a
folder with known estimator output gives the known rates, and draws from the stored table
reproduce its rates (NumPy only, no render)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from synthgaze.sensor import keypoint_noise as kn
from synthgaze.sensor.models import detect_keypoints


def _person(vis: np.ndarray) -> np.ndarray:
    """(17, 2) exact key points of a 200 px tall person facing the camera (left shoulder
    on the image's right)."""
    x = np.array([100, 104, 96, 108, 92, 125, 75, 135, 65, 140, 60, 115, 85, 117, 83, 118, 82], dtype=float)
    y = np.array([40, 36, 36, 38, 38, 70, 70, 105, 105, 135, 135, 140, 140, 185, 185, 230, 230], dtype=float)
    return np.stack([x + 200, y + 20], axis=1)


def _rank_auc(scores: np.ndarray, positive: np.ndarray) -> float:
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores))
    ranks[order] = np.arange(1, len(scores) + 1)
    n1 = positive.sum()
    return float((ranks[positive].sum() - n1 * (n1 + 1) / 2) / (n1 * (~positive).sum()))


def test_draws_reproduce_the_tables_rates() -> None:
    table = kn.load_table()
    kp = _person(None)
    vis = np.array([2, 2, 2, 1, 1, 2, 2, 1, 2, 1, 2, 2, 2, 1, 1, 0, 0])
    n_vis = int((vis == 2).sum())
    rng = np.random.default_rng(7)
    draws = np.stack([kn.measured_keypoints(kp, vis, (640, 360), rng, table) for _ in range(6000)])
    size = kn.person_size(kp)
    found_person = np.isfinite(draws[:, :, 0]).any(axis=1)
    miss_p = table["person_miss_rate"][kn._bin(n_vis, kn.VISIBLE_EDGES)]

    def tol(p: float, n: int) -> float:  # 4 binomial standard errors
        return 4.0 * np.sqrt(max(p * (1 - p), 1e-4) / n) + 0.005

    assert abs((~found_person).mean() - miss_p) < tol(miss_p, len(draws))
    d = draws[found_person]
    # per-joint miss rates of found persons
    for j in (0, 3, 9, 15):
        want = table["joints"][kn.COCO17_NAMES[j]][kn.CLASSES[vis[j]]]["miss"]
        got = float(np.isnan(d[:, j, 0]).mean())
        assert abs(got - want) < tol(want, len(d)), (j, got, want)
    # the shoulders swap at the person flip rate of a person facing the camera
    flip_p = table["person_flip_rate"][kn._bin(kn._facing(kp, size), kn.FACING_EDGES)]
    ok = np.isfinite(d[:, [5, 6], 0]).all(axis=1)
    crossed = (np.linalg.norm(d[ok, 5, :2] - kp[6], axis=1) + np.linalg.norm(d[ok, 6, :2] - kp[5], axis=1)
               < np.linalg.norm(d[ok, 5, :2] - kp[5], axis=1) + np.linalg.norm(d[ok, 6, :2] - kp[6], axis=1))
    assert abs(crossed.mean() - flip_p) < tol(flip_p, ok.sum())
    # the nose's error (no pair to swap) follows the quantiles of its class, mixed over the flip state
    e = np.linalg.norm(d[:, 0, :2] - kp[0], axis=1)[np.isfinite(d[:, 0, 0])] / size
    cell = table["joints"]["nose"]["visible"]
    for q in (0.25, 0.5, 0.75):
        want = (1 - flip_p) * np.interp(q, kn.QUANTILES, cell["err_quantiles"]) \
            + flip_p * np.interp(q, kn.QUANTILES, cell["err_quantiles_flipped"])
        assert abs(np.quantile(e, q) / want - 1.0) < 0.2, (q, np.quantile(e, q), want)
    # confidences of found-correct visible joints follow the class's histogram
    vis_j = [j for j in range(17) if vis[j] == 2 and j not in (5, 6)]
    c = d[:, vis_j, 2].ravel()
    err = (np.linalg.norm(d[:, vis_j, :2] - kp[vis_j], axis=2) / size).ravel()
    correct = np.isfinite(c) & (err <= kn.CORRECT_FRACTION) & (c > 0)
    hist = np.histogram(c[correct], bins=kn.CONF_EDGES)[0] / correct.sum()
    want = np.diff(np.concatenate([[0.0], table["conf_cdf"]["visible"]["correct"]]))
    assert np.abs(hist - want).max() < 0.03


def test_the_confidence_no_longer_tells_visible_from_occluded() -> None:
    # the oracle reads the exact occlusion flag (AUC about 0.94 on the default dataset); the
    # measured model's confidence separates them about as weakly as BlazePose's (0.50)
    kp = _person(None)
    vis = np.array([2, 2, 1, 2, 1, 2, 1, 2, 1, 2, 1, 2, 1, 2, 1, 2, 1])
    rng = np.random.default_rng(3)
    scores = {"measured": [], "oracle": []}
    for _ in range(1500):
        scores["measured"].append(kn.measured_keypoints(kp, vis, (640, 360), rng)[:, 2])
        scores["oracle"].append(detect_keypoints(kp, vis, 65.0, (640, 360), rng)[:, 2])
    positive = np.tile(vis == 2, 1500)
    auc = {k: _rank_auc(np.concatenate(v), positive) for k, v in scores.items()}
    assert auc["oracle"] > 0.85 and abs(auc["measured"] - 0.5) < 0.12, auc


def test_a_fixed_number_of_draws_whatever_the_person() -> None:
    kp = _person(None)
    states = []
    for vis in (np.full(17, 2), np.zeros(17, dtype=int), np.full(17, 1)):
        rng = np.random.default_rng(11)
        kn.measured_keypoints(kp, vis, (640, 360), rng)
        states.append(rng.random())
    assert states[0] == states[1] == states[2]
    a = kn.measured_keypoints(kp, np.full(17, 2), (640, 360), np.random.default_rng(5))
    b = kn.measured_keypoints(kp, np.full(17, 2), (640, 360), np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    out = kn.measured_keypoints(kp, np.zeros(17, dtype=int), (640, 360), np.random.default_rng(5))
    assert out.shape == (17, 3) and np.all((out[:, 2] >= 0) & (out[:, 2] <= 1))
    with pytest.raises(ValueError):
        kn.measured_keypoints(kp[:5], np.full(5, 2), (640, 360), np.random.default_rng(0))


def _write_folder(root: Path, n: int, flipped: set[int], nose_missed: set[int]) -> None:
    kp = _person(None)
    persons = []
    for i in range(n):
        est = np.column_stack([kp + 1.0, np.full(17, 0.9)])  # 1 px off in x and y
        if i in flipped:
            for a, b in kn.LR_PAIRS:
                est[[a, b]] = est[[b, a]]
        if i in nose_missed:
            est[0] = (np.nan, np.nan, 0.0)
        persons.append({"keypoints_2d": np.column_stack([kp, np.full(17, 2)]).tolist(),
                        "keypoints_2d_detected": np.where(np.isnan(est), None, est).tolist()})
    d = root / "extras" / "train" / "scene0"
    d.mkdir(parents=True)
    (d / "0000.json").write_text(json.dumps({"pose_stage": {"estimator": "test"}, "persons": persons}))


def test_make_table_measures_known_rates(tmp_path: Path) -> None:
    _write_folder(tmp_path, 40, flipped=set(range(10)), nose_missed={10, 11, 12, 13})
    t = kn.make_table(tmp_path, ("train",))
    assert t["source"]["persons_measured"] == 40
    assert t["person_flip_rate"] == [0.25] * len(t["person_flip_rate"])  # 10 of 40, one facing bin
    assert t["person_miss_rate"][-1] == 0.0
    assert t["joints"]["nose"]["visible"]["miss"] == pytest.approx(4 / 40)
    assert t["joints"]["left_wrist"]["visible"]["miss"] == 0.0
    # the unswapped error is the 1 px offset of every joint, normalised by the person's size
    size = kn.person_size(_person(None))
    q = np.array(t["joints"]["left_wrist"]["visible"]["err_quantiles"])
    np.testing.assert_allclose(q, np.sqrt(2.0) / size, atol=1e-5)
    assert t["pair_flip"]["flipped"]["left_wrist/right_wrist"] == [1.0] * 5
    assert t["pair_flip"]["not_flipped"]["left_wrist/right_wrist"] == [0.0] * 5
    cdf = t["conf_cdf"]["visible"]["correct"]
    b = int(np.flatnonzero(np.asarray(cdf) > 0)[0])  # every confidence is 0.9: all in one bin
    assert cdf[b] == 1.0 and t["conf_edges"][b] <= 0.9 < t["conf_edges"][b + 1]
    with pytest.raises(ValueError, match="pose_stage"):
        (tmp_path / "x" / "extras" / "train" / "scene0").mkdir(parents=True)
        (tmp_path / "x" / "extras" / "train" / "scene0" / "0000.json").write_text(json.dumps({"persons": []}))
        kn.make_table(tmp_path / "x", ("train",))
