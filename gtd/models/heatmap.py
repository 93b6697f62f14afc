"""The 2D gaze-target heatmap encoder-decoder (GFIE's, reused by the paper).

Input: the scene image (head blurred), the head-location mask and the two field-of-view
maps, concatenated into 6 channels; output: a single-channel heatmap whose training
target is a Gaussian peaking at 1 on the 2D gaze target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gtd.models.backbones import BACKBONE_CHANNELS, check_backbone_name, create_backbone
from gtd.models.registry import register_arch

__all__ = ["HeatmapEncoderDecoder", "HeatmapEncoderDecoderConfig", "native_heatmap_size"]

IN_CHANS = 6  # RGB (3) + head mask (1) + [V, V^alpha] (2)
DECODERS = ("gfie", "fpn")


def native_heatmap_size(image_size: int) -> int:
    """Side of the decoder's output before any resize, for an S x S input.

    The ResNet gives n = ceil(S / 32) cells; the transposed convs (kernel 3, 3, 4; stride 2;
    no padding) map n -> 2n + 1 -> 4n + 3 -> 8n + 8: 64 at S = 224 (n = 7), 24 at S = 64 (n = 2).
    """
    n = math.ceil(image_size / 32)
    return 8 * n + 8


@dataclass(frozen=True)
class HeatmapEncoderDecoderConfig:
    """Config of :class:`HeatmapEncoderDecoder`, which also states its input preprocessing.

    backbone: ResNet encoder (``"resnet50"`` in GFIE and the paper).
    pretrained / strict_pretrained: its initialisation (see :mod:`gtd.models.backbones`);
        the 3-channel first conv is adapted to 6 channels (RGB weights kept).
    image_size: S, the side of the square scene image (ImageNet-normalised RGB, head
        blurred), head mask and FoV maps, aspect ratio ignored (224 in the paper).
    heatmap_size: Hm, the side of the output heatmap (64 in the paper). When it differs
        from :func:`native_heatmap_size` of S, the decoder output is bilinearly resized to it.
    decoder: ``"gfie"``, GFIE's and the paper's (two 1x1 convs and three transposed convs on
        the last feature map, which is S/32 cells: 7x7 at S = 224, 2x2 at S = 64); or
        ``"fpn"``, a feature-pyramid decoder (not in the paper): the four stages' features
        are summed top-down (1x1 lateral convs, bilinear upsampling) to stride 4, refined by
        two 3x3 convs, resized to Hm, and a last 3x3 conv reads them together with the FoV maps
        area-resized to Hm, so that the output keeps the cone's and the image's fine detail at
        small S.
    fpn_channels: width of the ``"fpn"`` decoder.
    """

    arch: str = "HeatmapEncoderDecoder"
    backbone: str = "resnet50"
    pretrained: str = "imagenet"
    strict_pretrained: bool = False
    image_size: int = 224
    heatmap_size: int = 64
    decoder: str = "gfie"
    fpn_channels: int = 96

    def __post_init__(self) -> None:
        if self.arch != "HeatmapEncoderDecoder":
            raise ValueError(
                f"HeatmapEncoderDecoderConfig.arch must be 'HeatmapEncoderDecoder', got {self.arch!r}")
        check_backbone_name(self.backbone)
        if not isinstance(self.pretrained, str) or not self.pretrained:
            raise ValueError(f"pretrained must be 'imagenet', 'none' or a path, got {self.pretrained!r}")
        if not isinstance(self.image_size, int) or self.image_size < 32:
            raise ValueError(f"image_size must be an int >= 32, got {self.image_size!r}")
        if not isinstance(self.heatmap_size, int) or self.heatmap_size < 1:
            raise ValueError(f"heatmap_size must be a positive int, got {self.heatmap_size!r}")
        if self.decoder not in DECODERS:
            raise ValueError(f"decoder must be one of {DECODERS}, got {self.decoder!r}")
        if not isinstance(self.fpn_channels, int) or self.fpn_channels < 8:
            raise ValueError(f"fpn_channels must be an int >= 8, got {self.fpn_channels!r}")


def _conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def _deconv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.ConvTranspose2d(cin, cout, 3, stride=2, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


class _FPNDecoder(nn.Module):
    """Top-down feature pyramid over the encoder's four stages -> (B, C, Hm, Hm) features; see the config."""

    def __init__(self, stage_channels: tuple[int, ...], width: int) -> None:
        super().__init__()
        self.lateral = nn.ModuleList(nn.Conv2d(c, width, 1) for c in stage_channels)
        self.refine = nn.Sequential(
            nn.Conv2d(width, width, 3, padding=1, bias=False), nn.BatchNorm2d(width), nn.ReLU(inplace=True),
            nn.Conv2d(width, width, 3, padding=1, bias=False), nn.BatchNorm2d(width), nn.ReLU(inplace=True))

    def forward(self, feats: list[Tensor], size: int) -> Tensor:
        y = self.lateral[-1](feats[-1])
        for f, lat in zip(feats[-2::-1], list(self.lateral)[-2::-1], strict=True):
            y = F.interpolate(y, size=f.shape[-2:], mode="bilinear", align_corners=False) + lat(f)
        return F.interpolate(self.refine(y), size=(size, size), mode="bilinear", align_corners=False)


