"""What each generator factor is worth for transfer to one fixed hard target.

    python bench/factor_study.py --out runs/factor_study

1. **The hard target** is generated once (``--target-frames`` frames, seed ``--target-seed``):
   another scene family and camera than the sources' (``bench/scenes/living_room_high_camera.yaml``,
   a living room filmed from near the ceiling; the sources are offices filmed from a tripod),
   idle-heavy behaviour (``--activity idle=0.8`` and 0.05 of each of four others), five frames
   per scene layout (many layouts, so the layout bootstrap has something to resample), and the
   key points of a real estimator (``gtd pose --estimator blazepose``). The study trains on it
   only in its fine-tune rows (its train split, ``--finetune-rows`` rows).
2. **One source per factor**, each generated with ONE switch changed from the generator's defaults
   (``--scene office``, ``--frames`` frames, seed ``--source-seed``; every source has the same
   frames, people and targets, only the switch differs):

   ========== ===========================================================================
   baseline    the defaults (format 5's skinned bodies, balanced behaviour, measured key-point
               confidence model, Kinect depth noise, 640x360)
   capsule     ``--bodies capsule`` (format 3's rigid bodies)
   skinned_v4  ``--bodies skinned_v4`` (format 4's skinned bodies: no front/back clothing cue,
               box shoes, format 4's face contrast)
   v3          ``--behaviour v3`` (format 3's behaviour)
   oracle      ``--keypoints-model oracle`` (format 3's key-point noise model)
   nonoise     ``--depth-noise none`` (the exact depth render)
   lowres      ``--resolution 320x180``
   blazepose   the baseline's frames with BlazePose's key points (``gtd pose``): the key-point
               source
   ========== ===========================================================================

3. For each source and seed: the gaze stage of the ``cpu`` recipe pretrained with one fixed
   budget (``--max-train`` rows, ``--epochs``, ``--batch-size``, the same for every row), then scored on the
   target's test split **zero-shot** as the gaze's field-of-view cone (``gtd evaluate
   --predictor cone:RUN/model.pt``) and **after a small fine-tune** (``gtd train --stage gaze
   --init-from RUN/model.pt`` on ``--finetune-rows`` target train rows for ``--finetune-epochs``),
   scored the same way. Every cell has evaluate's 95 % interval (cluster bootstrap over the test
   layouts) and each row its difference to the baseline (mean over seeds).
4. **Paired differences.** Every row is scored on the same target test rows (evaluate's
   ``--per-sample`` rows are kept beside each summary), so each factor's difference to the
   baseline gets its own interval (:func:`paired_to_baseline`): a paired cluster bootstrap over
   the test layouts (one draw of the layouts, both models' mean on it), per seed (seed ``s``
   against the baseline's seed ``s``) and across the seeds (each resample also draws the seeds),
   in a second table with the metrics whose interval excludes 0.

Writes OUT/factor_study.json (every figure, per seed, the paired differences and every command)
and OUT/factor_study.md (the tables). Rerunning resumes: generated sets, finished runs and scores
are kept.

**Budget and its weakness.** The defaults (350 source frames, 300 training rows, 4 epochs at
batch 16: about 75 optimiser steps; 150 target rows, 2 fine-tune epochs: about 20 steps; one
seed) ran the study in about 14 minutes on 2 CPU cores when it had the seven factors before
``skinned_v4`` (generation and BlazePose about 3.5 minutes, each factor about 1.5 minutes).
The models are weak at that budget (the gaze module is far from converged): read the contrasts
between rows, with their intervals, not the absolute figures, and a difference inside the
intervals as no finding. One seed measures neither the training noise nor a factor's effect
across seeds; ``--seeds 0,1,2`` and larger ``--frames``/``--max-train``/
``--epochs`` give a firmer study at several times the cost. The full pipeline (heatmap stage) is
not trained here; the cone turns the gaze into a heatmap.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _runs import (
    Runner,
    aggregate,
    blazepose_copy,
    blazepose_keypoints,
    cell,
    markdown_table,
    paired_to,
    parse_seeds,
    read_rows,
    write_json,
)

ROOT = Path(__file__).resolve().parents[1]
TARGET_SCENE = ROOT / "bench" / "scenes" / "living_room_high_camera.yaml"
TARGET_ACTIVITY = "idle=0.8,pointing=0.05,touching=0.05,reaching=0.05,holding=0.05"
SOURCE_SCENE = "office"
# factor -> (the generator's one switch, whether BlazePose replaces the key points)
FACTORS: dict[str, tuple[list[str], str]] = {
    "baseline": ([], "the defaults"),
    "capsule": (["--bodies", "capsule"], "--bodies capsule"),
    "skinned_v4": (["--bodies", "skinned_v4"], "--bodies skinned_v4 (format 4's bodies)"),
    "v3": (["--behaviour", "v3"], "--behaviour v3"),
    "oracle": (["--keypoints-model", "oracle"], "--keypoints-model oracle"),
    "nonoise": (["--depth-noise", "none"], "--depth-noise none"),
    "lowres": (["--resolution", "320x180"], "--resolution 320x180"),
    "blazepose": ([], "key points from BlazePose (gtd pose)"),
}
DIFF_KEYS = (("dist_3d", ".3f"), ("gaze_angle_deg", ".1f"), ("auc", ".3f"))
PAIRED_KEYS = (*DIFF_KEYS, ("angle_deg", ".1f"))  # paired to the baseline (the table shows DIFF_KEYS)
PAIRED_LEGEND = (
    "Paired differences to the baseline of the same regime (the row minus the baseline; 3D distance m, "
    "gaze-module angle deg, AUC; lower is better but for the AUC). Both models are scored on the same "
    "target test rows, so one bootstrap resample draws the test layouts once and takes both models' mean "
    "on it (gtd.metrics.paired_cluster_bootstrap: 1000 resamples, the layout draws of evaluate's "
    "intervals). Δ [95 %]: the mean over the seeds of the per-seed differences, its interval from "
    "resamples that draw the layouts and the seeds (with replacement) together, so that it holds the "
    "seed-to-seed spread too. Per seed: each seed's difference (pretrained, and fine-tuned, with that "
    "seed for both rows), * where its own paired interval excludes 0. Excludes 0: the metrics whose "
    "interval across seeds lies on one side of 0, whether the factor is better or worse there, and in "
    "brackets how many seeds' own paired intervals exclude 0 on that side. With a few seeds, drawing "
    "the seeds spans little more than their range: a seed count below all seeds is a weak finding.")
LEGEND = ("Each cell: the mean (± the sd across seeds when several ran) and in brackets evaluate's 95 % "
          "interval of a cluster bootstrap over the target's test layouts (1000 resamples; averaged over "
          "the seeds, bound by bound). Δ: the row's mean minus the baseline's (3D distance m, gaze-module "
          "angle deg, AUC). Rows / layouts: target test rows scored and the scene layouts they come from.")


def synthgaze_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("synthgaze")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "synthgaze"]


def generate(r: Runner, out: Path, n: int, seed: int, args: list[str], name: str) -> None:
    """Generate a synthgaze set once (a finished set, marked by OUT/.done, is kept)."""
    if (out / ".done").exists():
        r.commands.append({"name": name, "cached": str(out)})
        return
    r.run([*synthgaze_cmd(), "generate", "-q", "--n", str(n), "--out", str(out), "--seed", str(seed),
           "--overwrite", *args], name)
    (out / ".done").write_text("")


def diff_cells(row: dict[str, Any], base: dict[str, Any] | None) -> dict[str, str]:
    out = {}
    for k, fmt in DIFF_KEYS:
        if base is None or k not in row or k not in base:
            out[f"d_{k}"] = "-"
        elif row is base:
            out[f"d_{k}"] = "(ref.)"
        else:
            out[f"d_{k}"] = format(row[k] - base[k], "+" + fmt)
    return out


def paired_to_baseline(runs: dict[str, list[list[dict[str, Any]]]],
                       keys: tuple[str, ...] = tuple(k for k, _ in PAIRED_KEYS),
                       n_boot: int = 1000, seed: int = 0) -> dict[str, dict[str, dict[str, Any]]]:
    """Each factor's paired difference to the baseline on the same test rows, per metric
    (:func:`_runs.paired_to` with ``"baseline"`` as the reference: seed ``s`` of a factor is paired
    with seed ``s`` of the baseline, rows matched by ``index``; ValueError when a factor's rows or
    seed count differ from the baseline's)."""
    if "baseline" not in runs:
        raise ValueError("paired_to_baseline needs the baseline's runs")
    return paired_to(runs, "baseline", keys, n_boot=n_boot, seed=seed)


def paired_cells(p: dict[str, Any] | None, fmt: str) -> tuple[str, str]:
    """(``Δ [lo, hi]``, the per-seed differences) of a :func:`gtd.metrics.paired_cluster_bootstrap`."""
    if p is None:
        return "-", "-"
    f = "+" + fmt
    d = format(p["diff"], f)
    if p["ci"] is not None:
        d += f" [{format(p['ci'][0], f)}, {format(p['ci'][1], f)}]"
    seeds = " / ".join(format(s["diff"], f) + ("*" if s["excludes_0"] else "") for s in p["per_seed"])
    return d, seeds


HIGHER_IS_BETTER = ("auc",)
LABELS = {"dist_3d": "3D", "gaze_angle_deg": "gaze angle", "auc": "AUC", "angle_deg": "angle"}


def excludes_cell(key: str, p: dict[str, Any]) -> str:
    """``3D better (2/3)``: the metric, the factor's side of 0 (better or worse than the baseline)
    and how many seeds' own paired intervals exclude 0 on that side."""
    up = p["diff"] > 0
    agree = sum(1 for s in p["per_seed"] if s["excludes_0"] and (s["diff"] > 0) == up)
    return f"{LABELS[key]} {'better' if up == (key in HIGHER_IS_BETTER) else 'worse'} ({agree}/{len(p['per_seed'])})"


def paired_table(rows: list[dict[str, Any]]) -> str:
    """The paired differences of the rows that have them (``row["paired"]``: metric -> a
    :func:`gtd.metrics.paired_cluster_bootstrap`) as a Markdown table; "" when none has them."""
    rows = [x for x in rows if x.get("paired")]
    if not rows:
        return ""
    head = ["Factor", "On the target"]
    for k, _ in DIFF_KEYS:
        head += [f"Δ {LABELS[k]} [paired 95 %]", "per seed"]
    head.append("Excludes 0")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for x in rows:
        cells = [x["factor"], x["regime"]]
        for k, fmt in DIFF_KEYS:
            cells += paired_cells(x["paired"].get(k), fmt)
        excl = [excludes_cell(k, x["paired"][k]) for k, _ in DIFF_KEYS if k in x["paired"] and x["paired"][k]["excludes_0"]]
        cells.append(", ".join(excl) or "none")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n\n" + PAIRED_LEGEND


def table(rows: list[dict[str, Any]], seeds: list[int]) -> str:
    """The study's Markdown table: zero-shot and fine-tuned rows of every factor, each with
    its metrics, intervals, counts and its difference to the baseline's row of the same regime."""
    out_rows = []
    for regime in ("zero-shot", "fine-tuned"):
        sub = [x for x in rows if x["regime"] == regime]
        base = next((x for x in sub if x["factor"] == "baseline"), None)
        for x in sub:
            d = diff_cells(x, base)
            out_rows.append({**x, "delta": " / ".join(d[f"d_{k}"] for k, _ in DIFF_KEYS)})
    md = markdown_table(out_rows, [("factor", "Factor"), ("switch", "Switch"), ("regime", "On the target"),
                                   ("delta", "Δ 3D / gaze angle / AUC")])
    note = (f"Seeds: {', '.join(map(str, seeds))}"
            + (" (one seed was run: no spread across seeds is measured)." if len(seeds) == 1 else "."))
    paired = paired_table(rows)
    return md + "\n\n" + LEGEND + ("\n\n" + paired if paired else "") + "\n\n" + note


class KeptScores(Runner):
    """A :class:`Runner` that runs nothing (``--table-only``): finished runs and kept scores are
    used, anything missing is a one-line error."""

    def run(self, cmd: list[str], name: str) -> float:
        sys.exit(f"factor_study.py: --table-only: {name} is not kept in {self.folder}; run the study "
                 "without --table-only first")

    def train(self, name: str, args: list[str]) -> Path:
        model = self.folder / name / "model.pt"
        if not model.exists():
            self.run([], name)
        self.commands.append({"name": name, "cached": str(model)})
        return model


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="work folder (generated sets, runs, scores, the table)")
    ap.add_argument("--frames", type=int, default=350, help="frames of each source set (default 350)")
    ap.add_argument("--target-frames", type=int, default=700, help="frames of the hard target (default 700)")
    ap.add_argument("--max-train", type=int, default=300, help="source rows each pretraining uses (default 300)")
    ap.add_argument("--epochs", type=int, default=4, help="pretraining epochs (default 4)")
    ap.add_argument("--batch-size", type=int, default=16,
                    help="batch of the pretraining and the fine-tune (default 16: the preset's 128 would give "
                         "a handful of steps at this size)")
    ap.add_argument("--max-steps", type=int, default=0, help="cap on pretraining optimiser steps (0 = none)")
    ap.add_argument("--finetune-rows", type=int, default=150, help="target train rows of the fine-tune (default 150)")
    ap.add_argument("--finetune-epochs", type=int, default=2, help="fine-tune epochs (default 2; 0 = no fine-tune rows)")
    ap.add_argument("--max-val", type=int, default=50, help="validation rows per epoch (default 50)")
    ap.add_argument("--seeds", default="0", help="training seeds, comma-separated (default 0)")
    ap.add_argument("--factors", default=",".join(FACTORS),
                    help=f"factors to run, comma-separated (default all: {','.join(FACTORS)}); "
                         "the baseline is always run")
    ap.add_argument("--source-seed", type=int, default=0, help="generator seed of every source (default 0)")
    ap.add_argument("--target-seed", type=int, default=1000, help="generator seed of the target (default 1000)")
    ap.add_argument("--workers", type=int, default=2, help="generator worker processes (default 2)")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = default)")
    ap.add_argument("--table-only", action="store_true",
                    help="run nothing: make the tables from the runs and scores kept in OUT (an error names "
                         "the first one missing)")
    ap.add_argument("--json", default="", metavar="FILE", help="also write every figure here (default: OUT/factor_study.json)")
    a = ap.parse_args(argv)
    a.seed_list = parse_seeds(ap, a.seeds)
    names = [x.strip() for x in a.factors.split(",") if x.strip()]
    bad = [x for x in names if x not in FACTORS]
    if bad:
        ap.error(f"--factors: unknown factor(s) {', '.join(bad)}; choose from {', '.join(FACTORS)}")
    a.factor_list = ["baseline", *[f for f in dict.fromkeys(names) if f != "baseline"]]
    for flag, v, lo in (("--frames", a.frames, 1), ("--target-frames", a.target_frames, 1),
                        ("--max-train", a.max_train, 1), ("--epochs", a.epochs, 1), ("--batch-size", a.batch_size, 1),
                        ("--max-steps", a.max_steps, 0), ("--finetune-rows", a.finetune_rows, 1),
                        ("--finetune-epochs", a.finetune_epochs, 0), ("--max-val", a.max_val, 1),
                        ("--workers", a.workers, 1), ("--threads", a.threads, 0)):
        if v < lo:
            ap.error(f"{flag} must be >= {lo}, got {v}")
    return a


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    out = Path(a.out)
    if a.table_only and not out.is_dir():
        sys.exit(f"factor_study.py: --table-only: {out} is not a folder of the study")
    r = KeptScores(out) if a.table_only else Runner(out)
    data = out / "data"
    io = ["--threads", str(a.threads), "--num-workers", "1", "--batch-size", str(a.batch_size)]
    gen_common = ["--workers", str(a.workers)]

    # 1. the hard target (--table-only: only the scores are read, the generated sets may be gone)
    target = data / "target"
    sources: dict[str, Path] = {f: data / f for f in a.factor_list}
    if not a.table_only:
        generate(r, target, a.target_frames, a.target_seed,
                 ["--scene", str(TARGET_SCENE), "--activity", TARGET_ACTIVITY, "--frames-per-scene", "5", *gen_common],
                 "generate_target")
        blazepose_keypoints(r, target, "pose_target", a.threads)

        # 2. the sources
        for f in a.factor_list:
            if f != "blazepose":
                generate(r, sources[f], a.frames, a.source_seed,
                         ["--scene", SOURCE_SCENE, *FACTORS[f][0], *gen_common], f"generate_{f}")
        if "blazepose" in a.factor_list:
            blazepose_copy(r, sources["baseline"], sources["blazepose"], "pose_blazepose", a.threads)

    # 3. pretrain, zero-shot, fine-tune, score
    per_seed: dict[str, dict[str, list[dict[str, Any]]]] = {}
    per_row: dict[str, dict[str, list[list[dict[str, Any]]]]] = {"zero-shot": {}, "fine-tuned": {}}
    for f in a.factor_list:
        per_seed[f] = {"zero-shot": [], "fine-tuned": []}
        per_row["zero-shot"][f], per_row["fine-tuned"][f] = [], []
        for s in a.seed_list:
            pre = r.train(f"pretrain_{f}_seed{s}",
                          ["--root", str(sources[f]), "--stage", "gaze", "--preset", "cpu",
                           "--max-train", str(a.max_train), "--max-val", str(a.max_val), "--epochs", str(a.epochs),
                           "--seed", str(s), *(["--max-steps", str(a.max_steps)] if a.max_steps else []), *io])
            per_seed[f]["zero-shot"].append(r.evaluate(f"eval_zero_{f}_seed{s}", str(target), f"cone:{pre}", per_sample=True))
            per_row["zero-shot"][f].append(read_rows(out / f"eval_zero_{f}_seed{s}.csv"))
            if a.finetune_epochs:
                ft = r.train(f"finetune_{f}_seed{s}",
                             ["--root", str(target), "--stage", "gaze", "--preset", "cpu", "--init-from", str(pre),
                              "--max-train", str(a.finetune_rows), "--max-val", str(a.max_val),
                              "--epochs", str(a.finetune_epochs), "--seed", str(s), *io])
                per_seed[f]["fine-tuned"].append(r.evaluate(f"eval_ft_{f}_seed{s}", str(target), f"cone:{ft}", per_sample=True))
                per_row["fine-tuned"][f].append(read_rows(out / f"eval_ft_{f}_seed{s}.csv"))
    refs = {"cone": r.evaluate("eval_cone_true", str(target), "cone"),
            "center": r.evaluate("eval_center", str(target), "center")}

    rows = []
    for regime in ("zero-shot", "fine-tuned"):
        for f in a.factor_list:
            runs = per_seed[f][regime]
            if runs:
                rows.append({**aggregate(runs), "factor": f, "switch": FACTORS[f][1], "regime": regime,
                             "runs": runs, "seed_ids": a.seed_list})
    for regime in ("zero-shot", "fine-tuned"):
        base = next((x for x in rows if x["regime"] == regime and x["factor"] == "baseline"), None)
        for x in rows:
            if x["regime"] == regime and base is not None and x is not base:
                x["delta_to_baseline"] = {k: x[k] - base[k] for k, _ in DIFF_KEYS if k in x and k in base}
    for regime in ("zero-shot", "fine-tuned"):
        if any(per_row[regime].values()):
            paired = paired_to_baseline(per_row[regime])
            for x in rows:
                if x["regime"] == regime and x["factor"] in paired:
                    x["paired"] = paired[x["factor"]]
    md = table(rows, a.seed_list)
    md += ("\n\nReferences on the same test rows: the true gaze's cone "
           + f"{cell(refs['cone']['dist_3d'], None, refs['cone'].get('dist_3d_ci'), '.3f')} m, "
           + f"AUC {cell(refs['cone']['auc'], None, refs['cone'].get('auc_ci'), '.3f')}; Center "
           + f"{cell(refs['center']['dist_3d'], None, refs['center'].get('dist_3d_ci'), '.3f')} m, "
           + f"AUC {cell(refs['center']['auc'], None, refs['center'].get('auc_ci'), '.3f')}.")
    print(md)
    budget = {k: getattr(a, k) for k in ("frames", "target_frames", "max_train", "epochs", "max_steps",
                                         "batch_size", "finetune_rows", "finetune_epochs", "max_val", "source_seed", "target_seed")}
    obj = {"args": {k: v for k, v in vars(a).items()}, "budget": budget, "seeds": a.seed_list,
           "one_seed": len(a.seed_list) == 1, "target": {"scene": TARGET_SCENE.name, "activity": TARGET_ACTIVITY,
                                                          "keypoints": "blazepose", "frames_per_scene": 5},
           "source_scene": SOURCE_SCENE, "rows": rows, "references": refs, "table": md, **r.info(),
           "table_only": a.table_only}
    write_json(out / "factor_study.json", obj)
    if a.json:
        write_json(Path(a.json), obj)
    (out / "factor_study.md").write_text(md + "\n")
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except subprocess.SubprocessError as e:
        raise SystemExit(f"factor_study.py: {e}") from None
