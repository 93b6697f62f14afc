"""torchvision ResNets as feature extractors, with pretrained-weight loading that fails politely.

``pretrained`` is one of

- ``"imagenet"``: torchvision's ImageNet weights (ResNet-18/34: ``IMAGENET1K_V1``,
  ResNet-50: ``IMAGENET1K_V2``), downloaded into the torch hub cache on first use, their
  SHA-256 checked (a cached file's too) and read with ``weights_only=True``. When
  they cannot be fetched (offline machine) the backbone falls back to random
  initialisation with a logged warning, or raises :class:`PretrainedWeightsError` when
  ``strict_pretrained`` is set;
- a path to a local ``.pth`` file holding a torchvision ResNet ``state_dict`` (``fc.*``
  keys are ignored; the first conv may have 3 channels, adapted with
  :func:`adapt_input_conv`, or already the requested number), loaded with
  ``torch.load(weights_only=True)``;
- ``"none"``: random initialisation (torchvision's default).

Which one was used is logged at INFO level.
"""

from __future__ import annotations

import logging
import pickle
import re
from collections.abc import Mapping
from pathlib import Path

import torch
import torchvision
from torch import nn

from gfie.integrity import file_digest

__all__ = [
    "BACKBONE_CHANNELS",
    "PretrainedWeightsError",
    "ResNetFeatures",
    "adapt_input_conv",
    "check_backbone_name",
    "create_backbone",
]

logger = logging.getLogger(__name__)

# Channels of the last feature map (layer4) of each supported backbone.
BACKBONE_CHANNELS: dict[str, int] = {"resnet18": 512, "resnet34": 512, "resnet50": 2048}

_IMAGENET_WEIGHTS = {
    "resnet18": ("ResNet18_Weights", "IMAGENET1K_V1"),
    "resnet34": ("ResNet34_Weights", "IMAGENET1K_V1"),
    "resnet50": ("ResNet50_Weights", "IMAGENET1K_V2"),
}


class PretrainedWeightsError(RuntimeError):
    """Pretrained weights were required (``strict_pretrained``) but could not be obtained."""


def check_backbone_name(name: str) -> None:
    """Raise ValueError unless ``name`` is a supported backbone."""
    if name not in BACKBONE_CHANNELS:
        raise ValueError(f"unknown backbone {name!r}; supported: {', '.join(BACKBONE_CHANNELS)}")


