"""``gtd evaluate``'s run: its configuration (:class:`EvaluateConfig`) and :func:`run_evaluate`
(score a ``--predictor`` with GFIE's protocol, write the summary, the rows and the report)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import torch

from gfie.atomic import atomic_write, write_csv
from gfie.command import refuse_existing
from gtd.device import torch_device
from gtd.evaluate import summarize
from gtd.outputs import check_output_file
from gtd.predictors import load_predictor


@dataclass(frozen=True)
class EvaluateConfig:
    """Settings of an evaluation (the flags of ``gtd evaluate``)."""

    root: str
    predictor: str  # a --predictor SPEC (gtd.predictors)
    split: str = "test"
    out: str = ""  # the summary JSON ("" = print only)
    per_sample: str = ""  # one CSV row per sample
    report: str = ""  # a report folder (gtd.report)
    max_samples: int = 0  # the first N rows only (0 = all)
    batch_size: int = 32
    num_workers: int = 0
    seed: int = 0  # of the random predictor (and the key-point MLPs' fit)
    threads: int = 0  # torch CPU threads (0 = torch's default)
    device: str = "auto"
    overwrite: bool = False  # replace --out, --per-sample and --report when they exist
    command_line: str = "unknown"  # stamped on the report


def run_evaluate(cfg: EvaluateConfig, progress: bool = True) -> dict[str, Any]:
    """Evaluate ``cfg.predictor`` on ``cfg.split`` of ``cfg.root``; write what ``cfg`` asks for and
    return the summary. Every output is checked before the evaluation (ValueError, one line)."""
    if cfg.max_samples < 0 or cfg.batch_size < 1 or cfg.num_workers < 0 or cfg.threads < 0:
        raise ValueError("--max-samples, --num-workers and --threads must be >= 0, --batch-size >= 1")
    for flag, path in (("--out", cfg.out), ("--per-sample", cfg.per_sample)):
        if path:
            check_output_file(path, flag)  # before the evaluation, not after it
            refuse_existing(path, flag, cfg.overwrite)
    device = torch_device(cfg.device)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    report = None
    if cfg.report:
        from gtd.report import ReportBuilder

        report = ReportBuilder(cfg.report, command=cfg.command_line)  # checks the folder now
        refuse_existing(cfg.report, "--report", cfg.overwrite)
    hook = report.on_sample if report is not None else None
    pred = load_predictor(cfg.predictor, need="scores")
    ds, train_ds = pred.datasets(cfg.root, cfg.split, preflight=True, progress=progress)
    rows = pred.evaluate(ds, train_ds, seed=cfg.seed, max_samples=cfg.max_samples, batch_size=cfg.batch_size,
                         num_workers=cfg.num_workers, device=device, progress=progress, on_sample=hook)
    summary = {**summarize(rows, intervals=True), **pred.info(), "split": cfg.split, "root": str(cfg.root)}
    if cfg.out:
        atomic_write(cfg.out, json.dumps(summary, indent=2) + "\n")
    if cfg.per_sample:
        write_csv(cfg.per_sample, rows)
    if report is not None:
        report.write(rows, summary, ds, progress=progress)
    return summary
