"""Training presets, in one table: which registered model each stage and gaze-module variant
builds, and the optimisation defaults. No torch here: the CLI reads its choices from this table.

``paper`` is the paper's configuration (Toaiari et al., Sec. 3.5, and GFIE's baseline for the
heatmap module), meant for a GPU; ``cpu`` is a recipe for a 2-core CPU whose every deviation
from the paper is a field of the models it names (see ``gtd.models.gaze`` and
``gtd.models.pipeline``) or of the preset here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

__all__ = ["BATCHNORM_MODES", "DEFAULT_KEYPOINTS", "DEFAULT_PRESET", "DEFAULT_VARIANT", "KEYPOINT_SOURCES",
           "PRESETS", "SCHEDULES", "STAGES", "VARIANTS", "Preset"]

STAGES = ("gaze", "full")
SCHEDULES = ("constant", "cosine")
KEYPOINT_SOURCES = ("detected", "exact")
# What BatchNorm layers normalise with while training: "batch", each process's own part of the batch
# (torch's default; one process: the whole batch); "sync", the global batch of a torchrun run on CUDA
# (torch.nn.SyncBatchNorm, which does not run on the CPU); "frozen", their running statistics, kept
# as they are (eval mode; their affine weights still train), the same on every process.
BATCHNORM_MODES = ("batch", "sync", "frozen")


@dataclass(frozen=True)
class Preset:
    """A named training configuration.

    models: gaze-module variant -> (gaze-stage model, full-stage model), registry names.
    epochs, batch_size: per stage. lr, weight_decay: Adam's. schedule: ``"constant"`` or
    ``"cosine"`` (linear warm-up over ``warmup`` of the steps, then cosine decay to 0).
    pretrained: backbone initialisation (``"imagenet"``, ``"none"`` or a ``.pth`` path).
    w_heat, w_gaze: the loss weights. description: one line for ``--help`` and the README.
    """

    description: str
    models: Mapping[str, tuple[str, str]]
    epochs: Mapping[str, int]
    batch_size: Mapping[str, int]
    lr: float
    weight_decay: float
    pretrained: str
    schedule: str = "constant"
    warmup: float = 0.0
    w_heat: float = 10000.0
    w_gaze: float = 10.0


PRESETS: dict[str, Preset] = {
    "paper": Preset(
        description="the paper's configuration, for a GPU: ResNet-50s at 224 px, ImageNet weights, "
                    "Adam lr = weight decay = 1e-4, batch 128 x 30 epochs (gaze), 32 x 50 (pipeline)",
        models={"posedepth": ("gaze_posedepth_r50", "gtd_posedepth_r50"),
                "posedepth_full": ("gaze_posedepth_r50_full", "gtd_posedepth_r50_full"),
                "headcrop": ("gaze_headcrop_r50", "gtd_headcrop_r50")},
        epochs={"gaze": 30, "full": 50}, batch_size={"gaze": 128, "full": 32},
        lr=1e-4, weight_decay=1e-4, pretrained="imagenet"),
    # The CPU recipe trains from random initialisation in minutes: a cosine schedule with a
    # larger peak learning rate than the paper's 1e-4 converges in that budget.
    "cpu": Preset(
        description="a 2-core CPU recipe: ResNet-18s at 96 px, random initialisation, cosine lr 5e-4",
        models={"posedepth": ("gaze_posedepth_r18_96", "gtd_posedepth_r18_96"),
                "posedepth_full": ("gaze_posedepth_r18_96_full", "gtd_posedepth_r18_96_full"),
                "headcrop": ("gaze_headcrop_r18_96", "gtd_headcrop_r18_96")},
        epochs={"gaze": 10, "full": 5}, batch_size={"gaze": 32, "full": 16},
        lr=5e-4, weight_decay=1e-4, pretrained="none", schedule="cosine", warmup=0.05),
}
VARIANTS = tuple(PRESETS["paper"].models)
DEFAULT_PRESET, DEFAULT_VARIANT, DEFAULT_KEYPOINTS = "cpu", "posedepth", "detected"


