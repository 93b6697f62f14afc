"""Which key points to pretrain on: models trained on synthgaze's detector-like key points or on
a real estimator's (BlazePose), each tested on both (the real-estimator 2x2).

    python generate.py --n 5000
    python bench/keypoint_transfer.py --root data/synthgaze --bp-root data/synthgaze_bp --runs runs/table

1. **BlazePose's copy** (``--bp-root``, made once when it is missing): every file of ``--root``
   hard-linked (images, depth and labels shared, no second copy on disk), then ``gtd pose
   --estimator blazepose --overwrite`` over every split, which rewrites each extras file
   atomically, so that the copy's key points are its own and ``--root`` is untouched. Only the
   detected key points differ between the two folders: same frames, rows and layouts.
2. **Training**, for each key-point source and seed (``--seeds``): the ``cpu`` recipe's gaze
   stage, and for ``--full-seeds`` (on ``--full-sources``) the full pipeline from the gaze stage
   of its seed; on ``--root`` these are the
   results table's runs of ours (the same names and commands: ``--runs`` of
   ``bench/results_table.py`` reuses them), on ``--bp-root`` the same commands there.
3. **Scoring**: every model on both test splits, the gaze stage as its field-of-view cone
   (``--predictor cone:RUN/model.pt``), the pipeline as itself, with evaluate's per-row scores.
4. **The table**: each cell the mean ± sd over the seeds, with evaluate's 95 % layout interval;
   and each model's 3D distance and gaze-module angle *relative* to the model of the same stage
   trained and tested on synthgaze's key points (the real-estimator goal: tested on BlazePose's
   key points, the recommended route within 10 % of it), from a paired layout bootstrap on the
   same test rows (``gtd.metrics.paired_cluster_bootstrap``, seed ``s`` with seed ``s``), as a
   percentage of that reference's mean.

5. **Against the face** (``--headcrop``): GFIE's head-crop baseline (a crop of the unblurred face,
   no key points) for each of ``--full-seeds``, the results table's runs of it (the same names
   and commands; trained here when missing), scored on ``--root``'s test split (the same frames
   and rows as ``--bp-root``'s), and every full pipeline's paired difference to it, seed ``s``
   with seed ``s``: does the privacy-preserving pipeline reach the face-based one when its key
   points are a real estimator's?

Choices are the preset's and ``gtd train``'s (the epoch best on the valid split); the test split
is only scored. Writes RUNS/keypoint_transfer.json (every figure per seed, every command) and
RUNS/keypoint_transfer.md. Rerunning skips finished runs and scores.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _runs import (
    HEADERS,
    LEGEND,
    POSE_DONE,
    Runner,
    aggregate,
    blazepose_copy,
    markdown_table,
    paired_cells,
    paired_to,
    parse_seeds,
    read_rows,
    write_json,
)

SOURCES = {"detected": "synthgaze's detector-like key points", "blazepose": "BlazePose's key points"}
STAGES = {"gaze": "gaze stage, as its cone", "full": "full pipeline"}
REL_KEYS = (("dist_3d", "3D"), ("gaze_angle_deg", "gaze"))


def relative(paired: dict[str, Any], ref_mean: float, fmt: str = "+.1f") -> str:
    """A paired difference as a percentage of the reference's mean: ``+x.x % [lo, hi]``."""
    d, ci = paired["diff"], paired["ci"]
    text = f"{format(100 * d / ref_mean, fmt)} %"
    if ci is not None:
        text += f" [{format(100 * ci[0] / ref_mean, fmt)}, {format(100 * ci[1] / ref_mean, fmt)}]"
    return text


