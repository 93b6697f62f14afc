"""What the training benches share: running ``python -m gtd`` commands with a log, the CPU
recipe's two stages, and reading the metrics back. Every command is printed and recorded, so
a table can be reproduced by hand from its JSON."""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import resource
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

GTD = [sys.executable, "-m", "gtd", "-q"]


def parse_seeds(ap: argparse.ArgumentParser, text: str, flag: str = "--seeds") -> list[int]:
    """``--seeds`` (or ``flag``): comma-separated integers >= 0, duplicates dropped in order;
    anything else is ``ap.error`` (one line naming ``flag``, exit 2)."""
    try:
        seeds = list(dict.fromkeys(int(x) for x in text.split(",") if x.strip()))
    except ValueError:
        ap.error(f"{flag}: {text!r} is not a comma-separated list of integers")
    if not seeds or min(seeds) < 0:
        ap.error(f"{flag}: give at least one seed, each >= 0")
    return seeds


class Runner:
    """Runs commands, appending their output to ``log``; keeps each command and its wall and CPU time."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.log = self.folder / "log.txt"
        self.commands: list[dict[str, Any]] = []

    def run(self, cmd: list[str], name: str) -> float:
        """Run ``cmd`` (exits the bench on failure); returns its wall seconds."""
        print("$", shlex.join(cmd), flush=True)
        cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        with open(self.log, "a") as f:
            f.write(f"$ {shlex.join(cmd)}\n")
            f.flush()
            r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=False)
        wall = time.perf_counter() - t0
        cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if r.returncode != 0:
            sys.exit(f"{Path(sys.argv[0]).name}: command failed (exit {r.returncode}), see {self.log}: "
                     f"{shlex.join(cmd)}")
        cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
        self.commands.append({"name": name, "command": shlex.join(cmd), "wall_s": round(wall, 1),
                              "cpu_s": round(cpu, 1)})
        return wall

    def train(self, name: str, args: list[str]) -> Path:
        """``gtd train --out FOLDER/name ARGS``; rerunning resumes (or skips a finished run)."""
        out = self.folder / name
        self.run([*GTD, "train", "--out", str(out), *args], name)
        return out / "model.pt"

    def evaluate(self, name: str, root: str, predictor: str, split: str = "test",
                 extra: list[str] | None = None, per_sample: bool = False) -> dict[str, Any]:
        """``gtd evaluate``; returns the summary JSON, cached in FOLDER/name.json (scored again, replacing
        it, when the predictor's checkpoint is newer than it). ``per_sample``: also keep every row's
        metrics in FOLDER/name.csv (``--per-sample``; a cached summary without it is scored again);
        read them with :func:`read_rows`."""
        path = self.folder / f"{name}.json"
        rows = self.folder / f"{name}.csv"
        ckpt = Path(predictor.split(":", 1)[-1])
        if (path.exists() and (not per_sample or rows.exists())
                and (not ckpt.exists() or ckpt.stat().st_mtime <= path.stat().st_mtime)):
            cached = json.loads(path.read_text())
            if "n_layouts" in cached:  # (a summary of an older release, without intervals, is scored again)
                self.commands.append({"name": name, "cached": str(path)})
                return cached  # scored after the checkpoint was last written
        self.run([*GTD, "evaluate", "--root", root, "--split", split, "--predictor", predictor,
                  "--out", str(path), *(["--per-sample", str(rows)] if per_sample else []),
                  *(["--overwrite"] if path.exists() or rows.exists() else []), *(extra or [])], name)
        return json.loads(path.read_text())

    def info(self) -> dict[str, Any]:
        return {"hardware": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
                "python": platform.python_version(), "commands": self.commands}


POSE_DONE = ".pose_done"  # marks a folder whose detected key points BlazePose wrote (every split)


def blazepose_keypoints(r: Runner, root: Path, name: str, threads: int = 0) -> None:
    """``gtd pose --estimator blazepose --overwrite`` over every split of ``root``, once (a folder
    marked done is kept; an unfinished one resumes)."""
    if (root / POSE_DONE).exists():
        r.commands.append({"name": name, "cached": str(root)})
        return
    r.run([*GTD, "pose", "--root", str(root), "--estimator", "blazepose", "--overwrite",
           *(["--threads", str(threads)] if threads else [])], name)
    (root / POSE_DONE).write_text("")


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:  # another file system
        shutil.copy2(src, dst)


def blazepose_copy(r: Runner, src: Path, dst: Path, name: str, threads: int = 0) -> None:
    """``dst``: a copy of the dataset ``src`` whose detected key points are BlazePose's. Every file
    is hard-linked (copied across file systems), whole or not at all; then
    :func:`blazepose_keypoints` rewrites each extras file atomically, so ``src`` is untouched."""
    if not dst.exists():
        tmp = dst.with_name(f".{dst.name}.partial")
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(src, tmp, copy_function=_link_or_copy)
        os.replace(tmp, dst)
    blazepose_keypoints(r, dst, name, threads)


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The per-row metrics of ``gtd evaluate --per-sample`` (a CSV): one dict per row, numbers as
    floats (``index`` and ``scene_id`` as ints), empty cells left out."""
    out = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row: dict[str, Any] = {}
            for k, v in r.items():
                if v in ("", None):
                    continue
                try:
                    row[k] = int(v) if k in ("index", "scene_id", "frame_id", "person_index") else float(v)
                except ValueError:
                    row[k] = v
            out.append(row)
    return out


def write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=2) + "\n")
    os.replace(tmp, path)


