"""Checkpoints that carry everything needed to rebuild their model (nanoGPT's idea).

A checkpoint is a plain dict saved with :func:`torch.save` and read back with
``torch.load(weights_only=True)`` (no arbitrary code runs when a file is opened):

- ``format``: ``"gtd-checkpoint"``, ``version``: 1
- ``kind``: ``"gaze"`` (a gaze module alone) or ``"full"`` (the whole pipeline)
- ``model_name``: the registry preset it was created from (information only)
- ``model_config``: ``dataclasses.asdict(model.config)``; rebuilt by
  :func:`gtd.models.build_from_config` (no weights are fetched when rebuilding)
- ``data_config``: ``dataclasses.asdict`` of the :class:`gtd.data.DataConfig` it was trained with
- ``train_config``: ``dataclasses.asdict`` of the :class:`gtd.train.TrainConfig`
- ``state_dict``; ``optimizer`` (optional); ``epoch`` (epochs completed); ``history``
  (one dict of metrics per epoch); ``best`` (best validation score so far)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from gfie.atomic import atomic_open

FORMAT = "gtd-checkpoint"
VERSION = 1
# The largest whole number a checkpoint's model or data configuration may hold (image sides,
# heatmap sides, channels, widths, heads: a few hundred to 2048 in every preset). A size read
# from a file allocates memory: one beyond this is refused before anything is built.
MAX_CONFIG_INT = 8192


class CheckpointError(ValueError):
    """A file that is not a readable gtd checkpoint (the message says what is wrong)."""


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> None:
    """Write ``payload`` atomically and durably (:func:`gfie.atomic.atomic_open`): a kill or a
    failed save leaves the previous file (or none) and no temporary file.

    Raises:
        OSError: the file cannot be written (e.g. a full disk), naming the path.
    """
    try:
        with atomic_open(path, durable=True) as f:
            torch.save({"format": FORMAT, "version": VERSION, **payload}, f)
    except RuntimeError as e:  # torch's zip writer hides the OSError (a full disk) behind its own error
        cause = e.__context__ or e.__cause__
        if isinstance(cause, OSError):
            raise OSError(cause.errno, f"cannot write checkpoint {path}: {cause.strerror}") from e
        raise


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate a checkpoint safely (``weights_only=True``).

    Raises:
        CheckpointError: missing file, not a torch file, unsafe content, or not a gtd checkpoint.
    """
    p = Path(path)
    if p.is_dir():  # a run folder: its best weights, else (a run with --keep last) its last
        p = p / "model.pt" if (p / "model.pt").exists() or not (p / "last.pt").exists() else p / "last.pt"
    if not p.is_file():
        raise CheckpointError(f"checkpoint {p} does not exist (give RUN/model.pt or the RUN folder)")
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many kinds: UnpicklingError, RuntimeError, EOFError...
        lines = [ln.strip() for ln in str(e).strip().splitlines() if ln.strip()] or [type(e).__name__]
        why = next((ln for ln in lines if ln.startswith("WeightsUnpickler error")), lines[0])
        raise CheckpointError(f"cannot read checkpoint {p} safely (weights_only): {why}") from e
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{p} is not a gtd checkpoint (no format tag {FORMAT!r})")
    if ckpt.get("version") != VERSION:
        raise CheckpointError(f"{p} has checkpoint version {ckpt.get('version')}, this gtd reads {VERSION}")
    for key in ("kind", "model_config", "state_dict", "data_config"):
        if key not in ckpt:
            raise CheckpointError(f"checkpoint {p} lacks {key!r}")
    for key in ("model_config", "data_config", "state_dict"):
        if not isinstance(ckpt[key], dict):
            raise CheckpointError(f"checkpoint {p}: {key} must be a dict, got {type(ckpt[key]).__name__}")
        if key != "state_dict":
            _check_sizes(ckpt[key], f"checkpoint {p}: {key}")
    if not all(isinstance(v, torch.Tensor) for v in ckpt["state_dict"].values()):
        raise CheckpointError(f"checkpoint {p}: state_dict must map names to tensors")
    ckpt["path"] = str(p)
    return ckpt


def _check_sizes(config: Any, where: str, depth: int = 0) -> None:
    """Every whole number of a (nested) configuration is at most :data:`MAX_CONFIG_INT`.

    Raises:
        CheckpointError: naming the field and its value.
    """
    if depth > 8:
        raise CheckpointError(f"{where} is nested too deep")
    items = config.items() if isinstance(config, dict) else enumerate(config) if isinstance(
        config, (list, tuple)) else ()
    for k, v in items:
        if isinstance(v, (dict, list, tuple)):
            _check_sizes(v, f"{where}.{k}", depth + 1)
        elif isinstance(v, int) and not isinstance(v, bool) and abs(v) > MAX_CONFIG_INT:
            raise CheckpointError(f"{where}.{k} is {v}, more than the {MAX_CONFIG_INT} a size may be "
                                  "(a damaged or crafted file)")


def model_from_checkpoint(ckpt: dict[str, Any]) -> nn.Module:
    """Rebuild the model of a checkpoint read by :func:`read_checkpoint` and load its weights."""
    from gtd.models import build_from_config

    try:
        # first without memory (the meta device): its weights' shapes must be the file's, whose
        # tensors are real, before a model of the configuration's sizes is allocated
        with torch.device("meta"):
            probe = build_from_config(ckpt["model_config"], load_pretrained=False)
        state = ckpt["state_dict"]
        for name, want in probe.state_dict().items():
            got = state.get(name)
            if got is None:
                raise ValueError(f"the file has no weights {name!r}")
            if tuple(got.shape) != tuple(want.shape):
                raise ValueError(f"{name} is {tuple(got.shape)} in the file, the configuration makes it "
                                 f"{tuple(want.shape)}")
        del probe
        model = build_from_config(ckpt["model_config"], load_pretrained=False)
        model.load_state_dict(state)
    except (ValueError, KeyError, TypeError, RuntimeError) as e:
        first = str(e).strip().splitlines()[0]
        raise CheckpointError(f"checkpoint {ckpt.get('path', '?')} does not rebuild: {first}") from e
    return model


def data_config_of(ckpt: dict[str, Any]):
    """The :class:`gtd.data.DataConfig` a checkpoint was trained with.

    Raises:
        CheckpointError: its data configuration has fields this version does not know, or bad values.
    """
    import dataclasses

    from gtd.data import DataConfig

    known = {f.name for f in dataclasses.fields(DataConfig)}
    unknown = sorted(set(ckpt["data_config"]) - known)
    if unknown:
        raise CheckpointError(f"checkpoint {ckpt.get('path', '?')} has data configuration field(s) {unknown} "
                              "that this version of gtd does not know; use the gtd version that wrote it")
    try:
        return DataConfig(**ckpt["data_config"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {ckpt.get('path', '?')}: bad data configuration: {e}") from None
