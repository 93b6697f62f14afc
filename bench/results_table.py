"""Reproduce the README's results table (paper Tables 1-2, on a synthgaze test split).

Runs, in order, every command of the table through the public CLI (``python -m gtd``),
each into its own folder under ``--runs``, then prints the table in Markdown and writes
it (with the commands, timings and hardware) to ``RUNS/results.json`` and ``RUNS/results.md``.
Rerunning skips finished runs (training resumes where it stopped).

    python generate.py --n 5000 --out data/synthgaze
    python bench/results_table.py --root data/synthgaze --runs runs/table

Rows: Random, Center (reference predictors), the GFIE head-crop baseline ("Hu et al."),
ours multi-stage (gaze module on the train split, then the pipeline from it), ours
end-to-end, the 17-joint ablation (multi-stage), the no-blur ablation (multi-stage from
the same gaze module), and the oracle (true gaze + true heatmap through retrieval).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROWS = [  # (label, modalities, privacy-preserving, gaze stage run or None, full run options or predictor)
    ("Random", "S", "no", None, "random"),
    ("Center", "S", "no", None, "center"),
    ("Head crop (GFIE baseline)", "H, S, D", "no", None, ["--variant", "headcrop"]),
    ("Ours, multi-stage", "UP, D, S (blurred)", "yes", "gaze_upper", ["--variant", "posedepth"]),
    ("Ours, end-to-end", "UP, D, S (blurred)", "yes", None, ["--variant", "posedepth"]),
    ("Ablation: full body (17 joints), multi-stage", "P, D, S (blurred)", "yes", "gaze_full",
     ["--variant", "posedepth_full"]),
    ("Ablation: no blur, multi-stage", "UP, D, S", "no", "gaze_upper",
     ["--variant", "posedepth", "--no-blur"]),
    ("Oracle (true gaze and heatmap)", "-", "-", None, "oracle"),
]
GAZE_RUNS = {"gaze_upper": ["--variant", "posedepth"], "gaze_full": ["--variant", "posedepth_full"]}


def run(cmd: list[str], log: Path) -> float:
    """Run a command, tee its output to ``log``; returns seconds; exits on failure."""
    print("$", shlex.join(cmd), flush=True)
    t0 = time.perf_counter()
    with open(log, "a") as f:
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT)
    if r.returncode != 0:
        sys.exit(f"results_table: command failed (exit {r.returncode}), see {log}: {shlex.join(cmd)}")
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", required=True, help="synthgaze dataset (GFIE layout)")
    ap.add_argument("--runs", required=True, help="folder for the runs and the table")
    ap.add_argument("--preset", default="cpu", choices=("cpu", "paper"))
    ap.add_argument("--gaze-epochs", type=int, default=8)
    ap.add_argument("--full-epochs", type=int, default=6)
    ap.add_argument("--max-train", type=int, default=1600, help="pipeline training rows per epoch (0 = all)")
    ap.add_argument("--gaze-max-train", type=int, default=3000, help="gaze-module training rows per epoch")
    ap.add_argument("--max-val", type=int, default=200, help="validation rows per epoch (0 = all)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    ap.add_argument("--num-workers", type=int, default=0)
    a = ap.parse_args()
    runs = Path(a.runs)
    runs.mkdir(parents=True, exist_ok=True)
    log = runs / "log.txt"
    py = [sys.executable, "-m", "gtd", "-q"]
    common = ["--root", a.root, "--preset", a.preset, "--max-train", str(a.max_train), "--max-val",
              str(a.max_val), "--threads", str(a.threads), "--num-workers", str(a.num_workers)]
    timings: dict[str, float] = {}
    commands: list[str] = []

    def train(name: str, extra: list[str]) -> Path:
        out = runs / name
        cmd = [*py, "train", *common, "--out", str(out), *extra]
        commands.append(shlex.join(cmd))
        timings[name] = run(cmd, log)
        return out

    for name, extra in GAZE_RUNS.items():
        if any(r[3] == name for r in ROWS):
            train(name, ["--stage", "gaze", "--epochs", str(a.gaze_epochs), *extra,
                         "--max-train", str(a.gaze_max_train)])
    results = []
    for i, (label, modalities, private, init, what) in enumerate(ROWS):
        metrics_path = runs / f"metrics_{i}.json"
        if isinstance(what, str):
            predictor = what
        else:
            extra = ["--stage", "full", "--epochs", str(a.full_epochs), *what]
            if init:
                extra += ["--init-from", str(runs / init / "model.pt")]
            predictor = str(train(f"full_{i}", extra) / "model.pt")
        cmd = [*py, "evaluate", "--root", a.root, "--split", a.split, "--predictor", predictor,
               "--out", str(metrics_path), "--threads", str(a.threads)]
        commands.append(shlex.join(cmd))
        timings[f"evaluate_{i}"] = run(cmd, log)
        m = json.loads(metrics_path.read_text())
        results.append({"method": label, "modalities": modalities, "privacy": private, **m})

    lines = ["| Method | Modalities | Privacy | 3D dist. (m) | Angle (deg) | AUC | 2D dist. "
             "| gaze-module angle (deg) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results:
        raw = f"{r['gaze_angle_deg']:.1f}" if "gaze_angle_deg" in r else "-"
        lines.append(f"| {r['method']} | {r['modalities']} | {r['privacy']} | {r['dist_3d']:.3f} | "
                     f"{r['angle_deg']:.1f} | {r['auc']:.3f} | {r['dist_2d']:.3f} | {raw} |")
    table = "\n".join(lines)
    print(table)
    info = {"hardware": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
            "python": platform.python_version(), "root": a.root, "split": a.split, "n": results[0]["n"],
            "args": vars(a), "timings_s": timings, "commands": commands, "results": results}
    (runs / "results.json").write_text(json.dumps(info, indent=2) + "\n")
    (runs / "results.md").write_text(table + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
