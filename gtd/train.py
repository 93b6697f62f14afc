"""Training: multi-stage (gaze module, then the full pipeline from it), end-to-end, or fine-tuning.

- ``stage="gaze"``: the gaze module alone, loss ``1 - cos(g, g_gt)`` (paper Sec. 3.4).
- ``stage="full"``: the whole pipeline, loss ``w_heat * MSE(H, H_gt) + w_gaze * (1 - cos)``
  (10000 and 10, as the paper and GFIE). With ``init_from`` a gaze-stage checkpoint it is
  the multi-stage regime; with a full checkpoint it fine-tunes (e.g. synthgaze -> GFIE);
  without it, it is the end-to-end regime.

Presets (:data:`PRESETS`) name, for each gaze-module variant, the registered model each stage
builds, and the optimisation defaults: ``paper`` is the paper's configuration (ResNet-50s at
224 px, ImageNet weights, Adam lr = weight decay = 1e-4, batch 128 / 30 epochs for the gaze
module, batch 32 / 50 epochs for the pipeline; meant for a GPU); ``cpu`` is a recipe sized for
a 2-core CPU (see its description). Every field can be overridden.

With ``init_from``, the model's architecture and data configuration come from the checkpoint
(backbones, image and heatmap sizes, priors, joints, blur), whatever ``--preset`` says: the
preset then only sets the optimisation defaults. A flag that contradicts the checkpoint is an
error that names the difference.

The run folder holds ``last.pt`` (rerun the same command to resume; the resumed run is
exactly the uninterrupted one: RNG states are saved too), ``model.pt`` (best validation
score), ``metrics.csv`` and ``curves.png``. What stays is ``keep`` (:data:`KEEP_POLICIES`):
``best`` (default) ``last.pt`` and ``model.pt``; ``last`` only ``last.pt`` (the last epoch's
weights, the smallest run folder; evaluate ``last.pt``); ``all`` also every epoch's weights as
``epochNNN.pt`` (learning curves). ``log="tensorboard"`` also writes TensorBoard event files
into ``tensorboard/`` (the optional ``tensorboard`` package), beside ``metrics.csv``.

``max_steps`` stops the run after that many optimiser steps in all (a quick smoke run): the
epoch it stops in is validated and saved as a finished one, the learning-rate schedule stays
the one of ``epochs``. Like ``epochs``, ``keep`` and ``log`` it is a runtime field: a resume may
change it (a resume continues with the epoch after the saved one).

Under ``torchrun`` the same run is data-parallel (DistributedDataParallel, :mod:`gtd.distributed`):
``batch_size`` is the global batch, rank 0 alone writes the run folder, validation is scored in
shards and gathered, and ``last.pt`` keeps every rank's RNG states.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import random
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from gtd import distributed
from gtd.checkpoint import data_config_of, save_checkpoint
from gtd.data import DataConfig, GFIEDataset, make_loader
from gtd.device import torch_device
from gtd.evaluate import evaluate_model, summarize
from gtd.models import PretrainedWeightsError, build_from_config, create_model
from gtd.presets import PRESETS
from gtd.run_folder import (
    clear_run,
    open_tensorboard,
    remove_stale_temporaries,
    resume_rng,
    rng_state,
    seed_rank,
    start_run,
    write_log,
)
from gtd.train_config import AMP_MODES, TrainConfig, TrainError, resolve

log = logging.getLogger(__name__)


def _warmup_cosine(step: int, total: int, warmup: float) -> float:
    """The lr factor at ``step`` of ``total``: linear warm-up over ``warmup * total`` steps, then cosine."""
    w = max(1, round(warmup * total))
    if step < w:
        return (step + 1) / w
    t = (step - w) / max(1, total - w)
    return 0.5 * (1.0 + math.cos(math.pi * min(t, 1.0)))


def data_config_for(model: nn.Module, cfg: TrainConfig, base: Mapping[str, Any] | None = None) -> DataConfig:
    """The data pipeline a model declares (:class:`gtd.models.InputSpec`) plus the run's choices.

    ``base``: the ``data_config`` of the checkpoint the model comes from; its fields are kept
    (sizes, joints, validity rule) except the augmentations and the key-point source, which
    are this run's.
    """
    spec = model.input_spec
    needs = set(spec.inputs)
    run = {"keypoints": cfg.keypoints if "keypoints" in needs else None, "blur_head": bool(cfg.blur_head),
           "scene": "image" in needs,
           "aug_head_jitter": cfg.augment, "aug_crop": cfg.augment, "aug_flip": cfg.augment,
           "aug_color": cfg.augment}
    if base is not None:
        known = {f.name for f in dataclasses.fields(DataConfig)}
        unknown = sorted(set(base) - known)
        if unknown:
            raise TrainError(f"--init-from {cfg.init_from}: its data configuration has field(s) {unknown} "
                             "that this version of gtd does not know")
        return DataConfig(**{**base, **run})
    return DataConfig(
        image_size=spec.image_size or 224,
        heatmap_size=spec.heatmap_size or 64,
        head_crop_size=spec.head_crop_size if "head_crop" in needs else None,
        joints=spec.joints or "upper",
        **run,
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


def _subset(ds: GFIEDataset, cap: int, seed: int) -> torch.utils.data.Dataset:
    if cap <= 0 or cap >= len(ds):
        return ds
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(11,)))
    return torch.utils.data.Subset(ds, sorted(rng.choice(len(ds), size=cap, replace=False).tolist()))


def build_model(cfg: TrainConfig, init: dict[str, Any] | None) -> tuple[nn.Module, DataConfig]:
    """:func:`_build_model` with ``cfg.heatmap_grad`` applied to a pipeline (a training choice, not
    an architecture: it only says whether the heatmap loss reaches the gaze module)."""
    model, data_cfg = _build_model(cfg, init)
    if cfg.heatmap_grad is not None and hasattr(model.config, "heatmap_trains_gaze"):
        model.config = dataclasses.replace(model.config, heatmap_trains_gaze=bool(cfg.heatmap_grad))
    return model, data_cfg


def _build_model(cfg: TrainConfig, init: dict[str, Any] | None) -> tuple[nn.Module, DataConfig]:
    """The run's model, initialised (ImageNet, a file, random, or ``init``'s weights), and its data config.

    - no ``init``: ``create_model(cfg.model)`` with the run's backbone initialisation;
    - ``init`` of the run's kind: its architecture (``model_config``) and weights, its data config;
    - a gaze checkpoint for a full run (multi-stage): the preset's pipeline with the
      checkpoint's gaze module (architecture and weights); the heatmap module initialised as
      the run says.

    Raises:
        TrainError: ImageNet weights unavailable, a checkpoint that does not fit.
    """
    strict = {"pretrained": cfg.pretrained, "strict_pretrained": cfg.pretrained == "imagenet"}
    kind = "gaze" if cfg.stage == "gaze" else "full"
    try:
        if init is not None and init["kind"] == kind:
            model = build_from_config(init["model_config"], load_pretrained=False)
            model.load_state_dict(init["state_dict"])
            log.info("model %s and its weights from %s", cfg.model, init["path"])
            return model, data_config_for(model, cfg, init["data_config"])
        if init is not None:  # a gaze checkpoint into a pipeline
            _check_kind(cfg.model, cfg.stage)
            gaze_cfg = {**init["model_config"], "pretrained": "none", "strict_pretrained": False}
            model = create_model(cfg.model, gaze=gaze_cfg, **strict)
            model.gaze.load_state_dict(init["state_dict"])
            base = {k: v for k, v in init["data_config"].items()
                    if k in ("joints", "keypoint_min_conf", "reduced_decode")}
            dc = data_config_for(model, cfg)
            log.info("gaze module of %s from %s", cfg.model, init["path"])
            return model, dataclasses.replace(dc, **base)
        _check_kind(cfg.model, cfg.stage)
        model = create_model(cfg.model, **strict)
    except PretrainedWeightsError as e:
        raise TrainError(f"{str(e).splitlines()[0]}; or pass --pretrained FILE (a torchvision ResNet "
                         "state_dict) or --pretrained none (random initialisation)") from None
    except (ValueError, KeyError, RuntimeError, TypeError) as e:
        src = f"--init-from {cfg.init_from}" if init is not None else f"--model {cfg.model}"
        raise TrainError(f"{src}: {str(e).strip().splitlines()[0]}") from None
    return model, data_config_for(model, cfg)


def _check_kind(model: str, stage: str) -> None:
    """Raise TrainError when registry name ``model`` is not what ``stage`` trains."""
    if model.startswith("gtd_") and stage == "gaze":
        raise TrainError(f"--model {model} is a full pipeline; --stage gaze trains a gaze module (gaze_*): "
                         "use --stage full, or a gaze_* model")
    if not model.startswith("gtd_") and stage == "full":
        raise TrainError(f"--model {model} is a gaze module; --stage full trains a pipeline (gtd_*): "
                         "use --stage gaze, or a gtd_* model")


def _score(summary: dict[str, float], stage: str) -> float:
    """Validation score, lower is better: 3D distance for the pipeline, gaze angle for the module."""
    return summary["dist_3d"] if stage == "full" else summary["gaze_angle_deg"]


def epochs_since_best(history: list[dict[str, Any]], stage: str) -> int:
    """Epochs run after the one with the best validation score (:func:`_score`; the first of ties)."""
    key = "val_dist_3d" if stage == "full" else "val_gaze_angle_deg"
    scores = [float(h[key]) for h in history if key in h]
    return len(scores) - 1 - int(np.argmin(scores)) if scores else 0


def set_dropout(model: nn.Module, p: float) -> None:
    """Set every dropout probability of ``model`` to ``p``: its ``nn.Dropout`` modules and the
    attention weights' dropout of its ``nn.MultiheadAttention`` layers (a training choice: the
    model's config keeps its own value, which only matters in training mode)."""
    for m in model.modules():
        if isinstance(m, nn.modules.dropout._DropoutNd):
            m.p = float(p)
        elif isinstance(m, nn.MultiheadAttention):
            m.dropout = float(p)


