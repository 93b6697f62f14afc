"""The benches' shared table code: seeds aggregated with their spread and intervals."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from _runs import aggregate, markdown_table


def _run(d3: float, lo: float, hi: float) -> dict:
    return {"dist_3d": d3, "dist_3d_ci": [lo, hi], "angle_deg": 20.0, "angle_deg_ci": None, "n": 40,
            "n_rows": 40, "n_layouts": 5}


def test_aggregate_gives_mean_sd_and_the_mean_interval():
    a = aggregate([_run(0.8, 0.7, 0.9), _run(0.9, 0.8, 1.0), _run(1.0, 0.9, 1.1)])
    assert a["seeds"] == 3 and a["n_rows"] == 40 and a["n_layouts"] == 5
    assert a["dist_3d"] == pytest.approx(0.9) and a["dist_3d_sd"] == pytest.approx(np.std([0.8, 0.9, 1.0], ddof=1))
    assert a["dist_3d_ci"] == pytest.approx([0.8, 1.0]) and a["dist_3d_cis"][0] == [0.7, 0.9]
    assert a["dist_3d_cell"] == "0.900 ± 0.100 [0.800, 1.000]"
    assert a["angle_deg_ci"] is None and a["angle_deg_cell"] == "20.0 ± 0.0"
    assert "auc" not in a


def test_markdown_table_shows_intervals_and_counts():
    one = _run(0.8, 0.7, 0.9)
    table = markdown_table([{"method": "m", **one}], [("method", "Method")])
    head, _, row = table.splitlines()
    assert "Rows / layouts" in head
    assert row.startswith("| m | 40 / 5 | 0.800 [0.700, 0.900] | 20.0 | - |")
    old = {"dist_3d": 1.0, "angle_deg": 2.0, "auc": 0.9, "dist_2d": 0.1, "n": 7}  # an older summary
    assert "| 7 | 1.000 | 2.0 | 0.900 | 0.100 | - |" in markdown_table([old], [])


def _factor_study():
    import importlib

    return importlib.import_module("factor_study")


def test_factor_study_checks_its_arguments(capsys):
    fs = _factor_study()
    a = fs.parse_args(["--out", "x", "--factors", "capsule,blazepose,capsule", "--seeds", "1,0,1"])
    assert a.factor_list == ["baseline", "capsule", "blazepose"] and a.seed_list == [1, 0]
    for bad, msg in ((["--factors", "wings"], "unknown factor(s) wings"), (["--seeds", "a"], "--seeds"),
                     (["--seeds", ","], "at least one seed"), (["--epochs", "0"], "--epochs must be >= 1"),
                     (["--finetune-epochs", "-1"], "--finetune-epochs must be >= 0")):
        with pytest.raises(SystemExit):
            fs.parse_args(["--out", "x", *bad])
        assert msg in capsys.readouterr().err


def test_factor_study_table_gives_differences_to_the_baseline():
    fs = _factor_study()
    planted = {"baseline": 1.0, "capsule": 1.25}
    rows = []
    for regime, shift in (("zero-shot", 0.0), ("fine-tuned", -0.5)):
        for f, d3 in planted.items():
            run = {**_run(d3 + shift, d3 + shift - 0.1, d3 + shift + 0.1), "gaze_angle_deg": 30.0, "auc": 0.8}
            rows.append({**aggregate([run]), "factor": f, "switch": fs.FACTORS[f][1], "regime": regime})
    md = fs.table(rows, [0])
    lines = md.splitlines()
    assert "Δ 3D / gaze angle / AUC" in lines[0] and "Rows / layouts" in lines[0]
    assert lines[2].startswith("| baseline | format 4 defaults | zero-shot | (ref.) / (ref.) / (ref.) | 40 / 5 | "
                               "1.000 [0.900, 1.100]")
    assert "| capsule | --bodies capsule | zero-shot | +0.250 / +0.0 / +0.000 | 40 / 5 | 1.250 [1.150, 1.350]" in md
    assert "| capsule | --bodies capsule | fine-tuned | +0.250 / +0.0 / +0.000 | 40 / 5 | 0.750 [0.650, 0.850]" in md
    assert "one seed was run" in md
    assert "one seed" not in fs.table(rows, [0, 1])


def test_bench_eye_counts_the_persons_beyond_5_cm_by_cause():
    import bench_eye

    errs = {"a_predict": [1.0, None, 7.0, 8.0, 9.0, 6.0],
            "c_2d_eye_alone": [1.0, None, 6.0, 1.0, 6.0, 2.0],
            "d_depth_rule_written": [0.5, None, 1.0, 7.0, 8.0, 3.0]}
    out = bench_eye.beyond_causes(errs, [None, "no valid depth at the head", None, None, None, None])
    assert out["beyond"] == 5
    assert out["by_cause"] == {"rejected: no valid depth at the head": 1,
                               "the 2D eye (row c beyond 5 cm, row d within)": 1,
                               "the depth (row d beyond 5 cm, row c within)": 1,
                               "both (rows c and d beyond 5 cm)": 1,
                               "neither alone (rows c and d within 5 cm)": 1}
