"""Training: multi-stage (gaze module, then the full pipeline from it) or end-to-end.

- ``stage="gaze"``: the gaze module alone, loss ``1 - cos(g, g_gt)`` (paper Sec. 3.4).
- ``stage="full"``: the whole pipeline, loss ``w_heat * MSE(H, H_gt) + w_gaze * (1 - cos)``
  (10000 and 10, as the paper and GFIE). With ``init_from`` a gaze-stage checkpoint it is
  the multi-stage regime; with a full checkpoint it fine-tunes (e.g. synthgaze -> GFIE);
  without it, it is the end-to-end regime.

Presets (``PRESETS``): ``paper`` is the paper's configuration (ResNet-50s at 224 px,
ImageNet weights, Adam lr = weight decay = 1e-4, batch 128 / 30 epochs for the gaze
module, batch 32 / 50 epochs for the pipeline; meant for a GPU); ``cpu`` keeps the same
architectures with ResNet-18s at 64 px, random initialisation and lr 5e-4 (minutes on
2 CPU cores). Every field can be
overridden. The run folder holds ``last.pt`` (resumable after an interruption: rerun the
same command), ``model.pt`` (best validation score), ``metrics.csv`` and ``curves.png``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from gtd.checkpoint import CheckpointError, read_checkpoint, save_checkpoint
from gtd.data import DataConfig, GFIEDataset, make_loader
from gtd.evaluate import evaluate_model, summarize
from gtd.models import create_model
from synthgaze.gfie import atomic_open, write_csv

log = logging.getLogger(__name__)

STAGES = ("gaze", "full")
VARIANTS = {  # --variant -> registry stem (the pose+depth module of the paper, its 17-joint
    "posedepth": "posedepth_r50",  # ablation, and GFIE's face-crop baseline)
    "posedepth_full": "posedepth_r50_full",
    "headcrop": "headcrop_r50",
}


@dataclass(frozen=True)
class Preset:
    suffix: str
    epochs: dict[str, int]
    batch_size: dict[str, int]
    pretrained: str
    lr: float


PRESETS = {
    "paper": Preset("", {"gaze": 30, "full": 50}, {"gaze": 128, "full": 32}, "imagenet", 1e-4),
    # The CPU preset trains from random initialisation for a few hundred steps: a larger
    # learning rate than the paper's 1e-4 converges in that budget.
    "cpu": Preset("_cpu", {"gaze": 10, "full": 10}, {"gaze": 32, "full": 16}, "none", 5e-4),
}


class TrainError(ValueError):
    """A training configuration that cannot run (the message says how to fix it)."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything a run depends on (stored in every checkpoint). Zero/empty = preset default."""

    root: str
    out: str
    stage: str = "full"
    variant: str = "posedepth"
    preset: str = "cpu"
    model: str = ""  # registry name; default from stage, variant and preset
    epochs: int = 0
    batch_size: int = 0
    lr: float = 0.0  # 0 = the preset's (paper: 1e-4)
    weight_decay: float = 1e-4
    w_heat: float = 10000.0
    w_gaze: float = 10.0
    seed: int = 0
    num_workers: int = 0
    init_from: str = ""
    pretrained: str = ""  # "imagenet" | "none" | path to a .pth state_dict
    blur_head: bool = True
    augment: bool = True
    keypoints: str = "detected"  # "detected" | "exact"
    max_train: int = 0  # cap on training rows (0 = all)
    max_val: int = 0  # cap on validation rows (0 = all)
    threads: int = 0  # torch CPU threads (0 = torch's default)
    device: str = "auto"

    def resolved(self) -> TrainConfig:
        """The config with every preset default filled in; validated."""
        if self.stage not in STAGES:
            raise TrainError(f"--stage must be one of {STAGES}, got {self.stage!r}")
        if self.preset not in PRESETS:
            raise TrainError(f"--preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if self.variant not in VARIANTS:
            raise TrainError(f"--variant must be one of {sorted(VARIANTS)}, got {self.variant!r}")
        if self.keypoints not in ("detected", "exact"):
            raise TrainError(f"--keypoints must be 'detected' or 'exact', got {self.keypoints!r}")
        p = PRESETS[self.preset]
        kind = "gaze" if self.stage == "gaze" else "gtd"
        model = self.model or f"{kind}_{VARIANTS[self.variant]}{p.suffix}"
        cfg = dataclasses.replace(
            self, model=model, epochs=self.epochs or p.epochs[self.stage],
            batch_size=self.batch_size or p.batch_size[self.stage],
            pretrained=self.pretrained or p.pretrained, lr=self.lr or p.lr)
        for name in ("epochs", "batch_size"):
            if getattr(cfg, name) < 1:
                raise TrainError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(cfg, name)}")
        if not (cfg.lr > 0 and cfg.weight_decay >= 0 and cfg.w_heat >= 0 and cfg.w_gaze >= 0):
            raise TrainError("--lr must be > 0 and --weight-decay, --w-heat, --w-gaze >= 0")
        if cfg.num_workers < 0 or cfg.max_train < 0 or cfg.max_val < 0 or cfg.threads < 0:
            raise TrainError("--num-workers, --max-train, --max-val and --threads must be >= 0")
        return cfg


