"""bench/idle_test.py: its argument checks, the layout check, the paired change and the table."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from _runs import aggregate


def _it():
    return importlib.import_module("idle_test")


def test_idle_test_checks_its_arguments(capsys):
    it = _it()
    a = it.parse_args(["--out", "x", "--behaviours", "v3,balanced,v3", "--seeds", "1,0,1"])
    assert a.behaviour_list == ["v3", "balanced"] and a.seed_list == [1, 0]
    assert a.frames == 2000 and a.eval_frames == 500 and a.threads == 0
    assert a.gaze_epochs == a.full_epochs == 0 and a.data == ""  # the preset's schedule, OUT/data
    for bad, msg in ((["--behaviours", "v4"], "unknown behaviour v4"), (["--behaviours", ","], "(none given)"),
                     (["--seeds", "a"], "--seeds"), (["--seeds", ","], "at least one seed"),
                     (["--frames", "10"], "--frames must be >= 100"), (["--eval-frames", "0"], "--eval-frames"),
                     (["--threads", "-1"], "--threads must be >= 0"),
                     (["--gaze-epochs", "-1"], "--gaze-epochs must be >= 0")):
        with pytest.raises(SystemExit) as e:
            it.parse_args(["--out", "x", *bad])
        err = capsys.readouterr().err
        assert e.value.code == 2 and msg in err and err.count("\n") == 1  # one line


def test_runs_scores_the_results_tables_models(tmp_path, capsys):
    """--runs: the default dataset's models of bench/results_table.py, no training and no training set."""
    it = _it()
    runs = tmp_path / "table"
    (runs / "full_ours_seed0").mkdir(parents=True)
    (runs / "full_ours_seed0" / "model.pt").write_bytes(b"x")
    a = it.parse_args(["--out", "x", "--behaviours", "balanced", "--runs", str(runs)])
    assert a.runs == str(runs) and a.seed_list == [0]
    for bad, msg in ((["--behaviours", "v3"], "give --behaviours balanced"),
                     (["--behaviours", "balanced", "--gaze-epochs", "2"], "do not apply"),
                     (["--behaviours", "balanced", "--seeds", "0,1"], "full_ours_seed1"),
                     (["--behaviours", "balanced", "--runs", str(tmp_path / "none")], "no trained model")):
        extra = [] if "--runs" in bad else ["--runs", str(runs)]
        with pytest.raises(SystemExit) as e:
            it.parse_args(["--out", "x", *extra, *bad])
        err = capsys.readouterr().err
        assert e.value.code == 2 and msg in err and err.count("\n") == 1, err
    text = it.table([{"behaviour": "table", "seeds": [0], "all": {
        "mix": {"n_rows": 10, "n_layouts": 2, "dist_3d_cell": "1.000", "dist_3d": 1.0},
        "idle": {"dist_3d_cell": "1.050", "dist_3d": 1.05},
        "change": {"dist_3d": {"change": 0.05, "ci": [0.01, 0.09]}}}}])
    assert "the default dataset, the preset's schedule (results table)" in text and "table: +5.0 % (met)" in text


def test_data_sets_differ_only_by_the_activity():
    it = _it()
    s = it.data_sets("balanced", 2000, 500, 11, Path("d"))
    assert s["train"][1] == ["--n", "2000", "--seed", "0"]
    assert s["idle"][1] == [*s["mix"][1], "--activity", "idle=1"]
    assert s["mix"][1] == ["--n", "500", "--scene", "office", "--seed", "11"]
    assert "--behaviour" in it.data_sets("v3", 2000, 500, 11, Path("d"))["mix"][1]
    assert s["mix"][0] != s["idle"][0]


def _frame(root: Path, scene: int, frame: int, activity: str, camera_height: float = 1.5,
           target: tuple = (1.0, 2.0, 3.0)) -> None:
    d = {"split": "train", "scene_id": scene, "frame_id": frame, "scene_family": "office", "intrinsics": [1, 1, 0, 0],
         "factors": {"camera_height": camera_height, "n_persons": 1, "items": []},
         "persons": [{"person_id": 3, "activity": activity, "target_object": "desk_0", "target_xyz": list(target),
                      "factors": {"body": {"height": 1.7}, "position": [0.5, 0.5]}}]}
    p = root / "extras" / "train" / f"scene{scene}" / f"{frame:04d}.json"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(d))


