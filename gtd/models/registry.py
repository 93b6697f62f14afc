"""Models built by name (timm style), and rebuilt from the config a checkpoint carries.

Two registries live here:

- **presets**: :func:`register_model` decorates a small builder named after its
  configuration (``gaze_posedepth_r50``, ``gtd_headcrop_r18_96``, ...);
  :func:`create_model` calls it by name with keyword overrides of the config fields.
- **architectures**: :func:`register_arch` decorates a model class whose frozen config
  dataclass names it in its ``arch`` field; :func:`build_from_config` dispatches on that
  field. This is the one way to rebuild a model from a checkpoint::

      ckpt = {"model_config": dataclasses.asdict(model.config), "state_dict": model.state_dict()}
      ...
      model = build_from_config(ckpt["model_config"])   # no pretrained weights are fetched
      model.load_state_dict(ckpt["state_dict"])

  ``create_model(name, **dataclasses.asdict(model.config))`` builds the same architecture
  too (every field is overridden), but it also initialises the backbones from the
  pretrained weights the config names, which a checkpoint then overwrites.

Every model also states what the data pipeline must feed it (:class:`InputSpec`), so a
dataset can be configured from the model alone.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from torch import Tensor, nn

__all__ = [
    "InputSpec",
    "build_from_config",
    "canonical_model_name",
    "create_model",
    "get_input",
    "list_models",
    "make_config",
    "register_alias",
    "register_arch",
    "register_model",
]

logger = logging.getLogger(__name__)

_MODELS: dict[str, Callable[..., nn.Module]] = {}
_ARCHS: dict[str, type[nn.Module]] = {}
# Names of earlier releases -> today's (checkpoints store the name for information only: they
# rebuild from their model_config, so old files load whatever they are called).
_ALIASES: dict[str, str] = {}

F = TypeVar("F", bound=Callable[..., nn.Module])
C = TypeVar("C")


@dataclass(frozen=True)
class InputSpec:
    """What a model reads from a batch and how the data pipeline must prepare it.

    inputs: batch keys the model's ``forward`` reads (see ``gtd.data`` for each key's
        shape, dtype and unit), e.g. ``("keypoints", "keypoints_valid", "depth")``.
    image_size: S, the side of the square scene image, head mask and depth map
        (resized with the aspect ratio ignored); None when the model reads none of them.
    head_crop_size: Sh, the side of the square head crop; None when no head crop is read.
    heatmap_size: Hm, the side of the predicted (and ground-truth) heatmap; None for
        gaze-only models.
    joints: which COCO-17 key points, as :func:`gtd.geometry.normalize_pose` names them:
        ``"upper"`` (the first 13, hips upward; ``keypoints`` is (B, 13, 2)) or ``"full"``
        (all 17); None when no key points are read. ``keypoints`` is the first output of
        ``normalize_pose(..., joints)``, ``keypoints_valid`` the second.
    normalisation: colour normalisation of ``image`` and ``head_crop``
        (``"imagenet"``: mean (0.485, 0.456, 0.406), std (0.229, 0.224, 0.225) on [0, 1] RGB).
    """

    inputs: tuple[str, ...]
    image_size: int | None = None
    head_crop_size: int | None = None
    heatmap_size: int | None = None
    joints: str | None = None
    normalisation: str = "imagenet"


def register_model(fn: F) -> F:
    """Register a builder under its function name; the builder takes config overrides.

    Raises:
        ValueError: if a builder of that name is already registered.
    """
    name = fn.__name__
    if name in _MODELS:
        raise ValueError(f"model {name!r} is registered twice")
    _MODELS[name] = fn
    return fn


def register_arch(cls: type[nn.Module]) -> type[nn.Module]:
    """Register a model class under its class name, for :func:`build_from_config`.

    The class must have a ``config_cls`` attribute (its frozen config dataclass, whose
    ``arch`` field defaults to the class name) and either a ``from_config(config,
    load_pretrained=...)`` classmethod or a constructor taking ``(config, load_pretrained=...)``.
    """
    name = cls.__name__
    if name in _ARCHS:
        raise ValueError(f"architecture {name!r} is registered twice")
    if not hasattr(cls, "config_cls"):
        raise TypeError(f"{name} has no config_cls attribute")
    _ARCHS[name] = cls
    return cls


def register_alias(old: str, new: str) -> None:
    """Let ``create_model(old)`` build ``new`` (a name of an earlier release, renamed)."""
    if old in _MODELS or old in _ALIASES:
        raise ValueError(f"model name {old!r} is already taken")
    _ALIASES[old] = new


def canonical_model_name(name: str) -> str:
    """Today's name of a registered model (an old name is translated, any other is kept)."""
    return _ALIASES.get(name, name)


