"""A training run's configuration (:class:`TrainConfig`, stored in every checkpoint) and its
resolution against the presets and ``init_from``'s checkpoint (:func:`resolve`)."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from gtd.checkpoint import CheckpointError, read_checkpoint
from gtd.models import canonical_model_name
from gtd.presets import (
    BATCHNORM_MODES,
    DEFAULT_KEYPOINTS,
    DEFAULT_PRESET,
    DEFAULT_VARIANT,
    KEYPOINT_SOURCES,
    PRESETS,
    SCHEDULES,
    STAGES,
    VARIANTS,
)


class TrainError(ValueError):
    """A training configuration that cannot run (the message says how to fix it)."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything a run depends on (stored in every checkpoint).

    Zero, empty or None fields take their value from the checkpoint of ``init_from`` (the
    architecture and data choices) or from the preset (the optimisation), see :func:`resolve`.
    """

    root: str
    out: str
    stage: str = "full"
    variant: str = ""  # posedepth | posedepth_full | headcrop; "" = from init_from, else posedepth
    preset: str = ""  # "" = cpu (the optimisation defaults; the architecture too without init_from)
    model: str = ""  # registry name; "" = the preset's for stage and variant
    epochs: int = 0
    batch_size: int = 0
    lr: float = 0.0
    weight_decay: float = -1.0  # < 0 = the preset's
    schedule: str = ""
    w_heat: float = -1.0  # < 0 = the preset's
    w_gaze: float = -1.0
    seed: int = 0
    num_workers: int = 0
    init_from: str = ""
    pretrained: str = ""  # "imagenet" | "none" | path to a .pth state_dict; "" = the preset's
    blur_head: bool | None = None  # None = from init_from, else True
    heatmap_grad: bool | None = None  # False: the heatmap loss does not reach the gaze module; None = the model's
    augment: bool = True
    keypoints: str = ""  # "detected" | "exact"; "" = from init_from, else detected
    max_train: int = 0  # cap on training rows (0 = all)
    max_val: int = 0  # cap on validation rows (0 = all)
    threads: int = 0  # torch CPU threads (0 = torch's default)
    device: str = "auto"
    snapshots: bool = False  # deprecated: keep="all"
    keep: str = "best"  # best: last.pt + model.pt | last: last.pt only | all: + epoch{N:03d}.pt (KEEP_POLICIES)
    max_steps: int = 0  # stop after this many optimiser steps in all (0 = the epochs' count)
    log: str = "csv"  # csv: metrics.csv + curves.png | tensorboard: also tensorboard/ event files
    patience: int = 0  # stop early after this many epochs without a better validation score (0 = never)
    dropout: float = -1.0  # < 0 = the model's; else every dropout while training (not the model's config)
    batchnorm: str = "batch"  # batch | sync | frozen: what BatchNorm normalises with (BATCHNORM_MODES)
    amp: str = "off"  # mixed precision of the training step: off | bf16 | fp16 (fp16 with a loss scaler)
    channels_last: bool = False  # NHWC tensors for the convolutions (faster on recent GPUs)


AMP_MODES = {"off": None, "bf16": torch.bfloat16, "fp16": torch.float16}
RUN_FILES = ("last.pt", "model.pt", "metrics.csv", "curves.png")
# Fields that do not change what a run computes (a resumed run may change them).
RUNTIME_FIELDS = ("out", "epochs", "num_workers", "threads", "device", "snapshots", "channels_last", "patience",
                   "keep", "max_steps", "log")
KEEP_POLICIES = ("best", "last", "all")  # what the run folder keeps (TrainConfig.keep)
LOG_MODES = ("csv", "tensorboard")
TENSORBOARD_DIR = "tensorboard"
TENSORBOARD_INSTALL = "pip install 'synthgaze[tensorboard]' (or: pip install tensorboard)"
# The temporaries of a run's atomic writes (gfie.atomic.temporary_path): ".{name}.{pid}.tmp".
RUN_TMP = re.compile(r"\.(last\.pt|model\.pt|metrics\.csv|curves\.png|epoch\d{3}\.pt)\.(\d+)\.tmp")


def _checkpoint_variant(ck: Mapping[str, Any]) -> str:
    """The gaze-module variant of a checkpoint (from its training config, or its architecture)."""
    v = (ck.get("train_config") or {}).get("variant")
    if v in VARIANTS:
        return v
    mc = ck["model_config"]
    gaze = mc.get("gaze", mc)
    if gaze.get("arch") == "HeadCropGaze":
        return "headcrop"
    return "posedepth_full" if gaze.get("joints") == "full" else "posedepth"


def resolve(cfg: TrainConfig) -> tuple[TrainConfig, dict[str, Any] | None]:
    """Fill in every default and validate; returns the resolved config and the checkpoint of
    ``init_from`` (read once), or None.

    Raises:
        TrainError: an invalid value, or a flag that contradicts ``init_from``'s checkpoint.
    """
    if cfg.stage not in STAGES:
        raise TrainError(f"--stage must be one of {', '.join(STAGES)}, got {cfg.stage!r}")
    for name, value, choices in (("preset", cfg.preset, PRESETS), ("variant", cfg.variant, VARIANTS),
                                 ("keypoints", cfg.keypoints, KEYPOINT_SOURCES),
                                 ("schedule", cfg.schedule, SCHEDULES)):
        if value and value not in choices:
            raise TrainError(f"--{name} must be one of {', '.join(choices)}, got {value!r}")
    init = None
    arch_preset = cfg.preset or DEFAULT_PRESET
    variant, keypoints = cfg.variant, cfg.keypoints
    blur = cfg.blur_head
    if cfg.init_from:
        try:
            init = read_checkpoint(cfg.init_from)
        except CheckpointError as e:
            raise TrainError(f"--init-from: {e}") from None
        kind = "gaze" if cfg.stage == "gaze" else "full"
        if init["kind"] == "full" and kind == "gaze":
            raise TrainError(f"--init-from {cfg.init_from} is a full-pipeline checkpoint; a gaze-stage run "
                             "starts from a gaze checkpoint (or use --stage full to fine-tune it)")
        ck_variant = _checkpoint_variant(init)
        if variant and variant != ck_variant:
            raise TrainError(f"--variant {variant} contradicts --init-from {cfg.init_from}, a {ck_variant} "
                             "model; drop --variant (the architecture comes from the checkpoint)")
        variant = ck_variant
        tc = init.get("train_config") or {}
        arch_preset = tc.get("preset") if tc.get("preset") in PRESETS else arch_preset
        ck_data = init["data_config"]
        # The blur is of the scene image: a checkpoint whose model never read it (a gaze stage
        # of pose and depth) holds nothing that depends on it, so any choice goes with it.
        saw_scene = bool(ck_data.get("scene", True))
        if blur is not None and saw_scene and blur != ck_data.get("blur_head", True):
            raise TrainError(f"{'--no-blur' if not blur else 'blurring'} contradicts --init-from "
                             f"{cfg.init_from}, trained with blur_head={ck_data.get('blur_head', True)}")
        blur = bool(ck_data.get("blur_head", True)) if blur is None else blur
        keypoints = keypoints or ck_data.get("keypoints") or DEFAULT_KEYPOINTS
    variant = variant or DEFAULT_VARIANT
    keypoints = keypoints or DEFAULT_KEYPOINTS
    opt = PRESETS[cfg.preset or arch_preset]
    stage_models = PRESETS[arch_preset].models[variant]
    model = stage_models[0 if cfg.stage == "gaze" else 1]
    if init is not None and init["kind"] == ("gaze" if cfg.stage == "gaze" else "full"):
        model = canonical_model_name(init.get("model_name") or model)
    if cfg.model:
        wanted = canonical_model_name(cfg.model)
        if init is not None and wanted != model and init["kind"] == ("gaze" if cfg.stage == "gaze" else "full"):
            raise TrainError(f"--model {cfg.model} contradicts --init-from {cfg.init_from}, a {model} "
                             "checkpoint; drop --model (the architecture comes from the checkpoint)")
        model = wanted
    out = dataclasses.replace(
        cfg, variant=variant, preset=cfg.preset or arch_preset, model=model, keypoints=keypoints,
        blur_head=True if blur is None else blur,
        epochs=cfg.epochs or opt.epochs[cfg.stage], batch_size=cfg.batch_size or opt.batch_size[cfg.stage],
        lr=cfg.lr or opt.lr, weight_decay=opt.weight_decay if cfg.weight_decay < 0 else cfg.weight_decay,
        schedule=cfg.schedule or opt.schedule, w_heat=opt.w_heat if cfg.w_heat < 0 else cfg.w_heat,
        w_gaze=opt.w_gaze if cfg.w_gaze < 0 else cfg.w_gaze, pretrained=cfg.pretrained or opt.pretrained)
    for name in ("epochs", "batch_size"):
        if getattr(out, name) < 1:
            raise TrainError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(out, name)}")
    if not (out.lr > 0 and out.weight_decay >= 0 and out.w_heat >= 0 and out.w_gaze >= 0) or not all(
            math.isfinite(v) for v in (out.lr, out.weight_decay, out.w_heat, out.w_gaze, out.dropout)):
        raise TrainError("--lr must be > 0 and --weight-decay, --w-heat, --w-gaze >= 0, all finite numbers")
    if (out.num_workers < 0 or out.max_train < 0 or out.max_val < 0 or out.threads < 0 or out.seed < 0
            or out.patience < 0):
        raise TrainError("--num-workers, --max-train, --max-val, --threads, --seed and --patience must be >= 0")
    if not out.dropout < 1.0:
        raise TrainError(f"--dropout must be in [0, 1) (or omitted: the model's), got {out.dropout}")
    if out.keep not in KEEP_POLICIES:
        raise TrainError(f"--keep must be one of {', '.join(KEEP_POLICIES)}, got {out.keep!r}")
    if out.snapshots:  # the deprecated spelling of keep="all"
        out = dataclasses.replace(out, keep="all", snapshots=False)
    if out.max_steps < 0:
        raise TrainError(f"--max-steps must be >= 0 (0 = no limit), got {out.max_steps}")
    if out.log not in LOG_MODES:
        raise TrainError(f"--log must be one of {', '.join(LOG_MODES)}, got {out.log!r}")
    if out.log == "tensorboard" and importlib.util.find_spec("tensorboard") is None:
        raise TrainError(f"--log tensorboard needs the tensorboard package: {TENSORBOARD_INSTALL}")
    if out.batchnorm not in BATCHNORM_MODES:
        raise TrainError(f"--batchnorm must be one of {', '.join(BATCHNORM_MODES)}, got {out.batchnorm!r}")
    if out.amp not in AMP_MODES:
        raise TrainError(f"--amp must be one of {', '.join(AMP_MODES)}, got {out.amp!r}")
    if out.pretrained not in ("imagenet", "none") and not Path(out.pretrained).is_file():
        raise TrainError(f"--pretrained {out.pretrained!r}: no such file (give imagenet, none or a .pth "
                         "state_dict of a torchvision ResNet)")
    return out, init


