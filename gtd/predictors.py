"""The one ``--predictor SPEC`` grammar and resolver of gtd's commands (evaluate, visualize, predict).

SPEC is one of:

- ``RUN/model.pt`` (or ``RUN``): a checkpoint; its heatmap and gaze.
- ``cone:RUN/model.pt``: a checkpoint's gaze with its field-of-view cone as the heatmap.
- a reference predictor of :data:`gtd.evaluate.REFERENCES`: ``oracle``, ``center``, ``random``,
  ``cone``, ``kp-mlp``, ``kp-mlp-3d`` (see :mod:`gtd.evaluate`).

:func:`parse_predictor` reads the text; :func:`load_predictor` reads the checkpoint and refuses
what the command cannot use (``need``), in one line; :meth:`Predictor.datasets` and
:meth:`Predictor.evaluate` run it with GFIE's protocol.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from gtd.data import DataConfig, GFIEDataset
from gtd.evaluate import KP_MLPS, REFERENCES, SampleHook, evaluate_baseline, evaluate_model

CONE_PREFIX = "cone:"
PREDICTOR_METAVAR = "SPEC"
PREDICTOR_HELP = ("RUN/model.pt (or RUN); a reference: oracle, center, random, cone (the true gaze's "
                  "field-of-view cone as the heatmap), kp-mlp (an MLP on the 2D key points, fitted on the "
                  "training split, with its cone), kp-mlp-3d (the same MLP on the gaze module's pose inputs: "
                  "2D key points, 3D joints, eye ray); or cone:RUN/model.pt (a model's gaze with its cone "
                  "instead of its heatmap)")
# what a command needs of its predictor: scores (any), figures (a heatmap and a 3D target per
# sample), pipeline (a checkpoint of the whole pipeline, run as it is: predict)
NEEDS = ("scores", "figures", "pipeline")


class PredictorError(ValueError):
    """A ``--predictor`` that the command cannot use (one line)."""


@dataclass(frozen=True)
class PredictorSpec:
    """A parsed ``--predictor``: a reference's name, or a checkpoint path and its heatmap."""

    text: str
    reference: str | None = None  # a name of gtd.evaluate.REFERENCES
    checkpoint: str | None = None  # RUN/model.pt or RUN
    heatmap: str = "model"  # "model": the checkpoint's own; "cone": its gaze's cone (cone:RUN)


def parse_predictor(text: str) -> PredictorSpec:
    """``--predictor`` text -> :class:`PredictorSpec` (no file is read)."""
    text = str(text)
    if not text.strip():
        raise PredictorError("--predictor is empty: give RUN/model.pt, cone:RUN/model.pt or a reference "
                             f"({', '.join(REFERENCES)})")
    if text in REFERENCES:
        return PredictorSpec(text, reference=text)
    if text.startswith(CONE_PREFIX):
        path = text[len(CONE_PREFIX):]
        if not path:
            raise PredictorError(f"--predictor {text}: give the checkpoint after 'cone:' (cone:RUN/model.pt)")
        return PredictorSpec(text, checkpoint=path, heatmap="cone")
    return PredictorSpec(text, checkpoint=text)