@register_arch
class HeatmapEncoderDecoder(nn.Module):
    """ResNet encoder over 6 channels -> decoder -> heatmap.

    With C the encoder's channels (2048 for ResNet-50, 512 for ResNet-18/34), the ``"gfie"``
    decoder (GFIE's and the paper's) is:

    - 1x1 convs C -> C/2 -> C/4 (2048 -> 1024 -> 512), each with BN + ReLU;
    - transposed convs C/4 -> C/8 (k3, s2) -> C/16 (k3, s2), each with BN + ReLU, then
      C/16 -> 1 (k4, s2) with a bias and no activation; the spatial size goes
      n -> 2n + 1 -> 4n + 3 -> 8n + 8 (see :func:`native_heatmap_size`);
    - a bilinear resize (align_corners=False) to ``heatmap_size`` only where that differs.

    The ``"fpn"`` decoder is described in :class:`HeatmapEncoderDecoderConfig`.

    The output is linear (no sigmoid): it is trained with an MSE against a Gaussian that
    peaks at 1, and read by its argmax, neither of which needs it bounded.
    """

    config_cls = HeatmapEncoderDecoderConfig

    def __init__(self, config: HeatmapEncoderDecoderConfig, *, load_pretrained: bool = True) -> None:
        super().__init__()
        self.config = config
        self.encoder = create_backbone(
            config.backbone, pretrained=config.pretrained, in_chans=IN_CHANS,
            strict_pretrained=config.strict_pretrained, load_pretrained=load_pretrained)
        c = BACKBONE_CHANNELS[config.backbone]
        if config.decoder == "gfie":
            self.compress = nn.Sequential(_conv_bn_relu(c, c // 2), _conv_bn_relu(c // 2, c // 4))
            self.decoder = nn.Sequential(
                _deconv_bn_relu(c // 4, c // 8),
                _deconv_bn_relu(c // 8, c // 16),
                nn.ConvTranspose2d(c // 16, 1, 4, stride=2),
            )
        else:
            self.fpn = _FPNDecoder(self.encoder.stage_channels, config.fpn_channels)
            self.head = nn.Conv2d(config.fpn_channels + 2, 1, 3, padding=1)

    def forward(self, image: Tensor, head_mask: Tensor, fov: Tensor) -> Tensor:
        """Predict the gaze-target heatmap.

        Args:
            image: (B, 3, S, S) float32, ImageNet-normalised RGB scene (head blurred).
            head_mask: (B, 1, S, S) float32 in {0, 1}, 1 inside the head box.
            fov: (B, 2, S, S) float32 [V, V^alpha] (:func:`gtd.geometry.fov_maps`).

        Returns:
            (B, 1, Hm, Hm) float32 heatmap, unbounded (target: a Gaussian peaking at 1).
        """
        s = self.config.image_size
        b = image.shape[0] if image.ndim == 4 else -1
        for name, t, ch in (("image", image, 3), ("head_mask", head_mask, 1), ("fov", fov, 2)):
            if t.ndim != 4 or tuple(t.shape) != (b, ch, s, s):
                raise ValueError(f"HeatmapEncoderDecoder: {name} must have shape (B, {ch}, {s}, {s})"
                                 f" with B of image, got {tuple(t.shape)}")
        x = torch.cat([image, head_mask.to(image.dtype), fov.to(image.dtype)], dim=1)  # (B, 6, S, S)
        hm = self.config.heatmap_size
        if self.config.decoder == "fpn":
            feats = self.fpn(self.encoder.stages(x), hm)  # (B, C, Hm, Hm)
            fov_hm = F.interpolate(fov.to(image.dtype), size=(hm, hm), mode="area")  # (B, 2, Hm, Hm)
            return self.head(torch.cat([feats, fov_hm], dim=1))
        x = self.decoder(self.compress(self.encoder(x)))  # (B, 1, 8n+8, 8n+8)
        if x.shape[-1] != hm:
            x = F.interpolate(x, size=(hm, hm), mode="bilinear", align_corners=False)
        return x
