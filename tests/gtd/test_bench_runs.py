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


def test_factor_study_switches_are_the_generators():
    from synthgaze.cli import build_generate_parser, config_from_args

    fs = _factor_study()
    names = list(fs.FACTORS)
    assert names[names.index("capsule") + 1] == "skinned_v4"  # format 4's bodies beside format 3's
    assert fs.parse_args(["--out", "x", "--factors", "skinned_v4"]).factor_list == ["baseline", "skinned_v4"]
    parser = build_generate_parser("generate.py")
    for switch, _ in fs.FACTORS.values():  # each one the generator takes, and validates
        config_from_args(parser.parse_args(["--n", "2", "--scene", fs.SOURCE_SCENE, *switch])).validate()
    args = parser.parse_args(["--n", "2", *fs.FACTORS["skinned_v4"][0]])
    assert config_from_args(args).bodies == "skinned_v4"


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
    assert lines[2].startswith("| baseline | the defaults | zero-shot | (ref.) / (ref.) / (ref.) | 40 / 5 | "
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


def _rows(values: list[float], shift: float = 0.0, order=None) -> list[dict]:
    """Per-row evaluate rows of 12 test rows from 4 layouts; ``shift`` added to every metric."""
    rows = [{"index": i, "scene_id": 10 + i // 3, "dist_3d": v + shift, "gaze_angle_deg": 10 * v + shift,
             "auc": 0.5 + shift, "angle_deg": 10 * v + shift} for i, v in enumerate(values)]
    return [rows[i] for i in order] if order is not None else rows


def test_factor_study_pairs_every_factor_with_the_baseline_row_by_row():
    fs = _factor_study()
    v = [float(x) for x in np.random.default_rng(0).normal(size=12) + np.repeat([0.0, 3.0, 6.0, 9.0], 3)]
    rev = list(range(12))[::-1]
    runs = {"baseline": [_rows(v), _rows(v, 0.1)],
            "capsule": [_rows(v, order=rev), _rows(v, 0.1)],  # the same as the baseline, rows in another order
            "v3": [_rows(v, 0.2), _rows(v, 0.4)]}  # +0.2 with the first seed, +0.3 with the second
    p = fs.paired_to_baseline(runs, n_boot=200)
    assert set(p) == {"capsule", "v3"} and set(p["v3"]) == {"dist_3d", "gaze_angle_deg", "auc", "angle_deg"}
    same = p["capsule"]["dist_3d"]
    assert same["diff"] == 0.0 and same["ci"] == [0.0, 0.0] and not same["excludes_0"] and same["n_layouts"] == 4
    d = p["v3"]["dist_3d"]
    assert d["diff"] == pytest.approx(0.25) and [s["diff"] for s in d["per_seed"]] == pytest.approx([0.2, 0.3])
    assert d["per_seed"][0]["ci"] == pytest.approx([0.2, 0.2]) and d["excludes_0"]
    assert 0.2 - 1e-9 <= d["ci"][0] <= d["ci"][1] <= 0.3 + 1e-9
    with pytest.raises(ValueError, match="not the baseline's test rows"):
        fs.paired_to_baseline({"baseline": [_rows(v)], "v3": [_rows(v)[:-1]]})
    with pytest.raises(ValueError, match="seeds"):
        fs.paired_to_baseline({"baseline": [_rows(v)], "v3": [_rows(v), _rows(v)]})


def test_factor_study_table_shows_the_paired_differences():
    fs = _factor_study()
    v = [float(x) for x in np.repeat([0.0, 3.0, 6.0, 9.0], 3)]
    runs = {"baseline": [_rows(v), _rows(v)], "capsule": [_rows(v, -0.1), _rows(v, -0.1)],
            "v3": [_rows(v), _rows(v)]}
    paired = fs.paired_to_baseline(runs, n_boot=100)
    rows = []
    for f in runs:
        run = {**_run(1.0, 0.9, 1.1), "gaze_angle_deg": 30.0, "auc": 0.8}
        rows.append({**aggregate([run, run]), "factor": f, "switch": fs.FACTORS[f][1], "regime": "zero-shot",
                     **({"paired": paired[f]} if f in paired else {})})
    md = fs.table(rows, [0, 1])
    assert "| Factor | On the target | Δ 3D [paired 95 %] | per seed | Δ gaze angle [paired 95 %] | per seed |" in md
    assert ("| capsule | zero-shot | -0.100 [-0.100, -0.100] | -0.100* / -0.100* | -0.1 [-0.1, -0.1] | -0.1* / -0.1* "
            "| -0.100 [-0.100, -0.100] | -0.100* / -0.100* | 3D better (2/2), gaze angle better (2/2), AUC worse (2/2) |") in md
    assert "| v3 | zero-shot | +0.000 [+0.000, +0.000] | +0.000 / +0.000 |" in md and md.count("| none |") == 1
    assert "paired_cluster_bootstrap" in md and "one seed" not in md
    assert fs.paired_table([{k: x[k] for k in x if k != "paired"} for x in rows]) == ""


def _keep_score(folder: Path, name: str, rows: list[dict], model: Path | None = None) -> None:
    import json

    from gfie.atomic import write_csv
    from gtd.evaluate import summarize

    if model is not None:  # the checkpoint first: a score is kept only when it is newer
        model.parent.mkdir(parents=True, exist_ok=True)
        model.write_bytes(b"")
    (folder / f"{name}.json").write_text(json.dumps(summarize(rows, intervals=True)))
    write_csv(folder / f"{name}.csv", rows)


def test_factor_study_table_only_uses_the_kept_scores(tmp_path, capsys):
    fs = _factor_study()
    v = [float(x) for x in np.repeat([0.0, 3.0, 6.0, 9.0], 3)]
    argv = ["--out", str(tmp_path), "--factors", "capsule", "--seeds", "0", "--finetune-epochs", "0", "--table-only"]
    _keep_score(tmp_path, "eval_zero_baseline_seed0", _rows(v), tmp_path / "pretrain_baseline_seed0" / "model.pt")
    with pytest.raises(SystemExit, match="pretrain_capsule_seed0 is not kept"):
        fs.main(argv)
    _keep_score(tmp_path, "eval_zero_capsule_seed0", _rows(v, 0.5), tmp_path / "pretrain_capsule_seed0" / "model.pt")
    for ref in ("eval_cone_true", "eval_center"):
        _keep_score(tmp_path, ref, _rows(v))
    assert fs.main(argv) == 0
    md = (tmp_path / "factor_study.md").read_text()
    assert "| capsule | zero-shot | +0.500 [+0.500, +0.500] | +0.500* | +0.5 [+0.5, +0.5] | +0.5* |" in md
    assert "3D worse (1/1), gaze angle worse (1/1), AUC better (1/1) |" in md
    assert not (tmp_path / "log.txt").exists() or (tmp_path / "log.txt").read_text() == ""
    with pytest.raises(SystemExit, match="not a folder"):
        fs.main(["--out", str(tmp_path / "none"), "--table-only"])


def test_factor_study_excludes_cell_counts_the_seeds_that_agree():
    fs = _factor_study()
    seeds = [{"diff": -0.2, "excludes_0": True}, {"diff": -0.1, "excludes_0": False}, {"diff": 0.3, "excludes_0": True}]
    assert fs.excludes_cell("dist_3d", {"diff": -0.1, "per_seed": seeds}) == "3D better (1/3)"
    assert fs.excludes_cell("auc", {"diff": -0.1, "per_seed": seeds}) == "AUC worse (1/3)"
    assert fs.excludes_cell("gaze_angle_deg", {"diff": 0.2, "per_seed": seeds}) == "gaze angle worse (1/3)"


def test_paired_to_pairs_a_deterministic_reference_with_every_seed():
    from _runs import paired_to

    v = [float(x) for x in np.random.default_rng(1).normal(size=12) + np.repeat([0.0, 3.0, 6.0, 9.0], 3)]
    runs = {"ours": [_rows(v), _rows(v, 0.2)], "center": [_rows(v, 0.5, order=list(range(12))[::-1])]}
    p = paired_to(runs, "ours", keys=("dist_3d", "auc"), n_boot=200, tile_single=True)
    d = p["center"]["dist_3d"]  # +0.5 against seed 0, +0.3 against seed 1
    assert set(p) == {"center"} and set(p["center"]) == {"dist_3d", "auc"}
    assert d["diff"] == pytest.approx(0.4) and [s["diff"] for s in d["per_seed"]] == pytest.approx([0.5, 0.3])
    assert d["n_seeds"] == 2 and d["n_rows"] == 12 and d["n_layouts"] == 4 and d["excludes_0"]
    assert 0.3 - 1e-9 <= d["ci"][0] <= d["ci"][1] <= 0.5 + 1e-9
    with pytest.raises(ValueError, match="1 seeds, ours 2"):
        paired_to(runs, "ours", n_boot=10)  # without tile_single the seed counts must agree
    with pytest.raises(ValueError, match="not ours \\(multi-stage\\)'s test rows"):
        paired_to({"ours": [_rows(v)], "center": [_rows(v)[1:]]}, "ours", n_boot=10, ref_name="ours (multi-stage)'s")
    with pytest.raises(ValueError, match="pairing needs the runs of 'ours'"):
        paired_to({"center": [_rows(v)]}, "ours")


def test_results_table_shows_every_row_paired_to_ours():
    import importlib

    from _runs import paired_to

    rt = importlib.import_module("results_table")
    v = [float(x) for x in np.repeat([0.0, 3.0, 6.0, 9.0], 3)]
    rows = {"ours": [_rows(v), _rows(v)], "kp-mlp": [_rows(v, 0.25)], "center": [_rows(v, -0.0)]}
    for r in rows["center"][0]:  # a reference without a gaze module
        del r["gaze_angle_deg"]
    paired = paired_to(rows, "ours", tile_single=True, n_boot=100)
    results = [{"row": k, "method": k.upper(), **({"paired_to_ours": paired[k]} if k in paired else {})} for k in rows]
    md = rt.paired_table(results)
    head = md.splitlines()[0]
    assert head.startswith("| Method | Δ 3D dist. (m) [paired 95 %] | Δ Angle (deg) [paired 95 %] |")
    assert "| KP-MLP | +0.250 [+0.250, +0.250]* | +0.2 [+0.2, +0.2]* | +0.250 [+0.250, +0.250]* | - | +0.2 [+0.2, +0.2]* |" in md
    assert "| CENTER | +0.000 [+0.000, +0.000] | +0.0 [+0.0, +0.0] | +0.000 [+0.000, +0.000] | - | - |" in md
    assert "| OURS |" not in md and "paired_cluster_bootstrap" in md


def test_parse_seeds_gives_one_line_errors(capsys):
    import argparse

    from _runs import parse_seeds

    ap = argparse.ArgumentParser(prog="bench")
    assert parse_seeds(ap, "2, 0,2,1") == [2, 0, 1]
    for bad, msg in (("a", "is not a comma-separated list of integers"), (",", "at least one seed"),
                     ("0,-1", "each >= 0")):
        with pytest.raises(SystemExit) as e:
            parse_seeds(ap, bad)
        assert e.value.code == 2 and msg in capsys.readouterr().err


def test_results_table_rejects_bad_seeds_in_one_line(tmp_path):
    import subprocess

    bench = Path(__file__).resolve().parents[2] / "bench" / "results_table.py"
    r = subprocess.run([sys.executable, str(bench), "--root", str(tmp_path), "--runs", str(tmp_path / "runs"),
                        "--seeds", "0,x"], capture_output=True, text=True, check=False)
    assert r.returncode == 2 and "--seeds: '0,x' is not a comma-separated list of integers" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "runs").exists()


