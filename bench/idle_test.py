"""The idle-only test (docs/behaviour.md): does a model trained on a behaviour's mix lean on the arms?

    python bench/idle_test.py --out runs/idle_test [--behaviours balanced,v3] [--seeds 0] [--threads 2]

For each behaviour (``balanced``, the default; ``v3``, format 3's), it generates the training
set (``generate.py --n FRAMES``, the defaults apart from ``--behaviour``) and two office
evaluation sets of the same spec, seed and layouts (``--scene office --seed EVAL_SEED``): the
spec's activity mix and everyone idle (``--activity idle=1``), and checks that the two sets
hold the same layouts, cameras, persons and targets frame by frame (only the activity and the
pose may differ). It then trains the ``cpu`` multi-stage recipe (the gaze stage, then the full
pipeline from it: ``gtd train --stage gaze``, ``gtd train --stage full --init-from``, as
``bench/results_table.py``'s "Ours, multi-stage" row) once per seed, and scores both sets with
``gtd evaluate`` (every split of the evaluation folders, pooled: all EVAL_FRAMES frames).

The table gives, per behaviour and metric (3D distance, angle, the gaze module's angle), the
mean on the mix and on idle with their 95 % intervals over the layouts, and the relative
change idle vs mix with a PAIRED 95 % interval: the same layout-bootstrap resamples (gtd's
``cluster_bootstrap_means``, same seed and groups) drawn for both sets, the change taken per
resample. Printed in Markdown and written to OUT/idle_test.md, with every figure, the layout
check and every command with its wall/CPU time, to OUT/idle_test.json.

Rerunning resumes: generation continues or skips, training resumes or skips a finished run,
a set scored after its checkpoint was written is read back. ``--gaze-epochs`` / ``--full-epochs``
shorten the recipe's two stages (the preset's 10 and 5 by default; on a 2-core machine shared
with other jobs the gaze stage trained 2.1 rows/s, 13 minutes per epoch of the 1650 training
rows); give a shortened run its own ``--out`` and share the generated sets with ``--data``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _runs import Runner, aggregate, parse_seeds, write_json
from _runs import read_rows as _read_rows

from gtd.evaluate import summarize
from gtd.metrics import CI_LEVEL, CI_RESAMPLES, CI_SEED, cluster_bootstrap_means

BEHAVIOURS = ("balanced", "v3")
SPLITS = ("train", "valid", "test")
KEYS = ("dist_3d", "angle_deg", "gaze_angle_deg")
LABELS = {"dist_3d": ("3D distance (m)", ".3f"), "angle_deg": ("angle (deg)", ".1f"),
          "gaze_angle_deg": ("gaze-module angle (deg)", ".1f")}
GOAL = 0.10  # issue 24: at most 10 % more 3D distance on idle frames
GENERATE = str(Path(__file__).resolve().parents[1] / "generate.py")
# What must agree between the mix and the idle set of a frame (the activity and the pose may differ).
FRAME_KEYS = ("split", "scene_id", "frame_id", "scene_family", "intrinsics")
LAYOUT_KEYS = ("room_width", "room_depth", "room_height", "camera_height", "camera_tilt_deg", "camera_distance",
               "camera_yaw_deg", "furniture", "objects", "items", "n_persons")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit status 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = _Parser(prog="idle_test.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="work folder (generated sets, runs, scores, the table)")
    ap.add_argument("--behaviours", default="balanced,v3",
                    help=f"behaviours to train and score, comma-separated (default balanced,v3; from "
                         f"{', '.join(BEHAVIOURS)})")
    ap.add_argument("--seeds", default="0", help="training seeds, comma-separated (default 0)")
    ap.add_argument("--frames", type=int, default=2000, help="frames of each training set (default 2000)")
    ap.add_argument("--eval-frames", type=int, default=500, help="frames of each office evaluation set (default 500)")
    ap.add_argument("--eval-seed", type=int, default=11, help="generator seed of the evaluation sets (default 11)")
    ap.add_argument("--workers", type=int, default=2, help="generator worker processes (default 2)")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch's default)")
    ap.add_argument("--gaze-epochs", type=int, default=0, help="epochs of the gaze stage (0 = the preset's, 10)")
    ap.add_argument("--full-epochs", type=int, default=0, help="epochs of the full stage (0 = the preset's, 5)")
    ap.add_argument("--data", default="", help="folder of the generated sets (default OUT/data; several --out can share it)")
    ap.add_argument("--runs", default="",
                    help="score the results table's models instead of training (bench/results_table.py --runs: "
                         "RUNS/full_ours_seedS/model.pt, trained on the default dataset with the preset's whole "
                         "schedule); only with --behaviours balanced")
    a = ap.parse_args(argv)
    a.seed_list = parse_seeds(ap, a.seeds)
    names = [x.strip() for x in a.behaviours.split(",") if x.strip()]
    bad = [x for x in names if x not in BEHAVIOURS]
    if bad or not names:
        ap.error(f"--behaviours: unknown behaviour {', '.join(bad) or '(none given)'}; "
                 f"choose from {', '.join(BEHAVIOURS)}")
    a.behaviour_list = list(dict.fromkeys(names))
    if a.runs:
        if a.behaviour_list != ["balanced"]:
            ap.error("--runs scores the default dataset's models: give --behaviours balanced with it")
        if a.gaze_epochs or a.full_epochs:
            ap.error("--runs scores models already trained: --gaze-epochs and --full-epochs do not apply")
        missing = [str(Path(a.runs) / f"full_ours_seed{s}" / "model.pt") for s in a.seed_list
                   if not (Path(a.runs) / f"full_ours_seed{s}" / "model.pt").is_file()]
        if missing:
            ap.error(f"--runs: no trained model {missing[0]} (train it with bench/results_table.py --rows ours "
                     f"--runs {a.runs})")
    # 2 layouts (25 frames each) at least: the training needs a valid split, the intervals two layouts.
    for flag, v, lo in (("--frames", a.frames, 100), ("--eval-frames", a.eval_frames, 50),
                        ("--eval-seed", a.eval_seed, 0), ("--workers", a.workers, 1), ("--threads", a.threads, 0),
                        ("--gaze-epochs", a.gaze_epochs, 0), ("--full-epochs", a.full_epochs, 0)):
        if v < lo:
            ap.error(f"{flag} must be >= {lo}, got {v}")
    return a


def data_sets(behaviour: str, frames: int, eval_frames: int, eval_seed: int, data: Path) -> dict[str, tuple]:
    """``{"train" | "mix" | "idle": (folder, generate.py options)}`` of one behaviour."""
    beh = [] if behaviour == "balanced" else ["--behaviour", behaviour]  # balanced: the default's own command
    office = ["--n", str(eval_frames), "--scene", "office", "--seed", str(eval_seed), *beh]
    return {"train": (data / f"train_{behaviour}_{frames}", ["--n", str(frames), "--seed", "0", *beh]),
            "mix": (data / f"office_{behaviour}_mix_{eval_frames}_seed{eval_seed}", office),
            "idle": (data / f"office_{behaviour}_idle_{eval_frames}_seed{eval_seed}", [*office, "--activity", "idle=1"])}


def _frames(root: Path) -> dict[tuple[str, int, int], dict[str, Any]]:
    out = {}
    for p in sorted((root / "extras").glob("*/scene*/*.json")):
        d = json.loads(p.read_text())
        out[(d["split"], int(d["scene_id"]), int(d["frame_id"]))] = d
    return out


def _person(p: dict[str, Any]) -> dict[str, Any]:
    f = p.get("factors", {})
    return {"person_id": p.get("person_id"), "body": f.get("body"), "position": f.get("position"),
            "target_object": p.get("target_object"), "target_xyz": p.get("target_xyz")}


def layout_check(mix: Path, idle: Path) -> dict[str, Any]:
    """Compare two evaluation sets frame by frame: the frames, layouts and cameras that agree,
    the frames whose persons (identity, body, place, target) agree too, and the frames whose
    activity differs (``changed_frames``: their ``[split, scene_id, frame_id]``)."""
    a, b = _frames(mix), _frames(idle)
    common = sorted(set(a) & set(b))
    same_layout = only_activity = 0
    same_persons, changed_frames = 0, []
    for k in common:
        fa, fb = a[k], b[k]
        if all(fa.get(x) == fb.get(x) for x in FRAME_KEYS) and all(
                fa["factors"].get(x) == fb["factors"].get(x) for x in LAYOUT_KEYS):
            same_layout += 1
        pa, pb = [_person(p) for p in fa["persons"]], [_person(p) for p in fb["persons"]]
        same = len(pa) == len(pb) and all(
            x["person_id"] == y["person_id"] and x["body"] == y["body"] and x["target_object"] == y["target_object"]
            and np.allclose(x["position"], y["position"], atol=1e-6)
            and np.allclose(x["target_xyz"], y["target_xyz"], atol=1e-6) for x, y in zip(pa, pb, strict=True))
        differs = [p.get("activity") for p in fa["persons"]] != [p.get("activity") for p in fb["persons"]]
        if differs:
            changed_frames.append(list(k))
        same_persons += same
        only_activity += same and differs
    idle_only = all(p.get("activity") == "idle" for d in b.values() for p in d["persons"])
    return {"frames_mix": len(a), "frames_idle": len(b), "frames_in_both": len(common),
            "same_layout": same_layout, "same_persons_and_targets": same_persons,
            "activity_differs": len(changed_frames), "same_persons_activity_differs": only_activity,
            "idle_set_all_idle": idle_only,
            "mix_activities": dict(sorted(_count(p.get("activity") for d in a.values() for p in d["persons"]).items())),
            "changed_frames": changed_frames}


def _count(xs) -> dict[str, int]:
    out: dict[str, int] = {}
    for x in xs:
        out[str(x)] = out.get(str(x), 0) + 1
    return out


def read_rows(paths: dict[str, Path]) -> list[dict[str, Any]]:
    """The per-sample rows of ``gtd evaluate --per-sample`` of each split (:func:`_runs.read_rows`),
    pooled; ``scene_id`` becomes ``split/scene`` (layouts are numbered per split) and ``key`` names
    the person."""
    rows = []
    for split, path in paths.items():
        for r in _read_rows(path):
            row = {k: r[k] for k in ("dist_3d", "angle_deg", "auc", "dist_2d", "gaze_angle_deg") if k in r}
            row["scene_id"] = f"{split}/{r['scene_id']}"
            row["key"] = (split, r["scene_id"], r["frame_id"], r["person_index"])
            rows.append(row)
    return rows


def paired_change(mix: list[dict[str, Any]], idle: list[dict[str, Any]], key: str,
                  n_boot: int = CI_RESAMPLES, seed: int = CI_SEED, level: float = CI_LEVEL) -> dict[str, Any]:
    """``mean(idle) / mean(mix) - 1`` of ``key`` and its paired percentile interval: both sets'
    means over the SAME cluster-bootstrap resamples of the layouts (:func:`cluster_bootstrap_means`
    with one seed and the same groups), the change taken resample by resample. The two row
    lists must name the same persons (``key``); the interval is None otherwise or with one layout."""
    m = {r["key"]: r for r in mix}
    i = {r["key"]: r for r in idle}
    change = float(np.mean([r[key] for r in idle]) / np.mean([r[key] for r in mix]) - 1.0)
    if set(m) != set(i) or len(m) != len(mix) or len(i) != len(idle):
        return {"change": change, "ci": None, "paired": False}
    order = sorted(m)
    groups = np.array([m[k]["scene_id"] for k in order])
    a = cluster_bootstrap_means(np.array([m[k][key] for k in order]), groups, n_boot, seed)
    b = cluster_bootstrap_means(np.array([i[k][key] for k in order]), groups, n_boot, seed)
    if a is None or b is None:
        return {"change": change, "ci": None, "paired": True}
    lo, hi = np.quantile(b / a - 1.0, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return {"change": change, "ci": [float(lo), float(hi)], "paired": True}


def score(mix: list[dict[str, Any]], idle: list[dict[str, Any]]) -> dict[str, Any]:
    """The mix's and the idle set's summaries (``gtd evaluate``'s, with intervals) of these rows,
    and the paired change of every metric of :data:`KEYS`."""
    def summary(rows):
        return summarize([{k: v for k, v in x.items() if k != "key"} for x in rows], intervals=True)

    keys = [k for k in KEYS if all(k in x for x in [*mix, *idle])]
    return {"mix": summary(mix), "idle": summary(idle), "change": {k: paired_change(mix, idle, k) for k in keys}}


def over_seeds(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """:func:`score` results of several seeds: the summaries aggregated (:func:`aggregate`), each
    change averaged, its paired interval averaged bound by bound (None when a seed has none)."""
    return {"mix": aggregate([x["mix"] for x in runs], KEYS), "idle": aggregate([x["idle"] for x in runs], KEYS),
            "change": {k: {"change": float(np.mean([x["change"][k]["change"] for x in runs])),
                           "ci": (None if any(x["change"][k]["ci"] is None for x in runs) else
                                  [float(np.mean([x["change"][k]["ci"][j] for x in runs])) for j in (0, 1)])}
                       for k in KEYS if all(k in x["change"] for x in runs)}}


def _pct(x: float) -> str:
    return f"{100 * x:+.1f} %"


def table(results: list[dict[str, Any]]) -> str:
    """Markdown: one line per behaviour and metric, then the 3D distance on the frames whose mix
    person is not idle. ``results``: per behaviour ``behaviour``, ``seeds`` (ids) and ``all`` /
    ``changed`` (:func:`over_seeds`, on every frame / on those frames)."""
    head = ("| Trained and scored with | Seeds | Frames | Rows / layouts | Metric | default mix | everyone idle "
            "| idle vs mix [paired 95 %] |")
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in results:
        name = {"balanced": "the balanced default", "v3": "format 3's behaviour (`v3`)",
                "table": "the default dataset, the preset's schedule (results table)"}.get(r["behaviour"],
                                                                                          r["behaviour"])
        seeds = ",".join(str(s) for s in r["seeds"])
        for part, frames, keys in (("all", "all", KEYS), ("changed", "not idle in the mix", ("dist_3d",))):
            p = r.get(part)
            if not p:
                continue
            n = f"{p['mix'].get('n_rows')} / {p['mix'].get('n_layouts')}"
            for k in keys:
                if k not in p["mix"]:
                    continue
                c = p["change"][k]
                text = _pct(c["change"]) + (f" [{_pct(c['ci'][0])}, {_pct(c['ci'][1])}]" if c.get("ci") else "")
                if k == "dist_3d" and part == "all":
                    text = f"**{text}**"
                lines.append(f"| {name} | {seeds} | {frames} | {n} | {LABELS[k][0]} | {p['mix'][f'{k}_cell']} | "
                             f"{p['idle'][f'{k}_cell']} | {text} |")
    goal = [f"{r['behaviour']}: {_pct(r['all']['change']['dist_3d']['change'])} "
            f"({'met' if r['all']['change']['dist_3d']['change'] <= GOAL else 'NOT met'})" for r in results]
    return ("\n".join(lines) + "\n\nEach cell: the mean (± the sd across seeds with several seeds) and in brackets "
            "its 95 % interval of a cluster bootstrap over the layouts (1000 resamples, seed 0; averaged over "
            "the seeds bound by bound). The change: mean(idle) / mean(mix) - 1 (averaged over the seeds), in "
            "brackets its paired interval (both sets' means over the same layout resamples). Frames: all, or "
            "only those whose person is not idle in the mix (where the idle set changes the activity). Goal: at most "
            f"{_pct(GOAL)} in 3D distance on all frames; {'; '.join(goal)}.")


def _train(r: Runner, beh: str, s: int, common: list[str], a: argparse.Namespace) -> Path:
    """The ``cpu`` multi-stage recipe on the behaviour's training set: the full stage's checkpoint."""
    gaze = r.train(f"gaze_{beh}_seed{s}", [*common, "--stage", "gaze", "--seed", str(s),
                                           *(["--epochs", str(a.gaze_epochs)] if a.gaze_epochs else [])])
    return r.train(f"full_{beh}_seed{s}", [*common, "--stage", "full", "--seed", str(s), "--init-from",
                                           str(gaze), *(["--epochs", str(a.full_epochs)] if a.full_epochs else [])])


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    out = Path(a.out)
    r = Runner(out)
    data = Path(a.data) if a.data else out / "data"
    results, checks = [], {}
    for beh in a.behaviour_list:
        sets = data_sets(beh, a.frames, a.eval_frames, a.eval_seed, data)
        for name, (folder, opts) in sets.items():
            if name == "train" and a.runs:
                continue  # the results table's models were trained on the default dataset
            r.run([sys.executable, GENERATE, *opts, "--out", str(folder), "--workers", str(a.workers), "-q"],
                  f"generate_{beh}_{name}")
        check = layout_check(sets["mix"][0], sets["idle"][0])
        checks[beh] = check
        if not (check["frames_mix"] == check["frames_idle"] == check["frames_in_both"] == check["same_layout"]):
            sys.exit(f"idle_test.py: the {beh} evaluation sets do not hold the same layouts: {check}")
        print(f"{beh}: the mix and idle sets: "
              f"{json.dumps({k: v for k, v in check.items() if k != 'changed_frames'})}", flush=True)
        train = str(sets["train"][0])
        common = ["--root", train, "--preset", "cpu", "--threads", str(a.threads), "--num-workers", "1",
                  "--variant", "posedepth"]
        per_seed = []
        for s in a.seed_list:
            if a.runs:
                ckpt = Path(a.runs) / f"full_ours_seed{s}" / "model.pt"
            else:
                ckpt = _train(r, beh, s, common, a)
            rows = {}
            for which in ("mix", "idle"):
                csvs = {}
                for split in SPLITS:
                    ann = sets[which][0] / f"{split}_annotation.txt"
                    if not ann.exists() or len(ann.read_text().splitlines()) < 2:
                        continue  # an empty split (its header only)
                    name = f"eval_{'table' if a.runs else beh}_seed{s}_{which}_{split}"
                    csvs[split] = out / f"{name}.csv"
                    r.evaluate(name, str(sets[which][0]), str(ckpt), split,
                               ["--threads", str(a.threads), "--per-sample", str(csvs[split]), "--overwrite"])
                rows[which] = read_rows(csvs)
            changed = {tuple(k) for k in check["changed_frames"]}
            sub = [[x for x in rows[w] if x["key"][:3] in changed] for w in ("mix", "idle")]
            per_seed.append({"seed": s, "all": score(rows["mix"], rows["idle"]),
                             "changed": score(*sub) if sub[0] and sub[1] else None})
        results.append({"behaviour": "table" if a.runs else beh, "seeds": a.seed_list, "all": over_seeds([x["all"] for x in per_seed]),
                        "changed": (None if any(x["changed"] is None for x in per_seed) else
                                    over_seeds([x["changed"] for x in per_seed])),
                        "per_seed": per_seed})
    md = table(results)
    print(md)
    (out / "idle_test.md").write_text(md + "\n")
    write_json(out / "idle_test.json", {"args": {k: v for k, v in vars(a).items()}, "layout_check": checks,
                                        "results": results, **r.info()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
