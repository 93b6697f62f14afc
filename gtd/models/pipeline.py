"""The full 3D gaze-target pipeline: gaze module -> field-of-view maps -> heatmap.

``GazeTargetPipeline(gaze_module, heatmap_module)`` runs (paper, Fig. 2 a-c; GFIE):

1. the gaze module (:class:`~gtd.models.gaze.PoseDepthGaze` or
   :class:`~gtd.models.gaze.HeadCropGaze`) predicts a unit gaze vector ``g``;
2. :func:`gtd.geometry.fov_maps` turns the depth map, the eye position and ``g`` into
   ``[V, V^alpha]`` (differentiable in ``g``, so the heatmap loss also trains the gaze
   module end to end);
3. :class:`~gtd.models.heatmap.HeatmapEncoderDecoder` predicts the 2D heatmap from the
   scene image, the head mask and the FoV maps.

The 3D target retrieval (Fig. 2 d) is evaluation-only and lives in ``gtd.retrieval``; the
losses live with the training loop. For multi-stage training, load a trained standalone
gaze module into the pipeline with ``pipeline.gaze.load_state_dict(gaze_model.state_dict())``
(same preset family, e.g. ``gaze_posedepth_r50`` into ``gtd_posedepth_r50``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gtd.geometry import fov_maps
from gtd.models.gaze import (
    CPU_IMAGE_SIZE,
    HEADCROP_R18,
    HEADCROP_R50,
    POSEDEPTH_R18,
    POSEDEPTH_R50,
    HeadCropGaze,
    HeadCropGazeConfig,
    PoseDepthGaze,
    PoseDepthGazeConfig,
)
from gtd.models.heatmap import HeatmapEncoderDecoder, HeatmapEncoderDecoderConfig
from gtd.models.registry import (
    InputSpec,
    get_input,
    make_config,
    register_alias,
    register_arch,
    register_model,
)

__all__ = ["GazeTargetPipeline", "GazeTargetPipelineConfig"]

_GAZE_CONFIGS: dict[str, type] = {"PoseDepthGaze": PoseDepthGazeConfig, "HeadCropGaze": HeadCropGazeConfig}
_GAZE_CLASSES: dict[str, type[nn.Module]] = {"PoseDepthGaze": PoseDepthGaze, "HeadCropGaze": HeadCropGaze}
# Batch keys the pipeline itself reads, besides those of its gaze module.
_PIPELINE_INPUTS = ("image", "head_mask", "depth", "eye_xyz", "intrinsics", "full_size")
FOV_PRIORS = ("none", "add", "gate")


@dataclass(frozen=True)
class GazeTargetPipelineConfig:
    """Config of :class:`GazeTargetPipeline`.

    gaze: the gaze module's config (:class:`PoseDepthGazeConfig` or
        :class:`HeadCropGazeConfig`; a mapping with its ``arch`` key is converted).
    heatmap: the heatmap module's config (a mapping is converted). Its ``image_size`` is
        the S of the scene image, head mask and depth map; a pose + depth gaze module must
        have the same ``image_size`` since it reads the same depth map.
    fov_alpha: exponent of the sharpened FoV map ``V^alpha`` (3 in GFIE and the paper).
    fov_prior: how ``V^alpha``, area-resized to the heatmap size (``P``), enters the output
        ``H`` besides being an input of the encoder. ``"none"`` (the paper): ``H`` is the
        decoder's output ``D``. ``"add"``: ``H = D + P``, the decoder predicts a correction
        to the field of view. ``"gate"``: ``H = 2 P sigmoid(D)``, the decoder says which cells
        of the cone are where people look (objects, hands, surfaces) and the cone says
        which lie along the gaze: the product of the two factors of ``p(target | gaze,
        scene)``. Not in the paper. ``P`` is detached from the gaze either way (the FoV maps
        fed to the encoder are not): the heatmap loss must not turn the gaze away from every
        point to empty the prior. Booleans of older checkpoints read as "add" / "none".
    heatmap_trains_gaze: let the heatmap loss reach the gaze module through the FoV maps
        (the paper's end-to-end coupling, True in the paper presets). The CPU presets set it
        False (a stop-gradient: the gaze module learns from its cosine loss alone, in the same
        run): on the CPU recipe the 10000-weighted heatmap loss, reaching the gaze module
        through a heatmap encoder still far from trained, undid it (measured: a gaze module at
        22 deg was at 48 deg after one epoch of the full stage). ``gtd train --heatmap-grad
        on|off`` sets it per run.
    """

    arch: str = "GazeTargetPipeline"
    gaze: PoseDepthGazeConfig | HeadCropGazeConfig = field(default_factory=PoseDepthGazeConfig)
    heatmap: HeatmapEncoderDecoderConfig = field(default_factory=HeatmapEncoderDecoderConfig)
    fov_alpha: float = 3.0
    fov_prior: str = "none"
    heatmap_trains_gaze: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.fov_prior, bool):
            object.__setattr__(self, "fov_prior", "add" if self.fov_prior else "none")
        if self.fov_prior not in FOV_PRIORS:
            raise ValueError(f"fov_prior must be one of {FOV_PRIORS}, got {self.fov_prior!r}")
        if self.arch != "GazeTargetPipeline":
            raise ValueError(f"GazeTargetPipelineConfig.arch must be 'GazeTargetPipeline', got {self.arch!r}")
        if isinstance(self.gaze, Mapping):
            arch = self.gaze.get("arch")
            if arch not in _GAZE_CONFIGS:
                raise ValueError(f"gaze config has arch {arch!r}; expected one of {sorted(_GAZE_CONFIGS)}")
            object.__setattr__(self, "gaze", make_config(_GAZE_CONFIGS[arch], {}, self.gaze))
        if isinstance(self.heatmap, Mapping):
            object.__setattr__(self, "heatmap", make_config(HeatmapEncoderDecoderConfig, {}, self.heatmap))
        if not isinstance(self.gaze, tuple(_GAZE_CONFIGS.values())):
            raise TypeError(f"gaze must be a gaze module config, got {type(self.gaze).__name__}")
        if not isinstance(self.heatmap, HeatmapEncoderDecoderConfig):
            raise TypeError(
                f"heatmap must be a HeatmapEncoderDecoderConfig, got {type(self.heatmap).__name__}")
        gaze_size = getattr(self.gaze, "image_size", None)
        if gaze_size is not None and gaze_size != self.heatmap.image_size:
            raise ValueError(
                f"the gaze module reads {gaze_size}x{gaze_size} depth maps but the heatmap module "
                f"{self.heatmap.image_size}x{self.heatmap.image_size} images: both read the same "
                "batch, set one image_size for both")
        if not self.fov_alpha >= 1.0:
            raise ValueError(f"fov_alpha must be >= 1, got {self.fov_alpha}")


@register_arch
class GazeTargetPipeline(nn.Module):
    """Gaze module -> FoV maps -> heatmap (see the module docstring).

    Args:
        gaze_module: a :class:`PoseDepthGaze` or :class:`HeadCropGaze`.
        heatmap_module: a :class:`HeatmapEncoderDecoder`.
        fov_alpha: exponent of ``V^alpha``.
        fov_prior: add the resized ``V^alpha`` to the heatmap (see the config).
        heatmap_trains_gaze: let the heatmap loss reach the gaze module (see the config).

    Raises:
        TypeError: modules of the wrong kind.
        ValueError: modules of inconsistent image sizes.
    """

    config_cls = GazeTargetPipelineConfig

    def __init__(self, gaze_module: nn.Module, heatmap_module: HeatmapEncoderDecoder,
                 *, fov_alpha: float = 3.0, fov_prior: str = "none",
                 heatmap_trains_gaze: bool = True) -> None:
        super().__init__()
        if not isinstance(gaze_module, tuple(_GAZE_CLASSES.values())):
            raise TypeError(f"gaze_module must be one of {sorted(_GAZE_CLASSES)}, "
                             f"got {type(gaze_module).__name__}")
        if not isinstance(heatmap_module, HeatmapEncoderDecoder):
            raise TypeError(
                f"heatmap_module must be a HeatmapEncoderDecoder, got {type(heatmap_module).__name__}")
        self.config = GazeTargetPipelineConfig(
            gaze=gaze_module.config, heatmap=heatmap_module.config, fov_alpha=fov_alpha,
            fov_prior=fov_prior, heatmap_trains_gaze=heatmap_trains_gaze)
        self.gaze = gaze_module
        self.heatmap = heatmap_module

    @classmethod
    def from_config(cls, config: GazeTargetPipelineConfig, *,
                    load_pretrained: bool = True) -> GazeTargetPipeline:
        """Build both modules from ``config`` (backbones initialised as it says when ``load_pretrained``)."""
        gaze = _GAZE_CLASSES[config.gaze.arch](config.gaze, load_pretrained=load_pretrained)
        heatmap = HeatmapEncoderDecoder(config.heatmap, load_pretrained=load_pretrained)
        return cls(gaze, heatmap, fov_alpha=config.fov_alpha, fov_prior=config.fov_prior,
                   heatmap_trains_gaze=config.heatmap_trains_gaze)

    @property
    def inputs(self) -> tuple[str, ...]:
        """Batch keys read by :meth:`forward` (plus "gaze_vec" with ``oracle_gaze=True``)."""
        return tuple(dict.fromkeys((*self.gaze.inputs, *_PIPELINE_INPUTS)))

    @property
    def input_spec(self) -> InputSpec:
        gaze_spec = self.gaze.input_spec
        return InputSpec(inputs=self.inputs, image_size=self.config.heatmap.image_size,
                         head_crop_size=gaze_spec.head_crop_size,
                         heatmap_size=self.config.heatmap.heatmap_size, joints=gaze_spec.joints)

    def forward(self, batch: Mapping[str, Tensor], *, oracle_gaze: bool = False) -> dict[str, Tensor]:
        """Run the pipeline on a batch.

        Args:
            batch: the gaze module's inputs plus "image" (B, 3, S, S) ImageNet-normalised,
                "head_mask" (B, 1, S, S) {0, 1}, "depth" (B, 1, S, S) metres (0 = invalid),
                "eye_xyz" (B, 3) metres, "intrinsics" (B, 4) ``[fx, fy, cx, cy]`` and
                "full_size" (B, 2) ``[W, H]`` of the full-resolution image; with
                ``oracle_gaze`` also "gaze_vec" (B, 3) unit.
            oracle_gaze: compute the FoV maps from the ground-truth "gaze_vec" instead of
                the prediction (oracle / teacher-forcing ablation; the heatmap loss then
                does not reach the gaze module). The predicted gaze is returned either way.

        Returns:
            "gaze": (B, 3) float32 predicted unit gaze; "heatmap": (B, 1, Hm, Hm) float32
            (target: a Gaussian peaking at 1); "fov": (B, 2, S, S) float32 ``[V, V^alpha]``
            as fed to the heatmap module.
        """
        name, s = type(self).__name__, self.config.heatmap.image_size
        image = get_input(batch, "image", (None, 3, s, s), name)
        b = image.shape[0]
        head_mask = get_input(batch, "head_mask", (b, 1, s, s), name)
        depth = get_input(batch, "depth", (b, 1, s, s), name)
        eye = get_input(batch, "eye_xyz", (b, 3), name)
        intrinsics = get_input(batch, "intrinsics", (b, 4), name)
        full_size = get_input(batch, "full_size", (b, 2), name)
        gaze = self.gaze(batch)["gaze"]  # (B, 3)
        if gaze.shape[0] != b:
            raise ValueError(f"{name}: the gaze module's inputs have batch size {gaze.shape[0]}, "
                             f"the image {b}")
        fov_gaze = get_input(batch, "gaze_vec", (b, 3), name) if oracle_gaze else gaze
        if not self.config.heatmap_trains_gaze:
            fov_gaze = fov_gaze.detach()
        fov = fov_maps(depth, eye, fov_gaze, intrinsics, full_size,
                       alpha=self.config.fov_alpha)  # (B, 2, S, S)
        heatmap = self.heatmap(image, head_mask, fov)  # (B, 1, Hm, Hm)
        if self.config.fov_prior != "none":
            # detached: the heatmap loss must not turn the gaze away from every point to
            # empty the prior (the FoV maps fed to the encoder keep their gradient)
            prior = F.interpolate(fov[:, 1:2].detach(), size=heatmap.shape[-2:], mode="area")
            heatmap = heatmap + prior if self.config.fov_prior == "add" else 2.0 * prior * torch.sigmoid(heatmap)
        return {"gaze": gaze, "heatmap": heatmap, "fov": fov}


def pipeline_config(
    gaze_config_cls: type,
    gaze_defaults: Mapping[str, Any],
    heatmap_defaults: Mapping[str, Any],
    overrides: Mapping[str, Any],
) -> GazeTargetPipelineConfig:
    """The config of a pipeline preset with ``overrides`` applied.

    ``overrides`` may hold the pipeline's own fields (``arch``, ``fov_alpha``), nested
    ``gaze`` / ``heatmap`` mappings of sub-config fields (applied last, as
    ``dataclasses.asdict(config)`` gives them), and flat sub-config fields, each applied
    to every sub-config that has it (``pretrained="none"`` and ``image_size=128`` reach
    both modules; ``heatmap_size`` the heatmap module; ``joints`` the gaze module).

    Raises:
        ValueError: a key that no config has, or invalid values.
    """
    over = dict(overrides)
    gaze_nested = dict(over.pop("gaze", None) or {})
    heat_nested = dict(over.pop("heatmap", None) or {})
    top = {k: over.pop(k) for k in ("arch", "fov_alpha", "fov_prior", "heatmap_trains_gaze") if k in over}
    gaze_fields = {f.name for f in dataclasses.fields(gaze_config_cls)} - {"arch"}
    heat_fields = {f.name for f in dataclasses.fields(HeatmapEncoderDecoderConfig)} - {"arch"}
    unknown = sorted(k for k in over if k not in gaze_fields | heat_fields)
    if unknown:
        raise ValueError(
            f"unknown pipeline override(s) {unknown}; valid: arch, fov_alpha, fov_prior, gaze={{...}}, "
            f"heatmap={{...}}, "
            f"and the fields of {gaze_config_cls.__name__} {sorted(gaze_fields)} or of "
            f"HeatmapEncoderDecoderConfig {sorted(heat_fields)}")
    gaze_flat = {k: v for k, v in over.items() if k in gaze_fields}
    heat_flat = {k: v for k, v in over.items() if k in heat_fields}
    gaze_cfg = make_config(gaze_config_cls, {**gaze_defaults, **gaze_flat}, gaze_nested)
    heat_cfg = make_config(HeatmapEncoderDecoderConfig, {**heatmap_defaults, **heat_flat}, heat_nested)
    return make_config(GazeTargetPipelineConfig, {}, {"gaze": gaze_cfg, "heatmap": heat_cfg, **top})


# ---------------------------------------------------------------------------------------------
# Presets, named after what they are. The paper's: ResNet-50s at 224 px, GFIE's decoder,
# a 64x64 heatmap, no prior, end-to-end coupling. The CPU recipe's: ResNet-18s at 96 px, the
# feature-pyramid decoder (a 3x3 last feature map cannot localise anything with GFIE's
# decoder), the protocol's 64x64 heatmap, and the FoV cone as a gate on the output
# (fov_prior="gate", see GazeTargetPipelineConfig): every deviation is a config field.

HEATMAP_R50: dict[str, Any] = {"backbone": "resnet50", "image_size": 224, "heatmap_size": 64}
HEATMAP_R18: dict[str, Any] = {"backbone": "resnet18", "image_size": CPU_IMAGE_SIZE, "heatmap_size": 64,
                               "decoder": "fpn"}
CPU_PIPELINE: dict[str, Any] = {"fov_prior": "gate", "heatmap_trains_gaze": False}


def _build(gaze_cls: type, gaze_defaults: Mapping[str, Any], heatmap_defaults: Mapping[str, Any],
           overrides: Mapping[str, Any]) -> GazeTargetPipeline:
    config = pipeline_config(gaze_cls, gaze_defaults, heatmap_defaults, overrides)
    return GazeTargetPipeline.from_config(config)


@register_model
def gtd_posedepth_r50(**overrides: Any) -> GazeTargetPipeline:
    """The paper's pipeline: pose + depth gaze (ResNet-50, 13 joints) + ResNet-50 heatmap;
    S = 224 (image, head mask, depth), heatmap 64x64."""
    return _build(PoseDepthGazeConfig, POSEDEPTH_R50, HEATMAP_R50, overrides)


@register_model
def gtd_posedepth_r50_full(**overrides: Any) -> GazeTargetPipeline:
    """:func:`gtd_posedepth_r50` with all 17 COCO joints (the paper's ablation)."""
    return _build(PoseDepthGazeConfig, {**POSEDEPTH_R50, "joints": "full"}, HEATMAP_R50, overrides)


@register_model
def gtd_headcrop_r50(**overrides: Any) -> GazeTargetPipeline:
    """GFIE's baseline pipeline: head-crop gaze (ResNet-50, 224x224 crop) + ResNet-50 heatmap;
    S = 224, heatmap 64x64."""
    return _build(HeadCropGazeConfig, HEADCROP_R50, HEATMAP_R50, overrides)


@register_model
def gtd_posedepth_r18_96(**overrides: Any) -> GazeTargetPipeline:
    """CPU recipe: :func:`gaze_posedepth_r18_96` + ResNet-18 FPN heatmap gated by the FoV cone;
    S = 96, heatmap 64x64."""
    return _build(PoseDepthGazeConfig, POSEDEPTH_R18, HEATMAP_R18, {**CPU_PIPELINE, **overrides})


@register_model
def gtd_posedepth_r18_96_full(**overrides: Any) -> GazeTargetPipeline:
    """:func:`gtd_posedepth_r18_96` with all 17 COCO joints."""
    return _build(PoseDepthGazeConfig, {**POSEDEPTH_R18, "joints": "full"}, HEATMAP_R18,
                  {**CPU_PIPELINE, **overrides})


@register_model
def gtd_headcrop_r18_96(**overrides: Any) -> GazeTargetPipeline:
    """CPU recipe of GFIE's baseline pipeline: :func:`gaze_headcrop_r18_96` + the CPU heatmap module."""
    return _build(HeadCropGazeConfig, HEADCROP_R18, HEATMAP_R18, {**CPU_PIPELINE, **overrides})


for _old, _new in (("gtd_posedepth_r50_cpu", "gtd_posedepth_r18_96"),
                   ("gtd_posedepth_r50_full_cpu", "gtd_posedepth_r18_96_full"),
                   ("gtd_headcrop_r50_cpu", "gtd_headcrop_r18_96")):
    register_alias(_old, _new)