class ResNetFeatures(nn.Module):
    """A torchvision ResNet without its pooling and classifier: image -> last feature map.

    Submodule names (``conv1``, ``bn1``, ``layer1`` ... ``layer4``) are torchvision's, so a
    torchvision ``state_dict`` minus ``fc.*`` loads into it as is.

    Attributes:
        arch: ``"resnet18"``, ``"resnet34"`` or ``"resnet50"``.
        out_channels: C of the output (512 or 2048).
    """

    def __init__(self, arch: str, in_chans: int = 3) -> None:
        super().__init__()
        check_backbone_name(arch)
        net = getattr(torchvision.models, arch)(weights=None)
        self.arch = arch
        self.out_channels = BACKBONE_CHANNELS[arch]
        self.conv1 = net.conv1
        self.bn1 = net.bn1
        self.relu = net.relu
        self.maxpool = net.maxpool
        self.layer1, self.layer2, self.layer3, self.layer4 = net.layer1, net.layer2, net.layer3, net.layer4
        if in_chans != 3:
            self.set_in_chans(in_chans)

    @property
    def in_chans(self) -> int:
        return self.conv1.in_channels

    def set_in_chans(self, in_chans: int) -> None:
        """Replace the first conv by one with ``in_chans`` inputs (see :func:`adapt_input_conv`)."""
        self.conv1 = adapt_input_conv(self.conv1, in_chans)

    @property
    def stage_channels(self) -> tuple[int, int, int, int]:
        """Channels of the outputs of layer1 .. layer4 (strides 4, 8, 16, 32)."""
        return (64, 128, 256, 512) if self.arch in ("resnet18", "resnet34") else (256, 512, 1024, 2048)

    def stages(self, x: torch.Tensor) -> list[torch.Tensor]:
        """x: (B, in_chans, H, W) -> the outputs of layer1 .. layer4, at strides 4, 8, 16 and 32."""
        if x.ndim != 4 or x.shape[1] != self.in_chans:
            raise ValueError(f"{self.arch} expects (B, {self.in_chans}, H, W), got {tuple(x.shape)}")
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        out = []
        for layer in (self.layer1, self.layer2, self.layer3, self.layer4):
            x = layer(x)
            out.append(x)
        return out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, in_chans, H, W) float32 -> (B, out_channels, ceil(H/32), ceil(W/32))."""
        return self.stages(x)[-1]


def adapt_input_conv(conv: nn.Conv2d, in_chans: int) -> nn.Conv2d:
    """A copy of ``conv`` taking ``in_chans`` input channels, its weights derived from ``conv``'s.

    With ``c`` the input channels of ``conv`` (3 for an RGB-pretrained first conv):

    - ``in_chans > c``: the first ``c`` channels keep their weights exactly and each extra
      channel gets the mean of the ``c`` filters, so an input whose extra channels are zero
      gives exactly the original response, and a non-zero extra channel starts out being
      read like a grey image;
    - ``in_chans < c`` (e.g. 1 for depth): every channel gets the sum of the ``c`` filters
      divided by ``in_chans``, so the same image on every new channel gives the original
      response to that image on every old channel (grey in, grey response out);
    - ``in_chans == c``: a plain copy.

    Stride, padding, dilation, bias, dtype and device are kept.

    Raises:
        ValueError: ``in_chans < 1`` or a grouped ``conv``.
    """
    if in_chans < 1:
        raise ValueError(f"in_chans must be >= 1, got {in_chans}")
    if conv.groups != 1:
        raise ValueError(f"adapt_input_conv supports groups=1 only, got groups={conv.groups}")
    w = conv.weight.detach()  # (O, c, kh, kw)
    c = w.shape[1]
    if in_chans == c:
        new_w = w.clone()
    elif in_chans > c:
        extra = w.mean(dim=1, keepdim=True).expand(-1, in_chans - c, -1, -1)
        new_w = torch.cat([w, extra], dim=1)
    else:
        new_w = (w.sum(dim=1, keepdim=True) / in_chans).expand(-1, in_chans, -1, -1).clone()
    new = nn.Conv2d(in_chans, conv.out_channels, conv.kernel_size, stride=conv.stride,
                    padding=conv.padding, dilation=conv.dilation, bias=conv.bias is not None,
                    padding_mode=conv.padding_mode, device=w.device, dtype=w.dtype)
    with torch.no_grad():
        new.weight.copy_(new_w)
        if conv.bias is not None:
            new.bias.copy_(conv.bias.detach())
    return new


def create_backbone(arch: str, *, pretrained: str = "none", in_chans: int = 3,
                    strict_pretrained: bool = False, load_pretrained: bool = True) -> ResNetFeatures:
    """A :class:`ResNetFeatures` initialised as ``pretrained`` says (see the module docstring).

    Args:
        arch: ``"resnet18"``, ``"resnet34"`` or ``"resnet50"``.
        pretrained: ``"imagenet"``, ``"none"`` or a path to a ``.pth`` state_dict.
        in_chans: input channels; a 3-channel pretrained first conv is adapted with
            :func:`adapt_input_conv`.
        strict_pretrained: raise instead of falling back to random init when ImageNet
            weights cannot be fetched.
        load_pretrained: False skips all loading (random init), for a model whose weights
            come from a checkpoint next.

    Raises:
        ValueError: unknown ``arch``; an incompatible state_dict file.
        FileNotFoundError: ``pretrained`` is a path that does not exist.
        PretrainedWeightsError: ImageNet weights unavailable and ``strict_pretrained``.
    """
    check_backbone_name(arch)
    feats = ResNetFeatures(arch)
    if not load_pretrained or pretrained == "none":
        if load_pretrained:
            logger.info("%s (%d input channels): random initialisation", arch, in_chans)
        if in_chans != 3:
            feats.set_in_chans(in_chans)
        return feats
    if pretrained == "imagenet":
        state = _imagenet_state_dict(arch, strict_pretrained)
        source = f"torchvision {'.'.join(_IMAGENET_WEIGHTS[arch])}"
        if state is None:
            if in_chans != 3:
                feats.set_in_chans(in_chans)
            return feats
    else:
        state = _file_state_dict(pretrained)
        source = f"file {pretrained}"
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    conv1 = state.get("conv1.weight")
    file_chans = conv1.shape[1] if conv1 is not None and conv1.ndim == 4 else 3  # else: a wrong shape, named below
    if file_chans == in_chans and in_chans != 3:
        feats.set_in_chans(in_chans)  # the file already holds an adapted first conv
    _load_into(feats, state, source)
    if feats.in_chans != in_chans:
        feats.set_in_chans(in_chans)
    logger.info("%s (%d input channels): weights from %s%s", arch, in_chans, source,
                "" if file_chans == in_chans else f", first conv adapted from {file_chans} channels")
    return feats


def _imagenet_state_dict(arch: str, strict: bool) -> dict[str, torch.Tensor] | None:
    """torchvision's ImageNet weights for ``arch``, or None (``strict`` False) when unavailable.

    A file already in the torch hub cache is used only when its SHA-256 starts with the hash
    prefix in its name (torchvision's convention: ``resnet18-f37072fd.pth``), a download is
    checked the same way, and either is read with ``weights_only=True``: no file in the cache
    can run code.
    """
    enum_name, member = _IMAGENET_WEIGHTS[arch]
    weights = getattr(getattr(torchvision.models, enum_name), member)
    file_name = weights.url.rsplit("/", 1)[-1]
    cached = Path(torch.hub.get_dir()) / "checkpoints" / file_name
    try:
        if cached.exists():
            _check_hash(cached)
        return weights.get_state_dict(progress=False, check_hash=True, weights_only=True)
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError) as err:
        # offline: URLError (an OSError); bad hash: RuntimeError; truncated or unsafe cache file: the rest
        reason = " ".join(str(err).split())[:300]
        msg = (f"could not fetch ImageNet weights {enum_name}.{member} for {arch} ({reason}); "
               f"put {file_name} into the torch hub cache "
               f"({torch.hub.get_dir()}/checkpoints) or pass pretrained=<path to .pth>")
        if strict:
            raise PretrainedWeightsError(msg) from err
        logger.warning("%s; falling back to random initialisation", msg)
        return None


def _check_hash(path: Path) -> None:
    """Raise RuntimeError unless the SHA-256 of ``path`` starts with the hex digits after the
    last ``-`` of its name (``resnet18-f37072fd.pth``: ``f37072fd``)."""
    m = re.search(r"-([0-9a-f]{8,64})\.[^.]+$", path.name)
    if m is None:
        raise RuntimeError(f"{path.name} names no SHA-256 prefix to check it against")
    sha = file_digest(path)["sha256"]
    if not sha.startswith(m.group(1)):
        raise RuntimeError(f"{path} is not torchvision's file: its SHA-256 {sha[:16]}... does not "
                           f"start with {m.group(1)}; delete it")


def _file_state_dict(path_str: str) -> dict[str, torch.Tensor]:
    path = Path(path_str)
    if not path.is_file():
        raise FileNotFoundError(
            f"pretrained weights file {path_str!r} does not exist "
            "(pretrained must be 'imagenet', 'none' or a path to a .pth state_dict)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds: UnpicklingError, RuntimeError, EOFError, zip errors...
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ValueError(f"{path_str} is not a readable torch state_dict file: {first[:300]}") from err
    if not isinstance(state, Mapping) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                                 for k, v in state.items()):
        raise ValueError(f"{path_str} does not hold a state_dict (a mapping of names to tensors)")
    return dict(state)


def _load_into(feats: ResNetFeatures, state: Mapping[str, torch.Tensor], source: str) -> None:
    own = feats.state_dict()
    # Older checkpoints (torchvision's IMAGENET1K_V1 files among them) have no BatchNorm
    # step counters; they do not affect the forward pass, so keep the fresh ones.
    state = {**{k: v for k, v in own.items() if k.endswith("num_batches_tracked")}, **state}
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    bad_shape = sorted(k for k in set(own) & set(state) if own[k].shape != state[k].shape)
    if missing or unexpected or bad_shape:
        def head(keys: list[str]) -> str:
            return ", ".join(keys[:5]) + (f" (+{len(keys) - 5} more)" if len(keys) > 5 else "")
        raise ValueError(
            f"weights from {source} do not fit a torchvision {feats.arch}: "
            f"missing [{head(missing)}], unexpected [{head(unexpected)}], "
            f"wrong shape [{head(bad_shape)}]")
    feats.load_state_dict(state)