def freeze_batchnorm(model: nn.Module) -> None:
    """Put every BatchNorm layer of ``model`` in eval mode: it normalises with its running
    statistics and no longer updates them; its affine weights still train."""
    for m in model.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.eval()


def train(cfg: TrainConfig, overwrite: bool = False, progress: bool = True,
          on_epoch: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run (or resume) a training run; returns ``{"out", "best", "history", "config"}``.

    ``on_epoch(epoch)`` is called after each epoch's files are written (``epoch`` counts from 1);
    an exception it raises stops the run there, as a kill would.

    Launched by torchrun, every process runs this with the same arguments: DistributedDataParallel
    over the processes (:mod:`gtd.distributed`), ``cfg.batch_size`` the global batch (each process
    takes ``batch_size / world_size`` of it), rank 0 alone writing the run folder.
    """
    cfg, init = resolve(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    d, device = distributed.setup(torch_device(cfg.device))
    try:
        return _train(cfg, init, d, device, overwrite, progress and d.is_main, on_epoch)
    finally:
        distributed.teardown(d)


def _check_distributed(cfg: TrainConfig, d: distributed.Dist, device: torch.device, n_train: int) -> None:
    """Raise TrainError when the run cannot be split over ``d.world_size`` processes."""
    if cfg.batch_size % d.world_size:
        raise TrainError(f"--batch-size {cfg.batch_size} is the global batch (all processes together); it "
                         f"must be a multiple of the {d.world_size} processes")
    if n_train < d.world_size:
        raise TrainError(f"{n_train} training row(s) for {d.world_size} processes: every process needs at "
                         "least one")
    if cfg.batchnorm == "sync" and not (d.enabled and device.type == "cuda"):
        raise TrainError("--batchnorm sync needs torchrun on CUDA devices (torch's SyncBatchNorm does not "
                         "run on the CPU); use --batchnorm batch or frozen")


def _train(cfg: TrainConfig, init: dict[str, Any] | None, d: distributed.Dist, device: torch.device,
           overwrite: bool, progress: bool, on_epoch: Callable[[int], None] | None) -> dict[str, Any]:
    """:func:`train` once the configuration is resolved and this process has joined the run."""
    out = Path(cfg.out)
    if d.is_main:
        remove_stale_temporaries(out)
    # Rank 0 alone deletes the files of --overwrite (just before its first write); every rank reads
    # the run folder.
    resume = start_run(out, cfg, overwrite) if (d.is_main or not overwrite) else None
    clear = overwrite and d.is_main
    distributed.barrier(d)

    torch.manual_seed(cfg.seed)
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    model, data_cfg = build_model(cfg, init if resume is None else None)
    if resume is not None:  # the resumed model is the checkpoint's, whatever init_from holds now
        model = build_from_config(resume["model_config"], load_pretrained=False)  # (heatmap_grad included)
        data_cfg = data_config_of(resume)
    if cfg.dropout >= 0:
        set_dropout(model, cfg.dropout)
    if d.enabled:  # the same initial weights on every rank (above); then each rank draws its own dropout
        seed_rank(cfg.seed, d.rank)
    train_ds = GFIEDataset(cfg.root, "train", data_cfg, train=True, seed=cfg.seed)
    val_ds = GFIEDataset(cfg.root, "valid", data_cfg, train=False, seed=cfg.seed)
    for ds in (train_ds, val_ds):
        if len(ds) == 0:
            raise TrainError(f"the {ds.split} split of {cfg.root} has no rows ({ds.split}_annotation.txt holds "
                             "a header only); training needs both a train and a valid split")
        ds.preflight(progress=progress)
    train_set = _subset(train_ds, cfg.max_train, cfg.seed)
    _check_distributed(cfg, d, device, len(train_set))
    model.to(device)
    memory_format = torch.channels_last if cfg.channels_last else torch.preserve_format
    if cfg.channels_last:
        model.to(memory_format=torch.channels_last)
    if cfg.batchnorm == "sync":
        model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
    net: nn.Module = model
    if d.enabled:
        ids = [device.index] if device.type == "cuda" else None
        net = nn.parallel.DistributedDataParallel(model, device_ids=ids)
    amp_dtype = AMP_MODES[cfg.amp]
    scaler = torch.amp.GradScaler(device.type, enabled=cfg.amp == "fp16")
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    per_rank = cfg.batch_size // d.world_size
    drop_last = len(train_set) > cfg.batch_size
    steps_per_epoch = len(train_set) // cfg.batch_size if drop_last else 1
    total_steps = steps_per_epoch * cfg.epochs
    preset = PRESETS[cfg.preset]
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, (lambda s: _warmup_cosine(s, total_steps, preset.warmup)) if cfg.schedule == "cosine"
        else (lambda s: 1.0))
    history: list[dict[str, Any]] = []
    start, best = 0, math.inf
    if resume is not None:
        model.load_state_dict(resume["state_dict"])
        opt.load_state_dict(resume["optimizer"])
        if "scaler" in resume:
            scaler.load_state_dict(resume["scaler"])
        sched.load_state_dict(resume["scheduler"])
        start, best, history = int(resume["epoch"]), float(resume["best"]), list(resume["history"])
        resume_rng(resume, d, device)
        log.info("resuming %s after epoch %d", out, start)
    if d.is_main:
        out.mkdir(parents=True, exist_ok=True)
    if history and d.is_main:  # a kill after last.pt and before the log files: bring them up to date
        write_log(out, history)
    kind = "gaze" if cfg.stage == "gaze" else "full"
    payload = {"kind": kind, "model_name": cfg.model, "model_config": dataclasses.asdict(model.config),
               "data_config": dataclasses.asdict(data_cfg), "train_config": dataclasses.asdict(cfg),
               "torch_version": str(torch.__version__), "world_size": d.world_size, "distributed": d.enabled}
    log.info("training %s on %d rows (%s), validating on %d; %d epochs, batch %d%s, %s", cfg.model,
             len(train_set), cfg.root, len(val_ds), cfg.epochs, cfg.batch_size,
             f" ({d.world_size} processes x {per_rank})" if d.enabled else "", device)

    board = None  # the TensorBoard writer, opened after the first last.pt (a run folder before it holds none)
    for epoch in range(start, cfg.epochs):
        if cfg.max_steps and sched.last_epoch >= cfg.max_steps:
            log.info("stopped after %d optimiser steps (--max-steps %d)", sched.last_epoch, cfg.max_steps)
            break
        if cfg.patience and epochs_since_best(history, cfg.stage) >= cfg.patience:
            log.info("early stop after epoch %d: no better validation score for %d epochs", epoch, cfg.patience)
            break  # (a resumed run that had stopped stops again here)
        train_ds.set_epoch(epoch)
        loader = make_loader(train_set, per_rank, shuffle=True, num_workers=cfg.num_workers,
                             seed=cfg.seed + epoch, drop_last=drop_last, shard=d.shard)
        model.train()
        if cfg.batchnorm == "frozen":
            freeze_batchnorm(model)
        sums: dict[str, float] = {}
        n_seen, t0 = 0, time.perf_counter()
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress, unit="batch")
        for batch in bar:
            if cfg.max_steps and sched.last_epoch >= cfg.max_steps:
                break  # (every rank at the same step)
            batch = {k: v.to(device, non_blocking=True, memory_format=memory_format) if v.dim() == 4
                     else v.to(device, non_blocking=True) for k, v in batch.items()}
            with torch.autocast(device.type, dtype=amp_dtype or torch.float32, enabled=amp_dtype is not None):
                ls = losses(net(batch), batch, cfg)
            opt.zero_grad(set_to_none=True)
            scaler.scale(ls["loss"]).backward()
            scaler.step(opt)
            scaler.update()
            sched.step()
            b = batch["gaze_vec"].shape[0]
            n_seen += b
            for k, v in ls.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach()) * b
            bar.set_postfix(loss=f"{sums['loss'] / n_seen:.4f}")
        secs = time.perf_counter() - t0
        if d.enabled:  # the run's mean losses over all ranks' samples, and rank 0's BatchNorm statistics
            sums = distributed.sum_over_ranks(d, {**sums, "n_seen": n_seen})
            n_seen = int(sums.pop("n_seen"))
            distributed.broadcast_buffers(d, model)
        _check_finite(model, sums, n_seen, epoch, cfg)  # every rank decides alike: the sums are the run's
        rows = evaluate_model(model, val_ds, kind, batch_size=per_rank, num_workers=cfg.num_workers,
                              max_samples=cfg.max_val, progress=progress, device=device, shard=d.shard,
                              desc=f"validate {epoch + 1}/{cfg.epochs}")
        if d.enabled:  # every rank scored its own rows: all of them, in row order, on every rank
            parts = distributed.all_gather(d, rows)
            rows = sorted((r for part in parts for r in part), key=lambda r: r["index"])
        val = summarize(rows)
        rec = {"epoch": epoch + 1, **{f"train_{k}": v / max(n_seen, 1) for k, v in sums.items()},
               "train_samples_per_s": n_seen / secs, "lr": opt.param_groups[0]["lr"],
               **{f"val_{k}": v for k, v in val.items()}}
        history.append(rec)
        score = _score(val, cfg.stage)
        log.info("epoch %d: %s", epoch + 1, ", ".join(f"{k} {v:.4g}" for k, v in rec.items() if k != "epoch"))
        state = {**payload, "state_dict": model.state_dict(), "epoch": epoch + 1, "history": history}
        rng = rng_state(device if d.enabled else None)
        rngs = distributed.all_gather(d, rng)  # every rank's generators, for an exact resume
        if clear:  # --overwrite: the old run goes only now, everything checked and an epoch trained
            clear_run(out)
            clear = False
        if cfg.keep == "all" and d.is_main:
            save_checkpoint(out / f"epoch{epoch + 1:03d}.pt", {**state, "best": best})
        if score < best:
            best = score
            if d.is_main and cfg.keep != "last":
                save_checkpoint(out / "model.pt", {**state, "best": best})
        if d.is_main:
            save_checkpoint(out / "last.pt", {**state, "best": best, "optimizer": opt.state_dict(),
                                              "scheduler": sched.state_dict(), "rng": rng,
                                              **({"rng_ranks": rngs} if d.enabled else {}),
                                              **({"scaler": scaler.state_dict()} if scaler.is_enabled() else {})})
            write_log(out, history)
            if cfg.keep == "last" and (out / "model.pt").is_file():  # of an earlier --keep: not this run's best
                (out / "model.pt").unlink()
                log.info("removed %s/model.pt (--keep last keeps last.pt only)", out)
            if cfg.log == "tensorboard":
                if board is None:
                    board = open_tensorboard(out)
                for k, v in rec.items():
                    if k != "epoch" and isinstance(v, (int, float)):
                        board.add_scalar(k.replace("_", "/", 1), v, epoch + 1)
                board.flush()
        if on_epoch is not None:
            on_epoch(epoch + 1)
    if board is not None:
        board.close()
    if d.is_main and cfg.keep != "last" and not (out / "model.pt").exists():  # a removed best file
        save_checkpoint(out / "model.pt", {**payload, "state_dict": model.state_dict(),
                                           "epoch": cfg.epochs, "history": history, "best": best})
    return {"out": str(out), "best": best, "history": history, "config": cfg}


def _check_finite(model: nn.Module, sums: dict[str, float], n_seen: int, epoch: int,
                  cfg: TrainConfig) -> None:
    """Stop the run (TrainError, one line) when the mean training loss of epoch ``epoch + 1`` or
    the weights are not finite (a learning rate too high): nothing of that epoch is saved, the
    last good epoch's files stay as they are."""
    loss = sums.get("loss", 0.0) / max(n_seen, 1)
    bad = [k for k, v in model.state_dict().items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if math.isfinite(loss) and not bad:
        return
    what = f"the mean training loss is {loss}" if not math.isfinite(loss) else f"{bad[0]} is not finite"
    kept = (f"{Path(cfg.out) / 'last.pt'} holds epoch {epoch}, the last good one" if epoch
            else "nothing was saved")
    raise TrainError(f"training diverged in epoch {epoch + 1}: {what}; {kept}; lower --lr (now {cfg.lr:g})")


__all__ = ["build_model", "data_config_for", "gaze_loss", "losses", "train"]