def test_layout_check_counts_what_agrees(tmp_path):
    it = _it()
    mix, idle = tmp_path / "mix", tmp_path / "idle"
    _frame(mix, 0, 0, "reading")
    _frame(idle, 0, 0, "idle")
    _frame(mix, 0, 1, "idle")
    _frame(idle, 0, 1, "idle", camera_height=1.6)  # another camera: not the same layout
    _frame(mix, 1, 0, "typing")
    _frame(idle, 1, 0, "idle", target=(1.0, 2.0, 2.5))  # another target
    c = it.layout_check(mix, idle)
    assert c["frames_in_both"] == 3 and c["same_layout"] == 2 and c["same_persons_and_targets"] == 2
    assert c["changed_frames"] == [["train", 0, 0], ["train", 1, 0]]
    assert c["activity_differs"] == 2 and c["same_persons_activity_differs"] == 1 and c["idle_set_all_idle"]
    assert c["mix_activities"] == {"idle": 1, "reading": 1, "typing": 1}


def _rows(values: list[float], layouts: list[int]) -> list[dict]:
    return [{"dist_3d": v, "scene_id": f"train/{g}", "key": ("train", g, j, 0)}
            for j, (v, g) in enumerate(zip(values, layouts, strict=True))]


def test_paired_change_is_exact_for_a_constant_ratio():
    it = _it()
    rng = np.random.default_rng(0)
    v = rng.uniform(0.5, 2.0, 40)
    layouts = [j // 5 for j in range(40)]
    c = it.paired_change(_rows(list(v), layouts), _rows(list(1.25 * v), layouts), "dist_3d")
    assert c["paired"] and c["change"] == pytest.approx(0.25)
    assert c["ci"] == pytest.approx([0.25, 0.25])  # the same resamples for both: no spread at all
    # Unrelated rows: the paired interval is wider than zero and holds the change.
    c = it.paired_change(_rows(list(v), layouts), _rows(list(rng.uniform(0.5, 2.0, 40)), layouts), "dist_3d")
    assert c["ci"][0] < c["change"] < c["ci"][1]
    # Other persons in one set: no pairing, no interval.
    c = it.paired_change(_rows(list(v), layouts), _rows(list(v[:39]), layouts[:39]), "dist_3d")
    assert not c["paired"] and c["ci"] is None


def test_table_gives_the_change_and_the_goal():
    it = _it()

    def run(d3):
        return {"dist_3d": d3, "dist_3d_ci": [d3 - 0.1, d3 + 0.1], "angle_deg": 30.0, "angle_deg_ci": None,
                "n_rows": 400, "n_layouts": 20}

    def part(d):
        return {"mix": aggregate([run(1.0)], it.KEYS), "idle": aggregate([run(d)], it.KEYS),
                "change": {"dist_3d": {"change": d - 1.0, "ci": [d - 1.05, d - 0.95]},
                           "angle_deg": {"change": 0.0, "ci": None}}}

    res = [{"behaviour": b, "seeds": [0], "all": part(d), "changed": part(1.0)} for b, d in (("balanced", 1.05), ("v3", 1.38))]
    md = it.table(res)
    lines = md.splitlines()
    assert "idle vs mix [paired 95 %]" in lines[0] and "Rows / layouts" in lines[0]
    assert lines[2] == ("| the balanced default | 0 | all | 400 / 20 | 3D distance (m) | 1.000 [0.900, 1.100] | "
                        "1.050 [0.950, 1.150] | **+5.0 % [+0.0 %, +10.0 %]** |")
    assert lines[3] == "| the balanced default | 0 | all | 400 / 20 | angle (deg) | 30.0 | 30.0 | +0.0 % |"
    assert lines[4] == ("| the balanced default | 0 | not idle in the mix | 400 / 20 | 3D distance (m) | "
                        "1.000 [0.900, 1.100] | 1.000 [0.900, 1.100] | +0.0 % [-5.0 %, +5.0 %] |")
    assert lines[5].startswith("| format 3's behaviour (`v3`) | 0 | all |")
    assert "balanced: +5.0 % (met); v3: +38.0 % (NOT met)" in md


def test_over_seeds_averages_the_change_and_its_interval():
    it = _it()
    runs = [{"mix": {"dist_3d": 1.0, "dist_3d_ci": [0.9, 1.1], "n_rows": 10, "n_layouts": 2},
             "idle": {"dist_3d": d, "dist_3d_ci": [d - 0.1, d + 0.1], "n_rows": 10, "n_layouts": 2},
             "change": {k: {"change": d - 1.0, "ci": ci} for k in it.KEYS}}
            for d, ci in ((1.1, [0.0, 0.2]), (1.3, [0.2, 0.4]))]
    o = it.over_seeds(runs)
    assert o["change"]["dist_3d"]["change"] == pytest.approx(0.2) and o["change"]["dist_3d"]["ci"] == pytest.approx([0.1, 0.3])
    assert o["idle"]["dist_3d"] == pytest.approx(1.2) and o["idle"]["seeds"] == 2
    runs[1]["change"]["dist_3d"]["ci"] = None
    assert it.over_seeds(runs)["change"]["dist_3d"]["ci"] is None
