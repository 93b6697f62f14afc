"""gtd's models, built by name: ``create_model("gtd_posedepth_r50")``; see :func:`list_models`.

Gaze modules (``gaze_*``) map a batch dict to ``{"gaze": (B, 3)}``; pipelines (``gtd_*``)
to ``{"gaze", "heatmap", "fov"}``. ``model.input_spec`` says what the data pipeline must
feed a model; ``model.config`` (a frozen dataclass) rebuilds it through
:func:`build_from_config`.
"""

from gtd.models.backbones import PretrainedWeightsError, ResNetFeatures, adapt_input_conv, create_backbone
from gtd.models.gaze import HeadCropGaze, HeadCropGazeConfig, PoseDepthGaze, PoseDepthGazeConfig
from gtd.models.heatmap import HeatmapEncoderDecoder, HeatmapEncoderDecoderConfig
from gtd.models.pipeline import GazeTargetPipeline, GazeTargetPipelineConfig
from gtd.models.registry import (
    InputSpec,
    build_from_config,
    canonical_model_name,
    create_model,
    list_models,
    register_alias,
    register_model,
)

__all__ = [
    "GazeTargetPipeline",
    "GazeTargetPipelineConfig",
    "HeadCropGaze",
    "HeadCropGazeConfig",
    "HeatmapEncoderDecoder",
    "HeatmapEncoderDecoderConfig",
    "InputSpec",
    "PoseDepthGaze",
    "PoseDepthGazeConfig",
    "PretrainedWeightsError",
    "ResNetFeatures",
    "adapt_input_conv",
    "build_from_config",
    "canonical_model_name",
    "create_backbone",
    "create_model",
    "list_models",
    "register_alias",
    "register_model",
]