def _summary(rows: list[dict]) -> dict:
    keys = ("dist_3d", "gaze_angle_deg", "angle_deg", "auc")
    return {**{k: float(np.mean([r[k] for r in rows])) for k in keys}, "n_rows": len(rows), "n_layouts": 4}


def test_keypoint_transfer_gives_each_model_relative_to_the_synthgaze_trained_one():
    import importlib

    kt = importlib.import_module("keypoint_transfer")
    v = [float(x) for x in np.repeat([1.0, 2.0, 3.0, 4.0], 3)]  # mean 2.5 m
    scores = {}
    for (train, test), shift in {("detected", "detected"): 0.0, ("detected", "blazepose"): 0.5,
                                 ("blazepose", "detected"): 1.0, ("blazepose", "blazepose"): -0.25}.items():
        scores[("gaze", train, test)] = [(_summary(_rows(v, shift)), _rows(v, shift)) for _ in (0, 1)]
    rows = kt.build_rows(scores, [0, 1], [])
    by = {(x["train"], x["test"]): x for x in rows}
    assert len(rows) == 4 and all(x["stage"] == "gaze" and x["seed_ids"] == [0, 1] for x in rows)
    assert "relative" not in by[("detected", "detected")]
    # +0.5 m on a 2.5 m mean: +20 %; the gaze angle (mean 25 deg) +0.5 deg: +2 %; no spread, a point interval
    assert by[("detected", "blazepose")]["relative"] == {"dist_3d": "+20.0 % [+20.0, +20.0]",
                                                         "gaze_angle_deg": "+2.0 % [+2.0, +2.0]"}
    assert by[("blazepose", "blazepose")]["relative"]["dist_3d"] == "-10.0 % [-10.0, -10.0]"
    md = kt.table(rows)
    assert "| full pipeline" not in md and md.count("| gaze stage, as its cone |") == 4 + 3
    assert "| gaze stage, as its cone | BlazePose's key points | synthgaze's detector-like key points | 0, 1 |" in md


