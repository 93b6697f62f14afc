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

import ast
import dataclasses
import importlib.util
import logging
import math
import os
import random
import re
import shutil
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from gfie.atomic import atomic_open, write_csv
from gtd import distributed
from gtd.checkpoint import CheckpointError, data_config_of, read_checkpoint, save_checkpoint
from gtd.data import DataConfig, GFIEDataset, make_loader
from gtd.evaluate import evaluate_model, summarize
from gtd.models import PretrainedWeightsError, build_from_config, canonical_model_name, create_model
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
    Preset,
)

log = logging.getLogger(__name__)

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
_RUNTIME_FIELDS = ("out", "epochs", "num_workers", "threads", "device", "snapshots", "channels_last", "patience",
                   "keep", "max_steps", "log")
KEEP_POLICIES = ("best", "last", "all")  # what the run folder keeps (TrainConfig.keep)
LOG_MODES = ("csv", "tensorboard")
TENSORBOARD_DIR = "tensorboard"
TENSORBOARD_INSTALL = "pip install 'synthgaze[tensorboard]' (or: pip install tensorboard)"
# The temporaries of a run's atomic writes (gfie.atomic.temporary_path): ".{name}.{pid}.tmp".
_RUN_TMP = re.compile(r"\.(last\.pt|model\.pt|metrics\.csv|curves\.png|epoch\d{3}\.pt)\.(\d+)\.tmp")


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


def parse_device(name: str) -> torch.device:
    """``--device``: auto (CUDA when available, else CPU), cpu, cuda or cuda:N, checked to exist here."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise TrainError(f"--device {name!r} is not a torch device (use auto, cpu, cuda or cuda:N)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise TrainError(f"--device {name}: CUDA is not available on this machine (use --device cpu)")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise TrainError(f"--device {name}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    if dev.type not in ("cpu", "cuda"):
        raise TrainError(f"--device {name}: only cpu and cuda devices are supported")
    return dev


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


def _rng_state(device: torch.device | None = None) -> dict[str, Any]:
    """The global generators' states, as tensors and plain values (``weights_only`` reads them).

    gtd draws from generators of its own (augmentation, shuffling), whose states are functions
    of (seed, epoch, index); these global ones drive dropout (torch) and any third-party code.
    ``device``: a data-parallel process's own device (one GPU per process: only its generator is
    kept, under ``cuda_device``); None: every visible GPU's (one process).
    """
    _, key, pos, has_gauss, gauss = np.random.get_state()
    state = {"torch": torch.get_rng_state(), "numpy": torch.from_numpy(key.astype(np.int64)),
             "numpy_pos": int(pos), "numpy_gauss": [int(has_gauss), float(gauss)],
             "python": repr(random.getstate())}
    if device is not None and device.type == "cuda":
        state["cuda_device"] = torch.cuda.get_rng_state(device)
    elif device is None and torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: Mapping[str, Any], device: torch.device | None = None) -> None:
    torch.set_rng_state(state["torch"])
    has_gauss, gauss = state["numpy_gauss"]
    np.random.set_state(("MT19937", state["numpy"].numpy().astype(np.uint32), int(state["numpy_pos"]),
                         int(has_gauss), float(gauss)))
    version, internal, gauss_next = ast.literal_eval(state["python"])  # written by repr: ints and None
    random.setstate((version, tuple(internal), gauss_next))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    if "cuda_device" in state and device is not None and device.type == "cuda":
        torch.cuda.set_rng_state(state["cuda_device"], device)


# spawn_key stream of the per-rank global seeds of a data-parallel run (apart from any other use of the seed)
RANK_STREAM = 13


def _seed_rank(seed: int, rank: int) -> None:
    """Seed the global generators of data-parallel rank ``rank`` (its own dropout masks)."""
    ss = np.random.SeedSequence(seed, spawn_key=(RANK_STREAM, rank))
    s32 = int(ss.generate_state(1, dtype=np.uint32)[0])
    torch.manual_seed(s32)
    np.random.seed(s32)
    random.seed(s32)


def _launch(is_distributed: bool, world_size: int) -> str:
    return f"{world_size} torchrun process(es)" if is_distributed else "one process without torchrun"


def _resume_rng(resume: Mapping[str, Any], d: distributed.Dist, device: torch.device) -> None:
    """Restore this rank's generators from ``last.pt`` (exact with the launch that wrote it)."""
    was = (bool(resume.get("distributed", False)), int(resume.get("world_size", 1)))
    if was != (d.enabled, d.world_size):
        log.warning("%s was written by %s and this run is %s: it continues from there, but not exactly "
                    "as the uninterrupted run (the sample order, dropout and BatchNorm statistics depend "
                    "on the launch)", resume["path"], _launch(*was), _launch(d.enabled, d.world_size))
    states = resume.get("rng_ranks")
    if d.enabled and states is not None and d.rank < len(states):
        _set_rng_state(states[d.rank], device)
    elif d.is_main:
        _set_rng_state(resume["rng"], device if d.enabled else None)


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


