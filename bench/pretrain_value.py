"""What synthgaze pretraining is worth on a shifted target: from scratch vs fine-tuned, by target size.

    python bench/pretrain_value.py --pretrain data/synthgaze --target data/target --runs runs/pretrain

1. A pipeline is pretrained on ``--pretrain`` with the CPU recipe (gaze stage, then the full
   pipeline from it), or taken from ``--pretrained-ckpt``.
2. For each target size n (``--sizes``, rows of the target's training split, a seeded subset):
   - **scratch**: the full pipeline trained end to end on the n rows from random initialisation;
   - **pretrained**: the same run, initialised from the pretrained pipeline (``--init-from``:
     its architecture and data configuration are kept);
   both with the same budget: ``--steps`` optimiser steps of ``--batch-size`` (so the epochs
   per run are ``steps * batch / n``) and the same validation rows; the pretrained runs once
   per peak learning rate of ``--finetune-lr`` (``preset``: the preset's, as for scratch; e.g.
   ``preset,5e-5`` adds a gentler fine-tune).
3. Every model is scored on the target's test split with GFIE's protocol, next to the
   pretrained model used as it is (zero-shot) and the Center and cone references.

Writes RUNS/pretrain_value.json (every figure and command), RUNS/pretrain_value.md (the
table) and RUNS/pretrain_value.png (metrics against n). Rerunning resumes: finished runs are
kept. With the real GFIE as ``--target`` (after ``gtd pose``) it is the same command.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _runs import Runner, markdown_table, write_json

METRICS = (("dist_3d", "3D distance (m)"), ("angle_deg", "angle (deg)"), ("auc", "AUC"), ("dist_2d", "2D distance"))


def plot(rows: list[dict], zero_shot: dict, refs: dict[str, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METRICS), figsize=(3.4 * len(METRICS), 3.0))
    for ax, (key, title) in zip(axes, METRICS, strict=True):
        for i, init in enumerate(dict.fromkeys(r["init"] for r in rows)):
            pts = sorted((r["n"], r[key]) for r in rows if r["init"] == init)
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "os^vD"[i % 5] + "-", label=init)
        ax.axhline(zero_shot[key], color="grey", ls="--", label="pretrained, zero-shot")
        for name, m in refs.items():
            ax.axhline(m[key], color="black", ls=":", lw=0.8)
            ax.annotate(name, (ax.get_xlim()[0], m[key]), fontsize=7, va="bottom")
        ax.set_xscale("log")
        ax.set_xlabel("target training rows")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pretrain", required=True, help="synthgaze dataset to pretrain on")
    ap.add_argument("--target", required=True, help="target dataset (GFIE layout: a shifted synthgaze set or GFIE)")
    ap.add_argument("--runs", required=True, help="folder for the runs and the table")
    ap.add_argument("--pretrained-ckpt", default="", help="use this pipeline checkpoint instead of pretraining")
    ap.add_argument("--sizes", default="100,300,1000", help="target training rows (comma-separated)")
    ap.add_argument("--steps", type=int, default=400, help="optimiser steps of every target run")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--finetune-lr", default="preset", metavar="LR[,LR...]",
                    help="peak learning rates of the pretrained runs, one run each (default: preset, the "
                         "preset's, as for scratch; e.g. preset,5e-5 adds a gentler fine-tune)")
    ap.add_argument("--max-val", type=int, default=100, help="target validation rows per epoch")
    ap.add_argument("--pretrain-keypoints", default="detected", choices=("detected", "exact"),
                    help="key points of the pretraining (exact = a shift to the target's detector-like ones)")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--num-workers", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    sizes = sorted({int(x) for x in a.sizes.split(",") if x.strip()})
    if not sizes or min(sizes) < 1 or a.steps < 1 or a.batch_size < 1:
        ap.error("--sizes must be positive integers, --steps and --batch-size >= 1")
    lrs: list[float | None] = []
    for x in (x.strip() for x in a.finetune_lr.split(",")):
        try:
            lr = None if x == "preset" else float(x)
        except ValueError:
            lr = -1.0
        if lr is not None and not 0 < lr < 1:
            ap.error(f"--finetune-lr: {x!r} is neither 'preset' nor a learning rate in (0, 1)")
        if lr not in lrs:
            lrs.append(lr)
    r = Runner(Path(a.runs))
    common = ["--threads", str(a.threads), "--num-workers", str(a.num_workers), "--seed", str(a.seed)]

    pre = a.pretrained_ckpt
    if not pre:
        gaze = r.train("pretrain_gaze", ["--root", a.pretrain, "--stage", "gaze", "--preset", "cpu",
                                         "--keypoints", a.pretrain_keypoints, *common])
        pre = str(r.train("pretrain_full", ["--root", a.pretrain, "--stage", "full", "--preset", "cpu",
                                            "--init-from", str(gaze), *common]))
    rows = []
    for n in sizes:
        epochs = max(1, math.ceil(a.steps * a.batch_size / n))
        base = ["--root", a.target, "--stage", "full", "--preset", "cpu", "--max-train", str(n),
                "--max-val", str(a.max_val), "--epochs", str(epochs), "--batch-size", str(a.batch_size), *common]
        todo = [("scratch", "scratch", [])] + [
            ("pretrained" if lr is None else f"pretrained_lr{lr:g}", "pretrained" if lr is None else f"pretrained, lr {lr:g}",
             ["--init-from", pre] + ([] if lr is None else ["--lr", f"{lr:g}"])) for lr in lrs]
        for name, init, extra in todo:
            ckpt = r.train(f"{name}_{n}", [*base, *extra])
            m = r.evaluate(f"eval_{name}_{n}", a.target, str(ckpt))
            rows.append({**m, "test_n": m["n"], "init": init, "n": n, "epochs": epochs})  # n: training rows
    zero = r.evaluate("eval_zero_shot", a.target, pre)
    refs = {k: r.evaluate(f"eval_{k}", a.target, k) for k in ("center", "cone")}

    table_rows = ([{"method": "Center", **refs["center"]}, {"method": "Cone of the true gaze", **refs["cone"]},
                   {"method": "Pretrained, zero-shot", **zero}]
                  + [{"method": f"{x['init']}, {x['n']} rows ({x['epochs']} epochs)", **x} for x in rows])
    table = markdown_table(table_rows, [("method", "Target training")])
    print(table)
    runs = Path(a.runs)
    write_json(runs / "pretrain_value.json", {"args": vars(a), "pretrained": pre, "rows": rows, "zero_shot": zero,
                                              "references": refs, **r.info()})
    (runs / "pretrain_value.md").write_text(table + "\n")
    plot(rows, zero, {"Center": refs["center"]}, runs / "pretrain_value.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