METRIC_KEYS = ("dist_3d", "angle_deg", "auc", "dist_2d", "gaze_angle_deg")
METRIC_FMT = {"dist_3d": ".3f", "angle_deg": ".1f", "auc": ".3f", "dist_2d": ".3f", "gaze_angle_deg": ".1f"}
HEADERS = ("3D dist. (m)", "Angle (deg)", "AUC", "2D dist.", "gaze-module angle (deg)")
LEGEND = ("Each cell: the mean, ± the standard deviation across seeds (sample sd, learned rows with "
          "several seeds), and in brackets the 95 % interval of a cluster bootstrap over the test "
          "layouts (1000 resamples, seed 0, percentile; averaged over the seeds, bound by bound). "
          "Rows / layouts: test rows scored and the scene layouts they come from.")


def aggregate(runs: list[dict[str, Any]], keys: tuple[str, ...] = METRIC_KEYS) -> dict[str, Any]:
    """Figures of one row over its seeds: each ``gtd evaluate`` summary in ``runs`` (one per seed).

    Per metric ``k``: ``k`` the mean over seeds, ``k_sd`` their sample standard deviation (0 for
    one seed), ``k_min``/``k_max``, ``k_ci`` the per-seed bootstrap intervals averaged bound by
    bound (None when a seed has none), ``k_cis`` each seed's interval, and ``k_cell`` the
    table's text; ``seeds``, ``n`` (= ``n_rows``) and ``n_layouts`` (of the first run).
    """
    if not runs:
        raise ValueError("aggregate needs at least one run")
    first = runs[0]
    out: dict[str, Any] = {"seeds": len(runs), "n": first.get("n_rows", first.get("n")),
                           "n_rows": first.get("n_rows", first.get("n")), "n_layouts": first.get("n_layouts")}
    for k in keys:
        vals = [float(x[k]) for x in runs if k in x]
        if not vals:
            continue
        cis = [x.get(f"{k}_ci") for x in runs if k in x]
        out[k] = float(np.mean(vals))
        out[f"{k}_sd"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
        out[f"{k}_min"], out[f"{k}_max"] = min(vals), max(vals)
        out[f"{k}_cis"] = cis
        out[f"{k}_ci"] = (None if any(c is None for c in cis)
                          else [float(np.mean([c[0] for c in cis])), float(np.mean([c[1] for c in cis]))])
        out[f"{k}_cell"] = cell(out[k], out[f"{k}_sd"] if len(vals) > 1 else None, out[f"{k}_ci"],
                                METRIC_FMT.get(k, ".3f"))
    return out


def cell(mean: float, sd: float | None, ci: list[float] | None, fmt: str) -> str:
    """``mean ± sd [lo, hi]``; the sd and the interval are left out when None."""
    text = format(mean, fmt)
    if sd is not None:
        text += f" ± {format(sd, fmt)}"
    if ci is not None:
        text += f" [{format(ci[0], fmt)}, {format(ci[1], fmt)}]"
    return text


def metric_cell(r: dict[str, Any], key: str) -> str:
    """The table text of ``key`` in ``r``: an :func:`aggregate` row, or one evaluate summary."""
    if f"{key}_cell" in r:
        return r[f"{key}_cell"]
    if key not in r:
        return "-"
    return cell(float(r[key]), None, r.get(f"{key}_ci"), METRIC_FMT.get(key, ".3f"))


def rows_layouts(r: dict[str, Any]) -> str:
    n = r.get("n_rows", r.get("n", ""))
    return f"{n} / {r['n_layouts']}" if r.get("n_layouts") is not None else str(n)


def markdown_table(rows: list[dict[str, Any]], first: list[tuple[str, str]]) -> str:
    """A Markdown table of GFIE metrics with their intervals (:data:`LEGEND`); ``first``: (key,
    header) columns shown before them. Rows are evaluate summaries or :func:`aggregate` rows."""
    head = [h for _, h in first] + ["Rows / layouts", *HEADERS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r.get(k, "")) for k, _ in first] + [rows_layouts(r)]
        cells += [metric_cell(r, k) for k in METRIC_KEYS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paired_cells(paired: dict[str, dict[str, Any]]) -> list[str]:
    """One Markdown cell per metric of :data:`METRIC_KEYS` for a :func:`paired_to` entry: the
    difference, its interval and * where it excludes 0; "-" for a metric it lacks."""
    cells = []
    for k in METRIC_KEYS:
        d = paired.get(k)
        if d is None:
            cells.append("-")
            continue
        f = "+" + METRIC_FMT[k]
        c = format(d["diff"], f)
        if d["ci"] is not None:
            c += f" [{format(d['ci'][0], f)}, {format(d['ci'][1], f)}]" + ("*" if d["excludes_0"] else "")
        cells.append(c)
    return cells


def paired_to(runs: dict[str, list[list[dict[str, Any]]]], ref: str, keys: tuple[str, ...] = METRIC_KEYS,
              n_boot: int = 1000, seed: int = 0, tile_single: bool = False,
              ref_name: str = "") -> dict[str, dict[str, dict[str, Any]]]:
    """Each entry's paired difference to ``runs[ref]`` on the same test rows, per metric.

    ``runs``: name -> one list of per-row metric dicts per seed (``gtd evaluate --per-sample`` rows:
    ``index``, ``scene_id`` and the metrics), the seeds in the same order for every name (seed ``s``
    of an entry is paired with seed ``s`` of ``ref``). With ``tile_single`` a deterministic entry
    (one run) is paired with every seed of the other side; otherwise the seed counts must agree.
    Rows are matched by ``index``; every run must hold the same rows of the same layouts (ValueError
    otherwise; ``ref_name`` names the reference there, "the REF's" by default). Returns name -> metric -> :func:`gtd.metrics.paired_cluster_bootstrap` of the
    entry minus ``ref`` (``ref`` itself, and the metrics that some row lacks, left out)."""
    from gtd.metrics import paired_cluster_bootstrap

    if ref not in runs or not runs[ref]:
        raise ValueError(f"pairing needs the runs of {ref!r}")

    def ordered(rows: list[dict[str, Any]], what: str) -> list[dict[str, Any]]:
        by = {int(r["index"]): r for r in rows}
        if len(by) != len(rows):
            raise ValueError(f"{what}: a test row is scored twice")
        return [by[i] for i in sorted(by)]

    whose = ref_name or f"the {ref}'s"
    first = ordered(runs[ref][0], f"{ref} (seed #1)")
    index = [int(r["index"]) for r in first]
    groups = [r["scene_id"] for r in first]
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for name, seeds in runs.items():
        if name == ref:
            continue
        base = runs[ref]
        if tile_single and len(seeds) == 1 and len(base) > 1:
            seeds = seeds * len(base)
        elif tile_single and len(base) == 1 and len(seeds) > 1:
            base = base * len(seeds)
        if len(seeds) != len(base):
            raise ValueError(f"{name}: {len(seeds)} seeds, {ref} {len(base)}")
        pairs = []
        for k, (mine, theirs) in enumerate(zip(seeds, base, strict=True)):
            mine, theirs = ordered(mine, f"{name} (seed #{k + 1})"), ordered(theirs, f"{ref} (seed #{k + 1})")
            for rows in (mine, theirs):
                if [int(r["index"]) for r in rows] != index or [r["scene_id"] for r in rows] != groups:
                    raise ValueError(f"{name} (seed #{k + 1}): not {whose} test rows; pairing needs the same rows")
            pairs.append((mine, theirs))
        out[name] = {}
        for key in keys:
            if not all(key in r for mine, theirs in pairs for r in (*mine, *theirs)):
                continue
            a = np.array([[float(r[key]) for r in mine] for mine, _ in pairs])
            b = np.array([[float(r[key]) for r in theirs] for _, theirs in pairs])
            out[name][key] = paired_cluster_bootstrap(a, b, np.array(groups), n_boot=n_boot, seed=seed)
    return out
