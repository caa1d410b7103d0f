"""Models: a registry and factory, the FastDepth family (MobileNet/ResNet encoders, four decoders) and a U-Net."""

from netadapt.models import fastdepth, unet  # noqa: F401  (register "fastdepth" and "unet")
from netadapt.models.registry import ModelSpec, create_model, get_model_spec, list_models, register_model

__all__ = ["ModelSpec", "create_model", "get_model_spec", "list_models", "register_model"]
