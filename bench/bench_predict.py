"""``gtd predict`` end to end on a synthgaze split, scored against the ground truth.

Runs ``python -m gtd predict`` semantics (``gtd.predict.run_predict``) on the split's frames
with the split's own detector-like key points (``--keypoints-from`` the dataset: no real pose
weights are needed), so the head box and the 3D eye are *estimated* from the key points and
the depth. It then scores, on the same persons (those predict accepts):

- **protocol**: GFIE's protocol with the true eye and head box (``gtd.evaluate``), the
  numbers ``python -m gtd evaluate`` reports;
- **predict, true eye in retrieval**: predict's heatmap and gaze (the model saw the
  estimated head box and eye), the 3D target retrieved from the true eye;
- **predict**: everything estimated, the target retrieved from the estimated eye (what a
  user of ``gtd predict`` gets).

The gaps between the rows are what the estimated inputs cost. It also prints the eye
estimate's own error (cm, px), the head box's IoU with the true one, the share of persons
rejected, and predict's throughput in frames/s (reading, key points, model, retrieval,
writing JSON).

    python bench/bench_predict.py --model RUN/model.pt --root data/synthgaze --split test
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from gfie.atomic import atomic_write
from gtd import metrics
from gtd.checkpoint import model_from_checkpoint, read_checkpoint
from gtd.data import DataConfig, GFIEDataset
from gtd.evaluate import evaluate_model
from gtd.predict import PredictConfig, run_predict
from gtd.retrieval import retrieve_target

KEYS = ("dist_3d", "angle_deg", "auc", "dist_2d")


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def main() -> int:
    ap = argparse.ArgumentParser(description="gtd predict scored end to end against the ground truth")
    ap.add_argument("--model", required=True, help="RUN/model.pt of a pose+depth pipeline")
    ap.add_argument("--root", required=True, help="a synthgaze folder (GFIE layout with extras)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--max-frames", type=int, default=0, help="first N frames only (0 = all)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="", help="write the results JSON here too")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    root = Path(a.root)

    # predict, end to end, timed
    with tempfile.TemporaryDirectory() as tmp:
        cfg = PredictConfig(predictor=a.model, input=str(root), out=tmp, keypoints_from=str(root), split=a.split,
                            save_heatmaps=True, max_frames=a.max_frames, device="cpu", threads=a.threads)
        t0 = time.perf_counter()
        counts = run_predict(cfg, progress=True)
        wall = time.perf_counter() - t0
        docs = {}
        for p in Path(tmp).rglob("*.json"):
            if p.name != "predict_run.json":
                name = p.relative_to(tmp).with_suffix("").as_posix()
                docs[name] = (json.loads(p.read_text()), np.load(p.with_suffix(".heatmaps.npy")))

    # the protocol with the true eye, on the same rows
    ckpt = read_checkpoint(a.model)
    model = model_from_checkpoint(ckpt).eval()
    ds = GFIEDataset(root, a.split, DataConfig(**ckpt["data_config"]), train=False)
    c = ds.columns
    names = [f"{a.split}/scene{s}/{f:04d}" for s, f in zip(c["scene_id"], c["frame_id"], strict=True)]
    rows_all = [i for i in range(len(ds)) if names[i] in docs]
    t1 = time.perf_counter()
    proto = evaluate_model(model, _Rows(ds, rows_all), "full", batch_size=16, progress=True)
    eval_s = time.perf_counter() - t1
    proto = {r["index"]: r for r in proto}

    table = {k: {m: [] for m in KEYS} for k in ("protocol", "predict_true_eye", "predict")}
    eye_cm, eye_px, iou, rejected, sources = [], [], [], 0, {}
    for i in rows_all:
        doc, heat = docs[names[i]]
        pidx = int(c["person_index"][i]) if "person_index" in c else 0
        acc = [n for n, p in enumerate(doc["persons"]) if p["source_index"] == pidx]
        if not acc:
            rejected += 1
            continue
        n = acc[0]
        p = doc["persons"][n]
        ev = ds.load_eval(i)
        h, w = ev["image_size"]
        gt_target, gt_gaze, gt_eye = ev["target_xyz"], ev["gaze_vec"], ev["eye_xyz"]
        for k in KEYS:
            table["protocol"][k].append(proto[i][k])
        gaze = np.asarray(p["gaze"])
        for name, eye in (("predict_true_eye", gt_eye), ("predict", np.asarray(p["eye_xyz"]))):
            r = retrieve_target(heat[n], ev["depth"], ev["intrinsics"], eye, gaze)
            table[name]["dist_3d"].append(float(metrics.dist_3d(r["point"], gt_target)))
            table[name]["angle_deg"].append(float(metrics.angle_error_deg(r["direction"], gt_gaze)))
            table[name]["auc"].append(metrics.auc(heat[n], ev["target_uv"], (h, w)))
            table[name]["dist_2d"].append(metrics.dist_2d(heat[n], ev["target_uv"]))
        eye_cm.append(100 * float(np.linalg.norm(np.asarray(p["eye_xyz"]) - gt_eye)))
        eye_px.append(float(np.linalg.norm(np.asarray(p["eye_uv"]) - ev["eye_uv"] * [w, h])))
        iou.append(_iou(np.asarray(p["head_box"]), ev["head_box"] * [w, h, w, h]))
        sources[p["eye_depth_source"]] = sources.get(p["eye_depth_source"], 0) + 1

    n_ok = len(eye_cm)
    summary = {name: {k: float(np.mean(v)) for k, v in cols.items()} for name, cols in table.items()}
    result = {
        "model": str(a.model), "root": str(root), "split": a.split, "frames": counts["frames"], "rows": len(rows_all),
        "scored": n_ok, "rejected": rejected, "rows_table": summary,
        "cost_of_estimated_eye": {k: summary["predict"][k] - summary["protocol"][k] for k in KEYS},
        "eye_error_cm": {"mean": float(np.mean(eye_cm)), "median": float(np.median(eye_cm)),
                         "p90": float(np.percentile(eye_cm, 90))},
        "eye_error_px": {"mean": float(np.mean(eye_px)), "median": float(np.median(eye_px))},
        "head_box_iou": {"mean": float(np.mean(iou)), "median": float(np.median(iou))},
        "eye_depth_sources": sources,
        "predict_frames_per_s": counts["frames_per_s"], "predict_wall_s": round(wall, 2),
        "evaluate_samples_per_s": round(len(rows_all) / eval_s, 3), "threads": a.threads,
    }
    print(f"\n{a.split} split of {root}: {len(rows_all)} rows in {counts['frames']} frames; predict scored "
          f"{n_ok}, rejected {rejected}")
    print("| row | 3D dist. (m) | Angle (deg) | AUC | 2D dist. |")
    print("|---|---|---|---|---|")
    labels = {"protocol": "GFIE protocol (true eye and head box)",
              "predict_true_eye": "predict, true eye in retrieval (model saw the estimates)",
              "predict": "predict (estimated eye and head box)"}
    for name, s in summary.items():
        print(f"| {labels[name]} | {s['dist_3d']:.3f} | {s['angle_deg']:.1f} | {s['auc']:.3f} | {s['dist_2d']:.3f} |")
    d = result["cost_of_estimated_eye"]
    print(f"cost of the estimates: {d['dist_3d']:+.3f} m, {d['angle_deg']:+.1f} deg, AUC {d['auc']:+.3f}, "
          f"2D {d['dist_2d']:+.3f}")
    e = result["eye_error_cm"]
    print(f"eye estimate: {e['mean']:.1f} cm mean, {e['median']:.1f} cm median, {e['p90']:.1f} cm p90; "
          f"{result['eye_error_px']['median']:.1f} px median; head box IoU {result['head_box_iou']['median']:.2f} "
          f"median; depth from {sources}")
    print(f"throughput: predict {counts['frames_per_s']} frames/s end to end ({a.threads} threads); "
          f"evaluate {result['evaluate_samples_per_s']} samples/s")
    if a.out:
        atomic_write(a.out, json.dumps(result, indent=2) + "\n")
    return 0


class _Rows(torch.utils.data.Dataset):
    """A subset of a GFIEDataset that keeps its ``load_eval`` (gtd.evaluate needs both)."""

    def __init__(self, ds: GFIEDataset, rows: list[int]) -> None:
        self.ds, self.rows = ds, rows

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, k: int):
        return self.ds[self.rows[k]]

    def load_eval(self, i: int):
        return self.ds.load_eval(i)


if __name__ == "__main__":
    raise SystemExit(main())
