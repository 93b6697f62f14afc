"""Reproduce the README's results table (the paper's Tables 1-2, on a synthgaze test split).

    python generate.py --n 5000
    python bench/results_table.py --root data/synthgaze --runs runs/table

``--rows`` picks some rows (e.g. ``--rows headcrop,e2e``; a cone row brings its pipeline's runs).
Every row is run through the public CLI (``python -m gtd``), each into its own folder under
``--runs``; rerunning skips finished runs (training resumes where it stopped). Learned rows
are trained with ``--seeds`` seeds (default 0 and 1) and reported as the mean with the
spread (half the range) of the seeds; the table is printed in Markdown and written, with every
command and its wall/CPU time, to RUNS/results.json and RUNS/results.md.

Rows:

- references: Random and Center (the paper's baselines), the field-of-view cone of the true
  gaze used as the heatmap (what the FoV maps hold at best), and kp-MLP (an MLP on the key
  points alone, with its cone): every learned row must beat them;
- GFIE's head-crop baseline, trained end to end on the unblurred scene as in GFIE;
- ours, multi-stage (gaze module, then the pipeline from it), and the cone of its own gaze
  (what its heatmap module adds);
- ours, end-to-end (from scratch, the heatmap loss reaching the gaze module: the paper's
  coupling, ``--heatmap-grad on``) and the stop-gradient variant (``--heatmap-grad off``,
  the CPU recipe's default: the gaze module learns from its own loss only);
- ablations: the 17-joint pose and the unblurred scene (multi-stage);
- the oracle (true gaze and true heatmap through retrieval: the protocol's ceiling).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _runs import Runner, write_json

KEYS = ("dist_3d", "angle_deg", "auc", "dist_2d", "gaze_angle_deg")
# (id for --rows, label, modalities, privacy, how): how is a reference predictor name, or a dict with the
# gaze stage to start from (None = end to end) and the full stage's extra options.
ROWS = [
    ("random", "Random", "S", "no", "random"),
    ("center", "Center", "S", "no", "center"),
    ("cone", "Cone of the true gaze (reference)", "D + true gaze", "-", "cone"),
    ("kp-mlp", "kp-MLP + its cone (reference)", "UP, D", "yes", "kp-mlp"),
    ("headcrop", "Head crop (GFIE baseline), from scratch, stop-gradient", "H, S, D", "no",
     {"gaze": None, "full": ["--variant", "headcrop", "--no-blur"]}),
    ("ours", "Ours, multi-stage", "UP, D, S (blurred)", "yes",
     {"gaze": "upper", "full": ["--variant", "posedepth"]}),
    ("cone-ours", "Cone of ours (multi-stage)'s gaze", "UP, D", "yes", {"cone_of": 5}),
    ("e2e", "Ours, end-to-end", "UP, D, S (blurred)", "yes",
     {"gaze": None, "full": ["--variant", "posedepth", "--heatmap-grad", "on"]}),
    ("e2e-stopgrad", "Ours, end-to-end, stop-gradient", "UP, D, S (blurred)", "yes",
     {"gaze": None, "full": ["--variant", "posedepth", "--heatmap-grad", "off"]}),
    ("ablation-17", "Ablation: full body (17 joints), multi-stage", "P, D, S (blurred)", "yes",
     {"gaze": "full", "full": ["--variant", "posedepth_full"]}),
    ("ablation-noblur", "Ablation: no blur, multi-stage", "UP, D, S", "no",
     {"gaze": "upper", "full": ["--variant", "posedepth", "--no-blur"]}),
    ("oracle", "Oracle (true gaze and heatmap)", "-", "-", "oracle"),
]
ROW_IDS = [r[0] for r in ROWS]
GAZE_RUNS = {"upper": ["--variant", "posedepth"], "full": ["--variant", "posedepth_full"]}


def cell(values: list[float], fmt: str) -> str:
    if len(values) == 1:
        return format(values[0], fmt)
    return f"{format(float(np.mean(values)), fmt)} ± {format((max(values) - min(values)) / 2, fmt)}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", required=True, help="synthgaze dataset (GFIE layout)")
    ap.add_argument("--runs", required=True, help="folder for the runs and the table")
    ap.add_argument("--preset", default="cpu", choices=("cpu", "paper"))
    ap.add_argument("--seeds", default="0,1", help="seeds of every learned row (comma-separated)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    ap.add_argument("--num-workers", type=int, default=1)
    ap.add_argument("--rows", default="all",
                    help=f"comma-separated rows to run and print (default all): {', '.join(ROW_IDS)}")
    ap.add_argument("--extra", default="", help="more train options for every run, e.g. '--max-train 800'")
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",") if s.strip()]
    if not seeds:
        ap.error("--seeds: give at least one seed")
    wanted = ROW_IDS if a.rows == "all" else [x.strip() for x in a.rows.split(",") if x.strip()]
    unknown = [x for x in wanted if x not in ROW_IDS]
    if unknown or not wanted:
        ap.error(f"--rows: unknown row {', '.join(unknown) or '(none given)'}; choose from {', '.join(ROW_IDS)}")
    r = Runner(Path(a.runs))
    common = ["--root", a.root, "--preset", a.preset, "--threads", str(a.threads), "--num-workers",
              str(a.num_workers), *a.extra.split()]

    results, per_seed = [], {}
    for i, (row_id, label, modalities, private, how) in enumerate(ROWS):
        needed = row_id in wanted or any(  # a cone row needs its pipeline's runs
            isinstance(h, dict) and h.get("cone_of") == i for rid, *_, h in ROWS if rid in wanted)
        if not needed:
            continue
        runs = []
        if isinstance(how, str):
            runs.append(r.evaluate(f"eval_{i}", a.root, how, a.split, ["--threads", str(a.threads)]))
        elif "cone_of" in how:
            for s in seeds:
                ckpt = per_seed[(how["cone_of"], s)]
                runs.append(r.evaluate(f"eval_{i}_seed{s}", a.root, f"cone:{ckpt}", a.split))
        else:
            for s in seeds:
                extra = ["--stage", "full", "--seed", str(s), *how["full"]]
                if how["gaze"] is not None:
                    gaze = r.train(f"gaze_{how['gaze']}_seed{s}", [*common, "--stage", "gaze", "--seed", str(s),
                                                                   *GAZE_RUNS[how["gaze"]]])
                    extra += ["--init-from", str(gaze)]
                ckpt = r.train(f"full_{i}_seed{s}", [*common, *extra])
                per_seed[(i, s)] = ckpt
                runs.append(r.evaluate(f"eval_{i}_seed{s}", a.root, str(ckpt), a.split))
        if row_id not in wanted:
            continue
        row = {"row": row_id, "method": label, "modalities": modalities, "privacy": private, "n": runs[0]["n"],
               "seeds": len(runs), "runs": runs}
        for k in KEYS:
            vals = [x[k] for x in runs if k in x]
            if vals:
                row[k] = float(np.mean(vals))
                row[f"{k}_spread"] = (max(vals) - min(vals)) / 2
                row[f"{k}_cell"] = cell(vals, ".3f" if k in ("dist_3d", "auc", "dist_2d") else ".1f")
        results.append(row)

    lines = [("| Method | Modalities | Privacy | 3D dist. (m) | Angle (deg) | AUC | 2D dist. "
              "| gaze-module angle (deg) |"), "|---|---|---|---|---|---|---|---|"]
    for x in results:
        lines.append(f"| {x['method']} | {x['modalities']} | {x['privacy']} | {x['dist_3d_cell']} | "
                     f"{x['angle_deg_cell']} | {x['auc_cell']} | {x['dist_2d_cell']} | "
                     f"{x.get('gaze_angle_deg_cell', '-')} |")
    table = "\n".join(lines)
    print(table)
    runs_dir = Path(a.runs)
    write_json(runs_dir / "results.json", {"root": a.root, "split": a.split, "args": vars(a), "results": results,
                                           **r.info()})
    (runs_dir / "results.md").write_text(table + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