def table(rows: list[dict[str, Any]]) -> str:
    """The rows (one per stage, training source and test source) with their relative columns."""
    for x in rows:
        x["label"] = STAGES[x["stage"]]
        x["trained"] = SOURCES[x["train"]]
        x["tested"] = SOURCES[x["test"]]
        x["seed_text"] = ", ".join(map(str, x["seed_ids"]))
    main = markdown_table(rows, [("label", "Model"), ("trained", "Trained on"), ("tested", "Tested on"),
                                 ("seed_text", "Seeds")])
    head = ["Model", "Trained on", "Tested on", *(f"{h} vs trained and tested on synthgaze's [paired 95 %]"
                                                  for _, h in REL_KEYS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for x in rows:
        rel = x.get("relative")
        if not rel:
            continue
        lines.append("| " + " | ".join([x["label"], x["trained"], x["tested"],
                                        *(rel.get(k, "-") for k, _ in REL_KEYS)]) + " |")
    return (main + "\n\n" + LEGEND + "\n\n" + "\n".join(lines) + "\n\n"
            "Relative: the row's mean minus the reference's (the same stage, trained and tested on "
            "synthgaze's detector-like key points), as a percentage of the reference's mean, with the "
            "interval of a paired cluster bootstrap over the test layouts (both on the same rows; seed s "
            "with seed s, the seeds drawn too). 3D: 3D distance; gaze: the gaze module's angle.")


HEADCROP = "head crop (GFIE's baseline, the unblurred face; no key points)"


def headcrop_table(rows: list[dict[str, Any]], headcrop: list[list[dict]], ref_agg: dict[str, Any]) -> str:
    """Every full-pipeline row's paired difference to the head crop (``headcrop``: its per-row scores,
    one list per seed, in the rows' seed order), as a Markdown table with its legend; ``ref_agg`` is
    the head crop's :func:`aggregate`, shown first."""
    fulls = [x for x in rows if x["stage"] == "full"]
    per = {"headcrop": headcrop, **{f"{x['train']}/{x['test']}": x["rows"] for x in fulls}}
    paired = paired_to(per, "headcrop", ref_name="the head crop's")
    head = ["Full pipeline trained on", "Tested on", *(f"Δ {h} [paired 95 %]" for h in HEADERS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for x in fulls:
        p = paired[f"{x['train']}/{x['test']}"]
        cells = [SOURCES[x["train"]], SOURCES[x["test"]], *paired_cells(p)]
        lines.append("| " + " | ".join(cells) + " |")
        x["paired_to_headcrop"] = p
    ref = markdown_table([{**ref_agg, "label": HEADCROP, "seed_text": ", ".join(map(str, ref_agg["seed_ids"]))}],
                         [("label", "Model"), ("seed_text", "Seeds")])
    return (ref + "\n\n" + "\n".join(lines) + "\n\nThe full pipeline minus the head crop on the same test rows (lower "
            "is better but for the AUC), seed s with seed s; a paired cluster bootstrap over the test layouts and "
            "the seeds; * where the interval excludes 0.")


def build_rows(scores: dict[tuple[str, str, str], list[tuple[dict, list[dict]]]], seeds: list[int],
               full_seeds: list[int]) -> list[dict[str, Any]]:
    """The table's rows from ``scores``: (stage, trained on, tested on) -> per seed, evaluate's
    summary and its per-row scores. Each row: :func:`aggregate` of its seeds, and where the same
    stage has a model trained and tested on synthgaze's key points, its paired difference to it
    (``paired_to_reference``) and ``relative`` (the difference as a percentage of its mean)."""
    rows = []
    for stage in STAGES:
        ref = (stage, "detected", "detected")
        if ref not in scores:
            continue
        per = {f"{tr}/{te}": [r for _, r in runs] for (st, tr, te), runs in scores.items() if st == stage}
        paired = paired_to(per, "detected/detected", keys=tuple(k for k, _ in REL_KEYS))
        ref_agg = aggregate([summary for summary, _ in scores[ref]])
        for (st, tr, te), runs in scores.items():
            if st != stage:
                continue
            row = {"stage": stage, "train": tr, "test": te, **aggregate([summary for summary, _ in runs]),
                   "seed_ids": full_seeds if stage == "full" else seeds, "runs": [summary for summary, _ in runs],
                   "rows": [r for _, r in runs]}
            p = paired.get(f"{tr}/{te}")
            if p:
                row["paired_to_reference"] = p
                row["relative"] = {k: relative(p[k], ref_agg[k]) for k, _ in REL_KEYS if k in p and k in ref_agg}
            rows.append(row)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", required=True, help="synthgaze dataset (its detector-like key points)")
    ap.add_argument("--bp-root", required=True,
                    help="its copy with BlazePose's key points (made by hard links and gtd pose when missing)")
    ap.add_argument("--runs", required=True, help="folder for the runs and the table (the results table's reuses "
                                                   "its runs of ours)")
    ap.add_argument("--seeds", default="0,1", help="seeds of the gaze stage (comma-separated)")
    ap.add_argument("--full-seeds", default="0",
                    help="seeds of the full pipeline (comma-separated; 'none' for the gaze stage only); "
                         "each trains from the gaze stage of its seed")
    ap.add_argument("--full-sources", default="detected,blazepose",
                    help="key-point sources the full pipeline is trained on (comma-separated: detected, "
                         "blazepose); every one is tested on both")
    ap.add_argument("--headcrop", action="store_true",
                    help="also GFIE's head-crop baseline (the results table's runs, full_headcrop_seedS, one per "
                         "--full-seeds; trained when missing) and every full pipeline's paired difference to it")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    ap.add_argument("--num-workers", type=int, default=1)
    a = ap.parse_args()
    seeds = parse_seeds(ap, a.seeds)
    full_seeds = [] if a.full_seeds.strip().lower() == "none" else parse_seeds(ap, a.full_seeds, "--full-seeds")
    if a.headcrop and not full_seeds:
        ap.error("--headcrop pairs the full pipelines with the head crop: give --full-seeds")
    full_sources = [x.strip() for x in a.full_sources.split(",") if x.strip()]
    if not full_sources or set(full_sources) - set(SOURCES):
        ap.error(f"--full-sources: {a.full_sources!r}; give some of {', '.join(SOURCES)}")
    root, bp_root = Path(a.root), Path(a.bp_root)
    if not (root / "train_annotation.txt").is_file():
        ap.error(f"--root: {root} is not a synthgaze dataset (no train_annotation.txt)")
    if bp_root.resolve() == root.resolve():
        ap.error("--bp-root: give a folder other than --root (BlazePose's key points replace the copy's)")
    if bp_root.exists() and not (bp_root / POSE_DONE).exists() and not (bp_root / "train_annotation.txt").is_file():
        ap.error(f"--bp-root: {bp_root} exists and is not a copy of a synthgaze dataset")

    r = Runner(Path(a.runs))
    blazepose_copy(r, root, bp_root, "blazepose", a.threads)
    data = {"detected": a.root, "blazepose": a.bp_root}
    io = ["--preset", "cpu", "--threads", str(a.threads), "--num-workers", str(a.num_workers)]
    tag = {"detected": "", "blazepose": "_bp"}  # run names: the results table's for --root

    def evaluate(name: str, test: str, predictor: str) -> tuple[dict, list[dict]]:
        summary = r.evaluate(name, data[test], predictor, "test", per_sample=True)
        return summary, read_rows(Path(a.runs) / f"{name}.csv")

    scores: dict[tuple[str, str, str], list[tuple[dict, list[dict]]]] = {}
    for train in SOURCES:
        fulls = full_seeds if train in full_sources else []
        for s in sorted(set(seeds) | set(fulls)):
            gaze = r.train(f"gaze_upper{tag[train]}_seed{s}",
                           ["--root", data[train], *io, "--stage", "gaze", "--seed", str(s), "--variant", "posedepth"])
            full = None
            if s in fulls:
                full = r.train(f"full_ours{tag[train]}_seed{s}",
                               ["--root", data[train], *io, "--stage", "full", "--seed", str(s), "--variant",
                                "posedepth", "--init-from", str(gaze)])
            for test in SOURCES:
                on = "" if test == train else f"_on_{test}"
                if s in seeds:
                    scores.setdefault(("gaze", train, test), []).append(
                        evaluate(f"eval_cone_gaze_upper{tag[train]}_seed{s}{on}", test, f"cone:{gaze}"))
                if full is not None:
                    scores.setdefault(("full", train, test), []).append(
                        evaluate(f"eval_ours{tag[train]}_seed{s}{on}", test, str(full)))

    rows = build_rows(scores, seeds, full_seeds)
    text = table(rows)
    headcrop = None
    if a.headcrop:
        hc_runs = []
        for s in full_seeds:
            common = ["--root", a.root, *io]
            gaze = r.train(f"gaze_headcrop_seed{s}", [*common, "--stage", "gaze", "--seed", str(s), "--variant",
                                                      "headcrop", "--no-blur"])
            full = r.train(f"full_headcrop_seed{s}", [*common, "--stage", "full", "--seed", str(s), "--variant",
                                                      "headcrop", "--no-blur", "--init-from", str(gaze)])
            hc_runs.append(evaluate(f"eval_headcrop_seed{s}", "detected", str(full)))
        headcrop = {**aggregate([summary for summary, _ in hc_runs]), "seed_ids": full_seeds,
                    "runs": [summary for summary, _ in hc_runs]}
        text += "\n\n" + headcrop_table(rows, [r for _, r in hc_runs], headcrop)
    for x in rows:
        x.pop("rows", None)  # (the per-row scores stay in RUNS/*.csv)
    print(text)
    write_json(Path(a.runs) / "keypoint_transfer.json", {"args": vars(a), "rows": rows, "headcrop": headcrop,
                                                         **r.info()})
    (Path(a.runs) / "keypoint_transfer.md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