_PATH_FIELDS = ("root", "init_from", "pretrained")  # settings that may name a file or folder


def _same_setting(name: str, old: Any, new: Any) -> bool:
    """Whether a stored setting and this run's agree; a path agrees with another spelling of the
    same existing file or folder (relative or absolute, through a symbolic link)."""
    if old == new:
        return True
    if name in _PATH_FIELDS and isinstance(old, str) and isinstance(new, str) and old and new:
        try:
            return os.path.samefile(old, new)
        except OSError:  # one of them does not exist (any more)
            return False
    return False


def _start_run(out: Path, cfg: TrainConfig, overwrite: bool) -> dict[str, Any] | None:
    """Check the run folder; returns ``last.pt`` to resume from, or None for a fresh run.

    Nothing is deleted here: with ``overwrite`` the old run's files are deleted by
    :func:`_clear_run` just before the new run writes its first file, once every other input
    has been checked. Temporaries that a killed run left (:data:`_RUN_TMP`) do not count.
    """
    if out.exists() and not out.is_dir():
        raise TrainError(f"--out {out} exists and is not a folder")
    last = out / "last.pt"
    if overwrite:
        return None
    if last.exists():
        try:
            resume = read_checkpoint(last)
        except CheckpointError as e:
            raise TrainError(f"{e}; use --overwrite to start afresh") from None
        defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)
                    if f.default is not dataclasses.MISSING}
        old = {**defaults, **(resume.get("train_config") or {})}  # fields newer than the run: defaults
        mine = dataclasses.asdict(cfg)
        diff = [k for k in mine if k not in _RUNTIME_FIELDS and not _same_setting(k, old.get(k), mine[k])]
        if diff:
            shown = ", ".join(f"{k} {old.get(k)!r} -> {mine[k]!r}" for k in diff)
            raise TrainError(f"{out} holds a run with other settings ({shown}); use another --out or --overwrite")
        return resume
    if out.exists() and _run_names(out):
        if _first_epoch_leftovers(out, cfg):
            log.info("%s holds the files of this run's first epoch but no last.pt (stopped while writing "
                     "it): starting the run again", out)
            return None
        raise TrainError(f"--out {out} is not empty and holds no run; use another folder or --overwrite")
    return None


def _run_names(out: Path) -> set[str]:
    """The names in the run folder ``out``, less the temporaries of a run's writes."""
    return {p.name for p in out.iterdir() if not (_RUN_TMP.fullmatch(p.name) and p.is_file())}


