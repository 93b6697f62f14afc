"""Gaze direction modules: the paper's pose + depth module and GFIE's head-crop baseline.

Both map a batch dict to ``{"gaze": (B, 3) float32 unit vector}`` in the OpenCV camera
frame (x right, y down, z forward), the direction from the eye towards the target.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gtd.geometry import POSE_JOINTS
from gtd.models.backbones import BACKBONE_CHANNELS, check_backbone_name, create_backbone
from gtd.models.registry import (
    InputSpec,
    get_input,
    make_config,
    register_alias,
    register_arch,
    register_model,
)

__all__ = [
    "HeadCropGaze",
    "HeadCropGazeConfig",
    "PoseDepthGaze",
    "PoseDepthGazeConfig",
]

TOKEN_POOLING = ("flatten", "mean")


def _check_pretrained(pretrained: str) -> None:
    if not isinstance(pretrained, str) or not pretrained:
        raise ValueError(f"pretrained must be 'imagenet', 'none' or a path, got {pretrained!r}")


def _check_size(name: str, size: int) -> None:
    if not isinstance(size, int) or size < 32:
        raise ValueError(f"{name} must be an int >= 32 (the backbone downsamples 32x), got {size!r}")


@dataclass(frozen=True)
class PoseDepthGazeConfig:
    """Config of :class:`PoseDepthGaze`, which also states its input preprocessing.

    backbone: ResNet of the depth branch (``"resnet50"`` in the paper).
    pretrained / strict_pretrained: initialisation of that ResNet (see
        :mod:`gtd.models.backbones`); its first conv is adapted to 1 channel.
    image_size: S, the side of the square depth map, metres, resized (bicubic) from full
        resolution with the aspect ratio ignored, invalid = 0 (224 in the paper).
    joints: ``"upper"`` (the paper's 13 upper-body COCO joints) or ``"full"`` (17); key
        points normalised by :func:`gtd.geometry.normalize_pose`.
    use_valid_mask: append ``keypoints_valid`` (as 0/1) to the pose MLP's input (J*2 + J
        inputs instead of J*2); missing joints are zeroed either way.
    pose_confidence: append the joints' confidences (``keypoints_conf``, J) to the pose
        input. Not in the paper (whose pose input is 13 x 2): a top-down estimator's score
        tells whether a joint is seen or self-occluded, which says where the person faces.
    pose_depth: append the joints lifted to 3D with the depth map, relative to the eye
        (``keypoints_3d``, J x 3 metres, and ``keypoints_3d_valid``, J). Not in the paper: the
        depth branch's ResNet sees the whole scene at S x S, where a head is a few pixels.
    eye_ray: append the unit direction from the camera to the eye (3) to the pose input. Not
        in the paper: the same head pose means another gaze in the camera frame at another
        place in the image (the pose normalisation removes the position).
    feature_dim: width of the two tokens and of the attention layer (256 in the paper).
    pose_hidden: width of the first layer of the pose MLP (J*2 [+J] -> pose_hidden ->
        feature_dim -> feature_dim, ReLU between).
    num_heads: heads of the attention layer (4 in the paper).
    ff_dim: feed-forward width of the attention layer (PyTorch's default; not in the paper).
    dropout: dropout of the depth head and of the attention layer (not given in the paper).
    token_pooling: how the two attended tokens become one vector before the output MLP
        (the paper leaves it open): ``"flatten"`` concatenates them (2*feature_dim ->
        feature_dim -> 3), keeping which token came from which modality; ``"mean"``
        averages them (feature_dim -> feature_dim -> 3).
    """

    arch: str = "PoseDepthGaze"
    backbone: str = "resnet50"
    pretrained: str = "imagenet"
    strict_pretrained: bool = False
    image_size: int = 224
    joints: str = "upper"
    use_valid_mask: bool = True
    pose_confidence: bool = False
    pose_depth: bool = False
    eye_ray: bool = False
    feature_dim: int = 256
    pose_hidden: int = 128
    num_heads: int = 4
    ff_dim: int = 2048
    dropout: float = 0.1
    token_pooling: str = "flatten"

    def __post_init__(self) -> None:
        if self.arch != "PoseDepthGaze":
            raise ValueError(f"PoseDepthGazeConfig.arch must be 'PoseDepthGaze', got {self.arch!r}")
        check_backbone_name(self.backbone)
        _check_pretrained(self.pretrained)
        _check_size("image_size", self.image_size)
        if self.joints not in POSE_JOINTS:
            raise ValueError(f"joints must be one of {sorted(POSE_JOINTS)}, got {self.joints!r}")
        if self.feature_dim % self.num_heads != 0:
            raise ValueError(
                f"feature_dim ({self.feature_dim}) must be divisible by num_heads ({self.num_heads})")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.token_pooling not in TOKEN_POOLING:
            raise ValueError(f"token_pooling must be one of {TOKEN_POOLING}, got {self.token_pooling!r}")


@register_arch
class PoseDepthGaze(nn.Module):
    """The paper's privacy-preserving gaze module: upper-body pose + depth map -> 3D gaze.

    - Pose branch: the normalised key points, missing ones zeroed, flattened (J*2, plus the
      J validity flags when ``use_valid_mask``) -> 3-layer MLP (ReLU) -> feature_dim.
    - Depth branch: ResNet (1-channel first conv) on the depth map in metres -> global
      average pool -> three linear layers, ReLU + Dropout between (C -> max(C/2, d) ->
      max(C/4, d) -> d; 2048 -> 1024 -> 512 -> 256 for ResNet-50).
    - The two d-dim features form a 2-token sequence (pose, depth) -> one
      ``nn.TransformerEncoderLayer`` (d_model = d, 4 heads, batch_first) -> tokens pooled as
      ``config.token_pooling`` says -> Linear -> ReLU -> Linear(3) -> L2-normalised.
      No positional encoding: with ``"flatten"`` pooling the output MLP knows each token's
      modality by its position in the concatenation.

    ``forward(batch)`` reads :attr:`inputs`; returns ``{"gaze": (B, 3) float32, unit}``.
    """

    config_cls = PoseDepthGazeConfig

    def __init__(self, config: PoseDepthGazeConfig, *, load_pretrained: bool = True) -> None:
        super().__init__()
        self.config = config
        d = config.feature_dim
        j = self.num_joints = POSE_JOINTS[config.joints]
        pose_in = (j * (3 if config.use_valid_mask else 2) + j * config.pose_confidence
                   + 4 * j * config.pose_depth + 3 * config.eye_ray)
        self.pose_mlp = nn.Sequential(
            nn.Linear(pose_in, config.pose_hidden), nn.ReLU(inplace=True),
            nn.Linear(config.pose_hidden, d), nn.ReLU(inplace=True),
            nn.Linear(d, d),
        )
        self.depth_backbone = create_backbone(
            config.backbone, pretrained=config.pretrained, in_chans=1,
            strict_pretrained=config.strict_pretrained, load_pretrained=load_pretrained)
        c = BACKBONE_CHANNELS[config.backbone]
        h1, h2 = max(c // 2, d), max(c // 4, d)
        self.depth_head = nn.Sequential(
            nn.Linear(c, h1), nn.ReLU(inplace=True), nn.Dropout(config.dropout),
            nn.Linear(h1, h2), nn.ReLU(inplace=True), nn.Dropout(config.dropout),
            nn.Linear(h2, d),
        )
        self.attention = nn.TransformerEncoderLayer(
            d_model=d, nhead=config.num_heads, dim_feedforward=config.ff_dim,
            dropout=config.dropout, batch_first=True)
        pooled = 2 * d if config.token_pooling == "flatten" else d
        self.head = nn.Sequential(nn.Linear(pooled, d), nn.ReLU(inplace=True), nn.Linear(d, 3))

    @property
    def inputs(self) -> tuple[str, ...]:
        c = self.config
        return ("keypoints", "keypoints_valid", "depth", *(("keypoints_conf",) if c.pose_confidence else ()),
                *(("keypoints_3d", "keypoints_3d_valid") if c.pose_depth else ()),
                *(("eye_xyz",) if c.eye_ray else ()))

    @property
    def input_spec(self) -> InputSpec:
        return InputSpec(inputs=self.inputs, image_size=self.config.image_size, joints=self.config.joints)

    def pose_input(self, batch: Mapping[str, Tensor]) -> Tensor:
        """The pose MLP's input (B, P): normalised key points (missing ones zeroed), then as the
        config says their validity flags, confidences, 3D offsets and the eye's direction."""
        name, j, c = type(self).__name__, self.num_joints, self.config
        kp = get_input(batch, "keypoints", (None, j, 2), name)
        b = kp.shape[0]
        valid = get_input(batch, "keypoints_valid", (b, j), name).to(torch.bool)
        zero = torch.zeros((), dtype=kp.dtype, device=kp.device)
        parts = [torch.where(valid[..., None], kp, zero).flatten(1)]  # (B, J*2)
        if c.use_valid_mask:
            parts.append(valid.to(kp.dtype))  # (B, J)
        if c.pose_confidence:
            conf = get_input(batch, "keypoints_conf", (b, j), name).to(kp.dtype)
            parts.append(torch.where(valid, conf, zero))  # (B, J)
        if c.pose_depth:
            k3 = get_input(batch, "keypoints_3d", (b, j, 3), name).to(kp.dtype)
            v3 = get_input(batch, "keypoints_3d_valid", (b, j), name).to(torch.bool)
            parts += [torch.where(v3[..., None], k3, zero).flatten(1), v3.to(kp.dtype)]  # (B, J*3), (B, J)
        if c.eye_ray:
            parts.append(F.normalize(get_input(batch, "eye_xyz", (b, 3), name).to(kp.dtype), dim=1))  # (B, 3)
        return torch.cat(parts, dim=1)

    def forward(self, batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """batch: "keypoints" (B, J, 2) float32 normalised, "keypoints_valid" (B, J) bool,
        "depth" (B, 1, S, S) float32 metres, and the optional pose inputs the config names
        ("keypoints_conf" (B, J), "keypoints_3d" (B, J, 3) m, "keypoints_3d_valid" (B, J),
        "eye_xyz" (B, 3) m) -> {"gaze": (B, 3) unit}."""
        s = self.config.image_size
        pose_in = self.pose_input(batch)
        b = pose_in.shape[0]
        depth = get_input(batch, "depth", (b, 1, s, s), type(self).__name__)
        pose_tok = self.pose_mlp(pose_in)  # (B, d)
        feat = self.depth_backbone(depth)  # (B, C, S/32, S/32)
        depth_tok = self.depth_head(F.adaptive_avg_pool2d(feat, 1).flatten(1))  # (B, d)
        tokens = self.attention(torch.stack([pose_tok, depth_tok], dim=1))  # (B, 2, d)
        pooled = tokens.flatten(1) if self.config.token_pooling == "flatten" else tokens.mean(dim=1)
        return {"gaze": F.normalize(self.head(pooled), dim=1)}


@dataclass(frozen=True)
class HeadCropGazeConfig:
    """Config of :class:`HeadCropGaze`, which also states its input preprocessing.

    backbone: ResNet on the head crop (``"resnet50"`` in GFIE's baseline).
    pretrained / strict_pretrained: its initialisation (see :mod:`gtd.models.backbones`).
    head_crop_size: Sh, the side of the square head crop (the head box expanded by 10% on
        the data side, resized with the aspect ratio ignored, ImageNet-normalised RGB;
        224 in GFIE's baseline).
    hidden_dim: width of the hidden layer of the output MLP (256 in GFIE's baseline).
    """

    arch: str = "HeadCropGaze"
    backbone: str = "resnet50"
    pretrained: str = "imagenet"
    strict_pretrained: bool = False
    head_crop_size: int = 224
    hidden_dim: int = 256

    def __post_init__(self) -> None:
        if self.arch != "HeadCropGaze":
            raise ValueError(f"HeadCropGazeConfig.arch must be 'HeadCropGaze', got {self.arch!r}")
        check_backbone_name(self.backbone)
        _check_pretrained(self.pretrained)
        _check_size("head_crop_size", self.head_crop_size)
        if self.hidden_dim < 1:
            raise ValueError(f"hidden_dim must be >= 1, got {self.hidden_dim}")


@register_arch
class HeadCropGaze(nn.Module):
    """GFIE's gaze module (the "Hu et al." row): ResNet on the head crop -> global average
    pool -> Linear(C, 256) -> ReLU -> Linear(256, 3) -> L2-normalised.

    ``forward(batch)`` reads "head_crop" (B, 3, Sh, Sh) float32 ImageNet-normalised;
    returns ``{"gaze": (B, 3) float32, unit}``.
    """

    config_cls = HeadCropGazeConfig

    def __init__(self, config: HeadCropGazeConfig, *, load_pretrained: bool = True) -> None:
        super().__init__()
        self.config = config
        self.backbone = create_backbone(
            config.backbone, pretrained=config.pretrained, in_chans=3,
            strict_pretrained=config.strict_pretrained, load_pretrained=load_pretrained)
        c = BACKBONE_CHANNELS[config.backbone]
        self.head = nn.Sequential(
            nn.Linear(c, config.hidden_dim), nn.ReLU(inplace=True), nn.Linear(config.hidden_dim, 3))

    @property
    def inputs(self) -> tuple[str, ...]:
        return ("head_crop",)

    @property
    def input_spec(self) -> InputSpec:
        return InputSpec(inputs=self.inputs, head_crop_size=self.config.head_crop_size)

    def forward(self, batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """batch: "head_crop" (B, 3, Sh, Sh) -> {"gaze": (B, 3) unit}."""
        s = self.config.head_crop_size
        crop = get_input(batch, "head_crop", (None, 3, s, s), type(self).__name__)
        feat = F.adaptive_avg_pool2d(self.backbone(crop), 1).flatten(1)  # (B, C)
        return {"gaze": F.normalize(self.head(feat), dim=1)}


# ---------------------------------------------------------------------------------------------
# Presets, named after what they are: backbone and input size. The paper's (ResNet-50, 224 px,
# the 13 x 2 pose input) and a CPU recipe's (ResNet-18, 96 px, and a pose input that also holds
# the joints' confidences, their 3D offsets from the depth map and the eye's direction: see
# PoseDepthGazeConfig), sized so that a training step of batch 32 takes a fraction of a
# second on 2 CPU cores.

POSEDEPTH_R50: dict[str, Any] = {"backbone": "resnet50", "image_size": 224, "joints": "upper"}
CPU_IMAGE_SIZE = 96
POSEDEPTH_R18: dict[str, Any] = {"backbone": "resnet18", "image_size": CPU_IMAGE_SIZE, "joints": "upper",
                                 "pose_confidence": True, "pose_depth": True, "eye_ray": True}
HEADCROP_R50: dict[str, Any] = {"backbone": "resnet50", "head_crop_size": 224}
HEADCROP_R18: dict[str, Any] = {"backbone": "resnet18", "head_crop_size": CPU_IMAGE_SIZE}


@register_model
def gaze_posedepth_r50(**overrides: Any) -> PoseDepthGaze:
    """The paper's gaze module: ResNet-50 on a 224x224 depth map (metres), 13 upper-body joints (13 x 2)."""
    return PoseDepthGaze(make_config(PoseDepthGazeConfig, POSEDEPTH_R50, overrides))


@register_model
def gaze_posedepth_r50_full(**overrides: Any) -> PoseDepthGaze:
    """The paper's 17-joint ablation of :func:`gaze_posedepth_r50`."""
    return PoseDepthGaze(make_config(PoseDepthGazeConfig, {**POSEDEPTH_R50, "joints": "full"}, overrides))


@register_model
def gaze_headcrop_r50(**overrides: Any) -> HeadCropGaze:
    """GFIE's baseline gaze module: ResNet-50 on a 224x224 ImageNet-normalised head crop."""
    return HeadCropGaze(make_config(HeadCropGazeConfig, HEADCROP_R50, overrides))


@register_model
def gaze_posedepth_r18_96(**overrides: Any) -> PoseDepthGaze:
    """CPU recipe: ResNet-18 on a 96x96 depth map, 13 joints with confidences, 3D offsets and the eye ray."""
    return PoseDepthGaze(make_config(PoseDepthGazeConfig, POSEDEPTH_R18, overrides))


@register_model
def gaze_posedepth_r18_96_full(**overrides: Any) -> PoseDepthGaze:
    """:func:`gaze_posedepth_r18_96` with all 17 COCO joints."""
    return PoseDepthGaze(make_config(PoseDepthGazeConfig, {**POSEDEPTH_R18, "joints": "full"}, overrides))


@register_model
def gaze_headcrop_r18_96(**overrides: Any) -> HeadCropGaze:
    """CPU recipe of GFIE's baseline: ResNet-18 on a 96x96 head crop."""
    return HeadCropGaze(make_config(HeadCropGazeConfig, HEADCROP_R18, overrides))


for _old, _new in (("gaze_posedepth_r50_cpu", "gaze_posedepth_r18_96"),
                   ("gaze_posedepth_r50_full_cpu", "gaze_posedepth_r18_96_full"),
                   ("gaze_headcrop_r50_cpu", "gaze_headcrop_r18_96")):
    register_alias(_old, _new)