def test_keypoint_transfer_pairs_every_full_pipeline_with_the_head_crop():
    import importlib

    kt = importlib.import_module("keypoint_transfer")
    v = [float(x) for x in np.repeat([1.0, 2.0, 3.0, 4.0], 3)]
    scores = {("full", train, test): [(_summary(_rows(v, shift)), _rows(v, shift))]
              for (train, test), shift in {("detected", "detected"): 0.3, ("detected", "blazepose"): 0.4,
                                           ("blazepose", "detected"): 1.0, ("blazepose", "blazepose"): -0.1}.items()}
    rows = kt.build_rows(scores, [], [0])
    hc = _rows(v)
    md = kt.headcrop_table(rows, [hc], {**_summary(hc), "seed_ids": [0]})
    by = {(x["train"], x["test"]): x["paired_to_headcrop"] for x in rows}
    # a constant shift is the paired difference, with a point interval, on every resample
    assert by[("blazepose", "blazepose")]["dist_3d"]["diff"] == pytest.approx(-0.1)
    assert by[("blazepose", "blazepose")]["dist_3d"]["ci"] == pytest.approx([-0.1, -0.1])
    assert by[("detected", "detected")]["dist_3d"]["diff"] == pytest.approx(0.3)
    assert "| BlazePose's key points | BlazePose's key points | -0.100 [-0.100, -0.100]* |" in md
    assert md.startswith("| Model | Seeds |") and kt.HEADCROP in md and md.count("\n| synthgaze's") == 2


