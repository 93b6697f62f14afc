"""The ``paper`` preset on a GPU, for a short fixed budget: samples/s and the test metrics.

Trains the paper's multi-stage recipe (ResNet-50 gaze module at 224 px, then the full
pipeline from it) for ``--steps`` optimiser steps per stage, once in float32 and once with
bf16 autocast and channels-last tensors (``gtd train --amp bf16 --channels-last``), and
prints, per run: training samples/s of the real loop (loader, augmentation, forward,
backward, Adam) and the test metrics of the full pipeline (GFIE's
protocol). The budget is far from the paper's 30 + 50 epochs: the metrics show that the path
runs end to end on the GPU, not the paper's accuracy.

    python bench/gpu_train_check.py --root data/synthgaze [--steps 200] [--runs RUN_DIR]
    python bench/gpu_train_check.py --root DATA --device cpu --steps 1 --batch 2 --max-val 4 --max-test 4
                                                                    # a dry run without a GPU

Without a CUDA device (and without ``--device cpu``) it says so and exits 0. ImageNet weights
are used when torchvision has them cached (``--pretrained imagenet``); the default ``none``
needs no download. One JSON line per run, then a summary line with the bf16 / float32 ratio.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import torch


def _train(root: str, out: Path, stage: str, steps: int, batch: int, extra: list[str], args) -> float:
    """Run one ``gtd train`` stage for about ``steps`` steps; returns its samples/s."""
    cmd = [sys.executable, "-m", "gtd", "-q", "train", "--root", root, "--out", str(out), "--stage", stage,
           "--preset", "paper", "--epochs", "1", "--batch-size", str(batch),
           "--max-train", str(steps * batch), "--max-val", str(args.max_val), "--device", args.device,
           "--num-workers", str(args.num_workers), "--pretrained", args.pretrained, "--overwrite", *extra]
    print("+", " ".join(cmd), file=sys.stderr, flush=True)
    subprocess.run(cmd, check=True)
    with open(out / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return float(rows[-1]["train_samples_per_s"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True, help="a GFIE-layout dataset (e.g. python generate.py --n 5000)")
    ap.add_argument("--steps", type=int, default=200, help="optimiser steps per stage (default 200)")
    ap.add_argument("--device", default="cuda", help="cuda (default) or cpu for a dry run")
    ap.add_argument("--batch", type=int, default=0, help="batch size of both stages (default: the paper's 128 / 32)")
    ap.add_argument("--num-workers", type=int, default=8)
    ap.add_argument("--max-val", type=int, default=256)
    ap.add_argument("--max-test", type=int, default=0, help="test rows evaluated (0 = all)")
    ap.add_argument("--pretrained", default="none", help="imagenet | none | FILE.pth (default none)")
    ap.add_argument("--runs", default="", help="keep the runs here (default: a temporary folder)")
    a = ap.parse_args()
    if a.steps < 1 or a.batch < 0:
        ap.error("--steps must be >= 1 and --batch >= 0")
    if a.device.startswith("cuda") and not torch.cuda.is_available():
        print(json.dumps({"gpu": None, "note": "no CUDA device: nothing measured (use --device cpu for a dry run)"}))
        return 0
    gpu = torch.cuda.get_device_name(0) if a.device.startswith("cuda") else None
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(a.runs or tmp)
        results = {}
        for name, extra in (("float32", []), ("bf16_channels_last", ["--amp", "bf16", "--channels-last"])):
            gaze = _train(a.root, runs / name / "gaze", "gaze", a.steps, a.batch or 128, extra, a)
            full_extra = [*extra, "--init-from", str(runs / name / "gaze" / "model.pt")]
            full = _train(a.root, runs / name / "full", "full", a.steps, a.batch or 32, full_extra, a)
            metrics = runs / name / "test.json"
            subprocess.run([sys.executable, "-m", "gtd", "-q", "evaluate", "--root", a.root, "--split", "test",
                            "--predictor", str(runs / name / "full" / "model.pt"), "--out", str(metrics),
                            "--device", a.device, "--max-samples", str(a.max_test)], check=True)
            results[name] = {"gpu": gpu, "run": name, "steps_per_stage": a.steps,
                             "gaze_samples_per_s": round(gaze, 1), "full_samples_per_s": round(full, 1),
                             "test": json.loads(metrics.read_text())}
            print(json.dumps(results[name]), flush=True)
    f32, bf = results["float32"], results["bf16_channels_last"]
    print(json.dumps({"gpu": gpu,
                      "bf16_over_float32_gaze": round(bf["gaze_samples_per_s"] / f32["gaze_samples_per_s"], 2),
                      "bf16_over_float32_full": round(bf["full_samples_per_s"] / f32["full_samples_per_s"], 2)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