@dataclass
class Predictor:
    """A resolved ``--predictor``: its spec and, for a checkpoint, the checkpoint and its model."""

    spec: PredictorSpec
    ckpt: dict[str, Any] | None = None
    model: torch.nn.Module | None = None

    @property
    def kind(self) -> str:
        """The checkpoint's kind ("full" or "gaze"), or "reference"."""
        return self.ckpt["kind"] if self.ckpt is not None else "reference"

    def info(self) -> dict[str, Any]:
        """What a summary or a manifest records of the predictor."""
        if self.ckpt is None:
            return {"predictor": self.spec.reference}
        prefix = CONE_PREFIX if self.spec.heatmap == "cone" else ""
        return {"predictor": prefix + self.ckpt["path"], "model": self.ckpt.get("model_name"),
                "kind": self.ckpt["kind"], "epoch": self.ckpt.get("epoch")}

    def data_config(self) -> DataConfig:
        """What the predictor reads of a sample: a checkpoint's data configuration; a reference
        reads no head crop, and key points only for the key-point MLPs."""
        if self.ckpt is not None:
            from gtd.checkpoint import data_config_of

            return data_config_of(self.ckpt)
        kp = "detected" if self.spec.reference in KP_MLPS else None
        return DataConfig(keypoints=kp, head_crop_size=None)

    def datasets(self, root: str, split: str, preflight: bool = False,
                 progress: bool = True) -> tuple[GFIEDataset, GFIEDataset | None]:
        """(the split to score, the training split a key-point MLP is fitted on, else None);
        ``preflight``: check every file first (:meth:`GFIEDataset.preflight`)."""
        cfg = self.data_config()
        ds = GFIEDataset(root, split, cfg, train=False)
        train_ds = GFIEDataset(root, "train", cfg, train=False) if self.spec.reference in KP_MLPS else None
        if preflight:
            for d in (ds, train_ds):
                if d is not None:
                    d.preflight(progress=progress)
        return ds, train_ds

    def evaluate(self, ds: GFIEDataset, train_ds: GFIEDataset | None = None, *, seed: int = 0,
                 max_samples: int = 0, batch_size: int = 32, num_workers: int = 0,
                 device: torch.device | str = "cpu", progress: bool = True,
                 on_sample: SampleHook | None = None) -> list[dict[str, Any]]:
        """Per-sample metric rows (:func:`gtd.evaluate.evaluate_baseline` / ``evaluate_model``)."""
        if self.model is None:
            return evaluate_baseline(self.spec.reference, ds, seed=seed, max_samples=max_samples,
                                     progress=progress, train_ds=train_ds, on_sample=on_sample)
        self.model.to(device)
        return evaluate_model(self.model, ds, self.kind, batch_size=batch_size, num_workers=num_workers,
                              max_samples=max_samples, progress=progress, device=device,
                              heatmap=self.spec.heatmap, on_sample=on_sample)


def check_predictor(text: str | PredictorSpec, need: str = "scores") -> PredictorSpec:
    """Parse a ``--predictor`` and refuse, reading no file, what a command that needs ``need``
    (:data:`NEEDS`) cannot use: ``pipeline`` takes a checkpoint only, with its own heatmap."""
    if need not in NEEDS:
        raise ValueError(f"need must be one of {NEEDS}, got {need!r}")
    spec = text if isinstance(text, PredictorSpec) else parse_predictor(text)
    if need == "pipeline" and spec.checkpoint is None:
        raise PredictorError(f"--predictor {spec.text} is a reference predictor: this command runs a trained "
                             "pipeline; give RUN/model.pt (or RUN) of one")
    if need == "pipeline" and spec.heatmap == "cone":
        raise PredictorError(f"--predictor {spec.text}: this command runs a trained pipeline with its own "
                             "heatmap; give RUN/model.pt without 'cone:'")
    return spec


def load_predictor(text: str | PredictorSpec, need: str = "scores") -> Predictor:
    """Resolve a ``--predictor``: read its checkpoint and build its model (on the CPU).

    need: ``scores`` (evaluate: any), ``figures`` (visualize: a heatmap and a 3D target per
    sample, so not a gaze-stage checkpoint without ``cone:``), ``pipeline`` (predict: a
    checkpoint, run with its own heatmap).

    Raises:
        PredictorError: the command cannot use this predictor (one line saying what it needs).
        CheckpointError: not a readable checkpoint.
    """
    from gtd.checkpoint import model_from_checkpoint, read_checkpoint

    spec = check_predictor(text, need)
    if spec.checkpoint is None:
        return Predictor(spec)
    ckpt = read_checkpoint(spec.checkpoint)
    if need == "figures" and ckpt["kind"] != "full" and spec.heatmap == "model":
        raise PredictorError(f"{ckpt['path']} is a {ckpt['kind']!r}-stage checkpoint: it predicts no heatmap or "
                             f"3D target to draw; give a full pipeline checkpoint, or cone:{spec.checkpoint} "
                             "(its gaze with its cone), or use 'evaluate' for its gaze angle")
    return Predictor(spec, ckpt, model_from_checkpoint(ckpt))
