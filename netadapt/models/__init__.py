"""Models: a registry and factory, and the FastDepth family (MobileNet/ResNet encoders, four decoders)."""

from netadapt.models import fastdepth  # noqa: F401  (registers "fastdepth")
from netadapt.models.registry import ModelSpec, create_model, get_model_spec, list_models, register_model

__all__ = ["ModelSpec", "create_model", "get_model_spec", "list_models", "register_model"]