def _remove_stale_temporaries(out: Path) -> None:
    """Delete the temporaries that a killed run left in ``out`` (a checkpoint's can be hundreds of
    MB): files named as :data:`_RUN_TMP`, of a process that is no longer running."""
    if not out.is_dir():
        return
    for p in out.iterdir():
        m = _RUN_TMP.fullmatch(p.name)
        if m is None or p.is_symlink() or not p.is_file():
            continue
        pid = int(m.group(2))
        if pid != os.getpid():
            try:
                os.kill(pid, 0)
                continue  # a live process: another run writing here; leave its file alone
            except ProcessLookupError:
                pass
            except (PermissionError, OverflowError, OSError):
                continue
        p.unlink(missing_ok=True)
        log.info("removed %s, left by a stopped run", p)


def _clear_run(out: Path) -> None:
    """``--overwrite``: delete the old run's files (never anything else in ``out``)."""
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
    for snap in out.glob("epoch[0-9][0-9][0-9].pt") if out.is_dir() else ():
        snap.unlink()
    board = out / TENSORBOARD_DIR
    if board.is_dir() and not board.is_symlink():
        shutil.rmtree(board)


def _first_epoch_leftovers(out: Path, cfg: TrainConfig) -> bool:
    """Whether ``out`` holds only what this very run writes before its first ``last.pt`` (a
    stop after epoch 1's ``model.pt`` or ``epoch001.pt`` and before its ``last.pt``): run files
    only, every checkpoint of them of epoch 1 with the same settings. Temporaries do not count.
    Anything else is not this run's and is never replaced."""
    names = _run_names(out)
    checkpoints = names & {"model.pt", "epoch001.pt"}
    if not checkpoints or not names <= {*RUN_FILES, "epoch001.pt", TENSORBOARD_DIR} or "last.pt" in names:
        return False
    mine = dataclasses.asdict(cfg)
    for name in checkpoints:
        try:
            ck = read_checkpoint(out / name)
        except CheckpointError:
            return False
        old = dict(ck.get("train_config") or {})
        if int(ck.get("epoch", 0)) != 1 or not all(old.get(k) == v for k, v in mine.items()
                                                   if k not in _RUNTIME_FIELDS):
            return False
    return True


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
    d, device = distributed.setup(parse_device(cfg.device))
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
        _remove_stale_temporaries(out)
    # Rank 0 alone deletes the files of --overwrite (just before its first write); every rank reads
    # the run folder.
    resume = _start_run(out, cfg, overwrite) if (d.is_main or not overwrite) else None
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
        _seed_rank(cfg.seed, d.rank)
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
        _resume_rng(resume, d, device)
        log.info("resuming %s after epoch %d", out, start)
    if d.is_main:
        out.mkdir(parents=True, exist_ok=True)
    if history and d.is_main:  # a kill after last.pt and before the log files: bring them up to date
        _write_log(out, history)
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
        rng = _rng_state(device if d.enabled else None)
        rngs = distributed.all_gather(d, rng)  # every rank's generators, for an exact resume
        if clear:  # --overwrite: the old run goes only now, everything checked and an epoch trained
            _clear_run(out)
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
            _write_log(out, history)
            if cfg.keep == "last" and (out / "model.pt").is_file():  # of an earlier --keep: not this run's best
                (out / "model.pt").unlink()
                log.info("removed %s/model.pt (--keep last keeps last.pt only)", out)
            if cfg.log == "tensorboard":
                if board is None:
                    board = _tensorboard(out)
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


def _tensorboard(out: Path) -> Any:
    """A ``torch.utils.tensorboard.SummaryWriter`` on ``out/tensorboard`` (one scalar per metrics.csv
    column and epoch, named ``train/loss``, ``val/dist_3d``, ...)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as e:  # (checked in resolve; a broken install still gets one line)
        raise TrainError(f"--log tensorboard needs the tensorboard package ({e}): {TENSORBOARD_INSTALL}") from None
    return SummaryWriter(log_dir=str(out / TENSORBOARD_DIR))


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
    for ax, k in zip(axes[0], panels, strict=False):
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


__all__ = ["PRESETS", "STAGES", "VARIANTS", "CheckpointError", "Preset", "TrainConfig", "TrainError",
           "build_model", "data_config_for", "gaze_loss", "losses", "plot_curves", "resolve", "train"]