def data_config_for(model: nn.Module, cfg: TrainConfig) -> DataConfig:
    """The data pipeline a model declares (:class:`gtd.models.InputSpec`) plus the run's choices."""
    spec = model.input_spec
    needs = set(spec.inputs)
    return DataConfig(
        image_size=spec.image_size or 224,
        heatmap_size=spec.heatmap_size or 64,
        head_crop_size=spec.head_crop_size if "head_crop" in needs else None,
        joints=spec.joints or "upper",
        keypoints=cfg.keypoints if "keypoints" in needs else None,
        blur_head=cfg.blur_head,
        aug_head_jitter=cfg.augment, aug_crop=cfg.augment, aug_flip=cfg.augment, aug_color=cfg.augment,
    )


def gaze_loss(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Mean ``1 - cos(pred, gt)``; pred, gt (B, 3)."""
    return (1.0 - F.cosine_similarity(pred, gt, dim=1)).mean()


def losses(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], cfg: TrainConfig
           ) -> dict[str, torch.Tensor]:
    """{"loss", "gaze", "heat"} of one batch (heat only for the full pipeline)."""
    lg = gaze_loss(out["gaze"], batch["gaze_vec"])
    if cfg.stage == "gaze":
        return {"loss": lg, "gaze": lg}
    lh = F.mse_loss(out["heatmap"], batch["heatmap"])
    return {"loss": cfg.w_heat * lh + cfg.w_gaze * lg, "gaze": lg, "heat": lh}


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        return torch.device(name)
    except RuntimeError as e:
        raise TrainError(f"--device {name!r} is not a torch device: {e}") from e


def _subset(ds: GFIEDataset, cap: int, seed: int) -> torch.utils.data.Dataset:
    if cap <= 0 or cap >= len(ds):
        return ds
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(11,)))
    return torch.utils.data.Subset(ds, sorted(rng.choice(len(ds), size=cap, replace=False).tolist()))


def _init_from(model: nn.Module, path: str, stage: str) -> None:
    ck = read_checkpoint(path)
    target = model
    if ck["kind"] == "gaze" and stage == "full":
        target = model.gaze  # multi-stage: the pipeline's gaze module from the gaze stage
    elif ck["kind"] != stage:
        raise TrainError(f"--init-from {path} is a {ck['kind']!r} checkpoint; a {stage!r} run can start "
                         f"from a gaze checkpoint or a {stage!r} one")
    try:
        target.load_state_dict(ck["state_dict"])
    except RuntimeError as e:
        raise TrainError(f"--init-from {path} ({ck.get('model_name')}) does not fit this model: "
                         f"{str(e).splitlines()[0]}") from e
    log.info("initialised %s from %s (%s)", "gaze module" if target is not model else "model", path,
             ck.get("model_name"))


def _score(summary: dict[str, float], stage: str) -> float:
    """Validation score, lower is better: 3D distance for the pipeline, gaze angle for the module."""
    return summary["dist_3d"] if stage == "full" else summary["gaze_angle_deg"]


def train(cfg: TrainConfig, overwrite: bool = False, progress: bool = True) -> dict[str, Any]:
    """Run (or resume) a training run; returns the final validation summary and paths."""
    cfg = cfg.resolved()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = _device(cfg.device)
    out = Path(cfg.out)
    if out.exists() and not out.is_dir():
        raise TrainError(f"--out {out} exists and is not a folder")
    last = out / "last.pt"
    resume = None
    if last.exists() and not overwrite:
        resume = read_checkpoint(last)
        old = dict(resume["train_config"])
        mine = dataclasses.asdict(cfg)
        diff = [k for k in mine if k not in ("epochs", "num_workers", "threads", "device")
                and old.get(k) != mine[k]]
        if diff:
            raise TrainError(f"{out} holds a run with other settings ({', '.join(diff)}); "
                             "use another --out or --overwrite")
    elif out.exists() and any(out.iterdir()) and not overwrite and not last.exists():
        raise TrainError(f"--out {out} is not empty and holds no run; use another folder or --overwrite")

    torch.manual_seed(cfg.seed)
    model = create_model(cfg.model, pretrained=cfg.pretrained)
    data_cfg = data_config_for(model, cfg)
    train_ds = GFIEDataset(cfg.root, "train", data_cfg, train=True, seed=cfg.seed)
    val_ds = GFIEDataset(cfg.root, "valid", data_cfg, train=False, seed=cfg.seed)
    if cfg.init_from and resume is None:
        _init_from(model, cfg.init_from, cfg.stage)
    model.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    history: list[dict[str, Any]] = []
    start, best = 0, math.inf
    if resume is not None:
        model.load_state_dict(resume["state_dict"])
        opt.load_state_dict(resume["optimizer"])
        start, best, history = int(resume["epoch"]), float(resume["best"]), list(resume["history"])
        log.info("resuming %s after epoch %d", out, start)
    out.mkdir(parents=True, exist_ok=True)
    kind = "gaze" if cfg.stage == "gaze" else "full"
    payload = {"kind": kind, "model_name": cfg.model, "model_config": dataclasses.asdict(model.config),
               "data_config": dataclasses.asdict(data_cfg), "train_config": dataclasses.asdict(cfg),
               "torch_version": str(torch.__version__)}
    log.info("training %s on %d rows (%s), validating on %d; %d epochs, batch %d, %s", cfg.model,
             len(train_ds), cfg.root, len(val_ds), cfg.epochs, cfg.batch_size, device)
    train_set = _subset(train_ds, cfg.max_train, cfg.seed)

    for epoch in range(start, cfg.epochs):
        train_ds.set_epoch(epoch)
        loader = make_loader(train_set, cfg.batch_size, shuffle=True, num_workers=cfg.num_workers,
                             seed=cfg.seed + epoch, drop_last=len(train_set) > cfg.batch_size)
        model.train()
        sums: dict[str, float] = {}
        n_seen, t0 = 0, time.perf_counter()
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress, unit="batch")
        for batch in bar:
            batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
            ls = losses(model(batch), batch, cfg)
            opt.zero_grad(set_to_none=True)
            ls["loss"].backward()
            opt.step()
            b = batch["gaze_vec"].shape[0]
            n_seen += b
            for k, v in ls.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach()) * b
            bar.set_postfix(loss=f"{sums['loss'] / n_seen:.4f}")
        secs = time.perf_counter() - t0
        rows = evaluate_model(model, val_ds, kind, batch_size=cfg.batch_size, num_workers=cfg.num_workers,
                              max_samples=cfg.max_val, progress=False, device=device)
        val = summarize(rows)
        rec = {"epoch": epoch + 1, **{f"train_{k}": v / max(n_seen, 1) for k, v in sums.items()},
               "train_samples_per_s": n_seen / secs, **{f"val_{k}": v for k, v in val.items()}}
        history.append(rec)
        score = _score(val, cfg.stage)
        log.info("epoch %d: %s", epoch + 1, ", ".join(f"{k} {v:.4g}" for k, v in rec.items() if k != "epoch"))
        state = {**payload, "state_dict": model.state_dict(), "epoch": epoch + 1, "history": history}
        if score < best:
            best = score
            save_checkpoint(out / "model.pt", {**state, "best": best})
        save_checkpoint(last, {**state, "best": best, "optimizer": opt.state_dict()})
        _write_log(out, history)
    if not (out / "model.pt").exists():  # resumed a finished run whose best file was removed
        save_checkpoint(out / "model.pt", {**payload, "state_dict": model.state_dict(),
                                           "epoch": cfg.epochs, "history": history, "best": best})
    return {"out": str(out), "best": best, "history": history}


def _write_log(out: Path, history: list[dict[str, Any]]) -> None:
    """metrics.csv (one row per epoch) and curves.png, both written atomically."""
    write_csv(out / "metrics.csv", history)
    plot_curves(history, out / "curves.png")


def plot_curves(history: list[dict[str, Any]], path: Path) -> None:
    """One panel per metric family: training losses and validation metrics per epoch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [k for k in ("train_loss", "val_dist_3d", "val_angle_deg", "val_gaze_angle_deg", "val_auc",
                          "val_dist_2d") if any(k in r for r in history)]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 2.8), squeeze=False)
    for ax, k in zip(axes[0], panels):
        ep = [r["epoch"] for r in history if k in r]
        ax.plot(ep, [r[k] for r in history if k in r], marker="o")
        ax.set_title(k)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    try:
        with atomic_open(path) as f:
            fig.savefig(f, format="png", dpi=100)
    finally:
        plt.close(fig)


__all__ = ["PRESETS", "STAGES", "VARIANTS", "TrainConfig", "TrainError", "CheckpointError", "train",
           "data_config_for", "losses", "gaze_loss", "plot_curves"]