def test_keypoint_transfer_checks_its_arguments(tmp_path):
    import subprocess

    bench = Path(__file__).resolve().parents[2] / "bench" / "keypoint_transfer.py"
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "train_annotation.txt").write_text("")
    (tmp_path / "other").mkdir()
    for args, msg in (
        (["--root", str(tmp_path / "nope"), "--bp-root", str(tmp_path / "bp")], "is not a synthgaze dataset"),
        (["--root", str(tmp_path / "d"), "--bp-root", str(tmp_path / "d")], "give a folder other than --root"),
        (["--root", str(tmp_path / "d"), "--bp-root", str(tmp_path / "other")], "is not a copy of a synthgaze"),
        (["--root", str(tmp_path / "d"), "--bp-root", str(tmp_path / "bp"), "--full-sources", "detected,rtm"],
         "--full-sources: 'detected,rtm'; give some of detected, blazepose"),
        (["--root", str(tmp_path / "d"), "--bp-root", str(tmp_path / "bp"), "--full-seeds", "x"],
         "--full-seeds: 'x' is not a comma-separated list of integers"),
        (["--root", str(tmp_path / "d"), "--bp-root", str(tmp_path / "bp"), "--full-seeds", "none", "--headcrop"],
         "--headcrop pairs the full pipelines with the head crop: give --full-seeds"),
    ):
        r = subprocess.run([sys.executable, str(bench), *args, "--runs", str(tmp_path / "runs")],
                           capture_output=True, text=True, check=False)
        assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
        assert not (tmp_path / "runs").exists() and not (tmp_path / "bp").exists()


def test_results_table_fits_the_kp_mlp_once_per_seed(tiny_dataset, tmp_path):
    import json
    import subprocess

    from _runs import read_rows

    bench = Path(__file__).resolve().parents[2] / "bench" / "results_table.py"
    runs = tmp_path / "runs"
    r = subprocess.run([sys.executable, str(bench), "--root", str(tiny_dataset), "--runs", str(runs), "--rows",
                        "kp-mlp", "--seeds", "0,1", "--threads", "1"], capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    row = json.loads((runs / "results.json").read_text())["results"][0]
    assert row["row"] == "kp-mlp" and row["seed_ids"] == [0, 1] and len(row["runs"]) == 2
    log = (runs / "log.txt").read_text()
    assert "--seed 0" in log and "--seed 1" in log
    per_seed = [{x["index"]: x["gaze_angle_deg"] for x in read_rows(runs / f"eval_kp-mlp_seed{s}.csv")}
                for s in (0, 1)]
    assert per_seed[0].keys() == per_seed[1].keys() and per_seed[0] != per_seed[1]  # two fits, two models
    assert "| kp-MLP, 2D key points only, + its cone (reference) | UP | yes | 0, 1 |" in r.stdout