def list_models() -> list[str]:
    """Names of all registered model presets, sorted."""
    return sorted(_MODELS)


def create_model(name: str, **overrides: Any) -> nn.Module:
    """Build the registered preset ``name``; ``overrides`` replace its config fields.

    Args:
        name: one of :func:`list_models`.
        **overrides: config fields of that preset (see its builder's docstring), e.g.
            ``pretrained="none"``, ``image_size=128``.

    Raises:
        ValueError: unknown name (the message lists the known ones) or unknown/invalid
            override.
    """
    if name in _ALIASES:
        logger.warning("model %s is now called %s", name, _ALIASES[name])
        name = _ALIASES[name]
    if name not in _MODELS:
        raise ValueError(f"unknown model {name!r}; known models: {', '.join(list_models())}")
    model = _MODELS[name](**overrides)
    logger.info("created model %s (%.1fM parameters)", name,
                sum(p.numel() for p in model.parameters()) / 1e6)
    return model


def build_from_config(config: Mapping[str, Any], *, load_pretrained: bool = False) -> nn.Module:
    """Rebuild a model from ``dataclasses.asdict(model.config)`` (e.g. read from a checkpoint).

    Args:
        config: the config as a mapping (nested mappings for pipelines); its ``arch``
            key names the architecture.
        load_pretrained: initialise the backbones from the weights the config names
            (``pretrained``); off by default since a checkpoint's state_dict follows.

    Raises:
        ValueError: no or unknown ``arch``, or invalid fields.
    """
    arch = config.get("arch")
    if arch not in _ARCHS:
        raise ValueError(
            f"config has arch {arch!r}; known architectures: {', '.join(sorted(_ARCHS))}")
    cls = _ARCHS[arch]
    cfg = make_config(cls.config_cls, {}, config)  # type: ignore[attr-defined]
    factory = getattr(cls, "from_config", None)
    if factory is not None:
        return factory(cfg, load_pretrained=load_pretrained)
    return cls(cfg, load_pretrained=load_pretrained)


def make_config(cls: type[C], defaults: Mapping[str, Any], overrides: Mapping[str, Any]) -> C:
    """``cls(**{**defaults, **overrides})`` with a helpful error for unknown fields.

    Raises:
        ValueError: a key of ``overrides`` is not a field of ``cls``.
    """
    fields = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(
            f"unknown {cls.__name__} field(s) {unknown}; valid fields: {sorted(fields)}")
    return cls(**{**defaults, **overrides})


def get_input(batch: Mapping[str, Tensor], key: str, shape: tuple[int | None, ...], owner: str) -> Tensor:
    """``batch[key]``, checked to be a tensor of ``shape`` (None = any size).

    Raises:
        ValueError: the key is missing (the message lists the batch's keys) or has the
            wrong shape; ``owner`` (the model's name) is named in the message.
        TypeError: the value is not a tensor.
    """
    if key not in batch:
        raise ValueError(f"{owner} needs batch[{key!r}]; the batch has keys {sorted(batch)}")
    t = batch[key]
    if not isinstance(t, Tensor):
        raise TypeError(f"{owner}: batch[{key!r}] must be a torch.Tensor, got {type(t).__name__}")
    if t.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, t.shape, strict=True)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{owner}: batch[{key!r}] must have shape {want}, got {tuple(t.shape)}")
    return t
