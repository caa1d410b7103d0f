"""Models: the FastDepth family (MobileNet/ResNet encoders, four decoders) and a U-Net, registered by name.

They know nothing of pruning, latency, checkpoints or config files; `netadapt.create_model` builds one from a run
config and loads its checkpoint.
"""

from netadapt.models import fastdepth, unet  # noqa: F401  (register "fastdepth" and "unet")
from netadapt.plugins.models import ModelSpec, build_model, get_model_spec, list_models, register_model

__all__ = ["ModelSpec", "build_model", "get_model_spec", "list_models", "register_model"]
