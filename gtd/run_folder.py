"""A training run's folder: resuming or refusing it (:func:`start_run`), ``--overwrite``
(:func:`clear_run`), the temporaries a killed run left, the logs (``metrics.csv``,
``curves.png``, TensorBoard) and the generators' states that make a resume exact."""

from __future__ import annotations

import ast
import dataclasses
import logging
import os
import random
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gfie.atomic import atomic_open, write_csv
from gtd import distributed
from gtd.checkpoint import CheckpointError, read_checkpoint
from gtd.train_config import (
    RUN_FILES,
    RUN_TMP,
    RUNTIME_FIELDS,
    TENSORBOARD_DIR,
    TENSORBOARD_INSTALL,
    TrainConfig,
    TrainError,
)

log = logging.getLogger(__name__)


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


def start_run(out: Path, cfg: TrainConfig, overwrite: bool) -> dict[str, Any] | None:
    """Check the run folder; returns ``last.pt`` to resume from, or None for a fresh run.

    Nothing is deleted here: with ``overwrite`` the old run's files are deleted by
    :func:`clear_run` just before the new run writes its first file, once every other input
    has been checked. Temporaries that a killed run left (:data:`RUN_TMP`) do not count.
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
        diff = [k for k in mine if k not in RUNTIME_FIELDS and not _same_setting(k, old.get(k), mine[k])]
        if diff:
            shown = ", ".join(f"{k} {old.get(k)!r} -> {mine[k]!r}" for k in diff)
            raise TrainError(f"{out} holds a run with other settings ({shown}); use another --out or --overwrite")
        return resume
    if out.exists() and run_names(out):
        if first_epoch_leftovers(out, cfg):
            log.info("%s holds the files of this run's first epoch but no last.pt (stopped while writing "
                     "it): starting the run again", out)
            return None
        raise TrainError(f"--out {out} is not empty and holds no run; use another folder or --overwrite")
    return None


def run_names(out: Path) -> set[str]:
    """The names in the run folder ``out``, less the temporaries of a run's writes."""
    return {p.name for p in out.iterdir() if not (RUN_TMP.fullmatch(p.name) and p.is_file())}


def remove_stale_temporaries(out: Path) -> None:
    """Delete the temporaries that a killed run left in ``out`` (a checkpoint's can be hundreds of
    MB): files named as :data:`RUN_TMP`, of a process that is no longer running."""
    if not out.is_dir():
        return
    for p in out.iterdir():
        m = RUN_TMP.fullmatch(p.name)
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


def clear_run(out: Path) -> None:
    """``--overwrite``: delete the old run's files (never anything else in ``out``)."""
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
    for snap in out.glob("epoch[0-9][0-9][0-9].pt") if out.is_dir() else ():
        snap.unlink()
    board = out / TENSORBOARD_DIR
    if board.is_dir() and not board.is_symlink():
        shutil.rmtree(board)


def first_epoch_leftovers(out: Path, cfg: TrainConfig) -> bool:
    """Whether ``out`` holds only what this very run writes before its first ``last.pt`` (a
    stop after epoch 1's ``model.pt`` or ``epoch001.pt`` and before its ``last.pt``): run files
    only, every checkpoint of them of epoch 1 with the same settings. Temporaries do not count.
    Anything else is not this run's and is never replaced."""
    names = run_names(out)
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
                                                   if k not in RUNTIME_FIELDS):
            return False
    return True


def open_tensorboard(out: Path) -> Any:
    """A ``torch.utils.tensorboard.SummaryWriter`` on ``out/tensorboard`` (one scalar per metrics.csv
    column and epoch, named ``train/loss``, ``val/dist_3d``, ...)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as e:  # (checked in resolve; a broken install still gets one line)
        raise TrainError(f"--log tensorboard needs the tensorboard package ({e}): {TENSORBOARD_INSTALL}") from None
    return SummaryWriter(log_dir=str(out / TENSORBOARD_DIR))


def write_log(out: Path, history: list[dict[str, Any]]) -> None:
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


def rng_state(device: torch.device | None = None) -> dict[str, Any]:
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


def set_rng_state(state: Mapping[str, Any], device: torch.device | None = None) -> None:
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


def seed_rank(seed: int, rank: int) -> None:
    """Seed the global generators of data-parallel rank ``rank`` (its own dropout masks)."""
    ss = np.random.SeedSequence(seed, spawn_key=(RANK_STREAM, rank))
    s32 = int(ss.generate_state(1, dtype=np.uint32)[0])
    torch.manual_seed(s32)
    np.random.seed(s32)
    random.seed(s32)


def _launch(is_distributed: bool, world_size: int) -> str:
    return f"{world_size} torchrun process(es)" if is_distributed else "one process without torchrun"


def resume_rng(resume: Mapping[str, Any], d: distributed.Dist, device: torch.device) -> None:
    """Restore this rank's generators from ``last.pt`` (exact with the launch that wrote it)."""
    was = (bool(resume.get("distributed", False)), int(resume.get("world_size", 1)))
    if was != (d.enabled, d.world_size):
        log.warning("%s was written by %s and this run is %s: it continues from there, but not exactly "
                    "as the uninterrupted run (the sample order, dropout and BatchNorm statistics depend "
                    "on the launch)", resume["path"], _launch(*was), _launch(d.enabled, d.world_size))
    states = resume.get("rng_ranks")
    if d.enabled and states is not None and d.rank < len(states):
        set_rng_state(states[d.rank], device)
    elif d.is_main:
        set_rng_state(resume["rng"], device if d.enabled else None)
