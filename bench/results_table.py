"""Reproduce the results table of docs/results.md (the paper's Tables 1-2, on a synthgaze test split).

    python generate.py --n 5000
    python bench/results_table.py --root data/synthgaze --runs runs/table

``--rows`` picks some rows (e.g. ``--rows headcrop,e2e``; a cone row brings its pipeline's runs).
Every row is run through the public CLI (``python -m gtd``), each into its own folder under
``--runs``; rerunning skips finished runs (training resumes where it stopped). Learned rows
are trained with ``--seeds`` seeds (default 0, 1 and 2) and reported as the mean ± the standard
deviation across seeds; every cell also carries the 95 % interval of a cluster bootstrap over
the test layouts (``gtd evaluate``'s, per seed, averaged over the seeds bound by bound), and
every row its numbers of test rows and layouts. The table is printed in Markdown and written,
with a per-seed table, every seed's figures and every command with its wall/CPU time, to
RUNS/results.json and RUNS/results.md.

Every choice is made on the valid split: ``model.pt`` of a run is its epoch with the best
validation score (``gtd train``), the schedules and learning rates are the preset's; the test
split is scored once per trained model, at the end.

Rows:

- references: Random and Center (the paper's baselines), the field-of-view cone of the true
  gaze used as the heatmap (what the FoV maps hold at best), and two kp-MLPs with their cones:
  ``kp-mlp`` on the 2D key points alone, ``kp-mlp-3d`` on our gaze module's pose inputs (2D key
  points, scores, depth-derived 3D joints, the eye's viewing ray), each fitted once per seed
  (``gtd evaluate --seed``) and paired seed with seed; every learned row must beat them;
- GFIE's head-crop baseline on the unblurred scene, with the same schedule and budget as ours:
  its gaze module (the head crop) trained in a gaze stage, then the full pipeline from it;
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _runs import (
    HEADERS,
    LEGEND,
    Runner,
    aggregate,
    markdown_table,
    paired_cells,
    paired_to,
    parse_seeds,
    read_rows,
    write_json,
)

# (id for --rows, label, modalities, privacy, how): how is a reference predictor name, or a dict with the
# gaze stage to start from (None = end to end) and the full stage's extra options.
ROWS = [
    ("random", "Random", "S", "no", "random"),
    ("center", "Center", "S", "no", "center"),
    ("cone", "Cone of the true gaze (reference)", "D + true gaze", "-", "cone"),
    ("kp-mlp", "kp-MLP, 2D key points only, + its cone (reference)", "UP", "yes", "kp-mlp"),
    ("kp-mlp-3d", ("kp-MLP, our gaze module's pose inputs (2D + scores + 3D joints + eye ray), + its cone "
                   "(reference)"), "UP, D", "yes", "kp-mlp-3d"),
    ("headcrop", "Head crop (GFIE baseline), multi-stage", "H, S, D", "no",
     {"gaze": "headcrop", "full": ["--variant", "headcrop", "--no-blur"]}),
    ("ours", "Ours, multi-stage", "UP, D, S (blurred)", "yes",
     {"gaze": "upper", "full": ["--variant", "posedepth"]}),
    ("cone-ours", "Cone of ours (multi-stage)'s gaze", "UP, D", "yes", {"cone_of": "ours"}),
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
# References that learn (an MLP fitted on the training split): one fit per seed, like the learned rows.
SEEDED_REFERENCES = ("kp-mlp", "kp-mlp-3d")
GAZE_RUNS = {"upper": ["--variant", "posedepth"], "full": ["--variant", "posedepth_full"],
             "headcrop": ["--variant", "headcrop", "--no-blur"]}


PAIRED_REF = "ours"
PAIRED_LEGEND = (
    "Paired differences to ours, multi-stage (the row minus ours; lower is better but for the AUC): both "
    "are scored on the same test rows, so a bootstrap resample draws the test layouts once and takes both "
    "means on it (gtd.metrics.paired_cluster_bootstrap, 1000 resamples: the layout draws of evaluate's "
    "intervals); with several seeds each resample also draws the seeds with replacement (a seeded "
    "row's seed s paired with ours' seed s), and a deterministic reference (one run) is paired with "
    "every seed of ours. * marks an interval that "
    "excludes 0: the two differ beyond the layouts' and the seeds' spread.")


def paired_table(results: list[dict]) -> str:
    """The rows' paired differences to ours (``row["paired_to_ours"]``: metric -> a
    :func:`gtd.metrics.paired_cluster_bootstrap`) as a Markdown table with its legend."""
    head = ["Method", *(f"Δ {h} [paired 95 %]" for h in HEADERS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for x in results:
        p = x.get("paired_to_ours")
        if not p:
            continue
        cells = [x["method"], *paired_cells(p)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n\n" + PAIRED_LEGEND


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", required=True, help="synthgaze dataset (GFIE layout)")
    ap.add_argument("--runs", required=True, help="folder for the runs and the table")
    ap.add_argument("--preset", default="cpu", choices=("cpu", "paper"))
    ap.add_argument("--seeds", default="0,1,2", help="seeds of every learned row (comma-separated)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    ap.add_argument("--num-workers", type=int, default=1)
    ap.add_argument("--rows", default="all",
                    help=f"comma-separated rows to run and print (default all): {', '.join(ROW_IDS)}")
    ap.add_argument("--extra", default="", help="more train options for every run, e.g. '--max-train 800'")
    a = ap.parse_args()
    seeds = parse_seeds(ap, a.seeds)
    wanted = ROW_IDS if a.rows == "all" else [x.strip() for x in a.rows.split(",") if x.strip()]
    unknown = [x for x in wanted if x not in ROW_IDS]
    if unknown or not wanted:
        ap.error(f"--rows: unknown row {', '.join(unknown) or '(none given)'}; choose from {', '.join(ROW_IDS)}")
    r = Runner(Path(a.runs))
    common = ["--root", a.root, "--preset", a.preset, "--threads", str(a.threads), "--num-workers",
              str(a.num_workers), *a.extra.split()]

    results, ckpts, per_row = [], {}, {}
    for row_id, label, modalities, private, how in ROWS:
        needed = row_id in wanted or any(  # a cone row needs its pipeline's runs
            isinstance(h, dict) and h.get("cone_of") == row_id for rid, *_, h in ROWS if rid in wanted)
        if not needed:
            continue
        runs = []
        if how in SEEDED_REFERENCES:  # learned references: fitted once per seed (evaluate --seed)
            for s in seeds:
                runs.append(r.evaluate(f"eval_{row_id}_seed{s}", a.root, how, a.split,
                                       ["--threads", str(a.threads), "--seed", str(s)], per_sample=True))
            names = [f"eval_{row_id}_seed{s}" for s in seeds]
        elif isinstance(how, str):
            runs.append(r.evaluate(f"eval_{row_id}", a.root, how, a.split, ["--threads", str(a.threads)],
                                   per_sample=True))
            names = [f"eval_{row_id}"]
        elif "cone_of" in how:
            for s in seeds:
                ckpt = ckpts[(how["cone_of"], s)]
                runs.append(r.evaluate(f"eval_{row_id}_seed{s}", a.root, f"cone:{ckpt}", a.split, per_sample=True))
            names = [f"eval_{row_id}_seed{s}" for s in seeds]
        else:
            for s in seeds:
                extra = ["--stage", "full", "--seed", str(s), *how["full"]]
                if how["gaze"] is not None:
                    gaze = r.train(f"gaze_{how['gaze']}_seed{s}", [*common, "--stage", "gaze", "--seed", str(s),
                                                                   *GAZE_RUNS[how["gaze"]]])
                    extra += ["--init-from", str(gaze)]
                ckpt = r.train(f"full_{row_id}_seed{s}", [*common, *extra])
                ckpts[(row_id, s)] = ckpt
                runs.append(r.evaluate(f"eval_{row_id}_seed{s}", a.root, str(ckpt), a.split, per_sample=True))
            names = [f"eval_{row_id}_seed{s}" for s in seeds]
        per_row[row_id] = [read_rows(Path(a.runs) / f"{n}.csv") for n in names]
        if row_id not in wanted:
            continue
        seeded = not isinstance(how, str) or how in SEEDED_REFERENCES
        row = {"row": row_id, "method": label, "modalities": modalities, "privacy": private,
               **aggregate(runs), "seed_ids": seeds if seeded else [], "runs": runs}
        row["seeds"] = ", ".join(map(str, seeds)) if seeded else "-"  # "-": a reference, one deterministic run
        results.append(row)

    first = [("method", "Method"), ("modalities", "Modalities"), ("privacy", "Privacy"), ("seeds", "Seeds")]
    per_seed = [{"method": x["method"], "seed": s, **run} for x in results if x["seed_ids"]
                for s, run in zip(x["seed_ids"], x["runs"], strict=True)]
    table = (markdown_table(results, first) + "\n\n" + LEGEND + "\n\nPer seed (the interval is that seed's):\n\n"
             + markdown_table(per_seed, [("method", "Method"), ("seed", "Seed")]))
    if PAIRED_REF in per_row and len(results) > 1:
        paired = paired_to({x["row"]: per_row[x["row"]] for x in results} | {PAIRED_REF: per_row[PAIRED_REF]},
                           PAIRED_REF, tile_single=True, ref_name="ours (multi-stage)'s")
        for x in results:
            if x["row"] in paired:
                x["paired_to_ours"] = paired[x["row"]]
        table += "\n\n" + paired_table(results)
    print(table)
    runs_dir = Path(a.runs)
    write_json(runs_dir / "results.json", {"root": a.root, "split": a.split, "args": vars(a), "results": results,
                                           **r.info()})
    (runs_dir / "results.md").write_text(table + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
