"""netadapt: hardware-aware NetAdapt channel pruning for PyTorch encoder-decoders.

Importing it bounds oneDNN's kernel cache at 512 entries unless ONEDNN_PRIMITIVE_CACHE_CAPACITY is set (see
netadapt.memory): a long run's memory then stays flat.
"""

__version__ = "0.1.0"

from netadapt.memory import bound_onednn_cache  # noqa: E402

bound_onednn_cache()  # before torch builds its first convolution kernel in this process

from netadapt.build_lut import build_lut  # noqa: E402
from netadapt.config import RunConfig, config_from_dict, dump_config, load_config  # noqa: E402
from netadapt.engine import NetAdapt, NetAdaptResult  # noqa: E402
from netadapt.errors import ConfigError, DataError, ModelError, NetadaptError, RunError  # noqa: E402
from netadapt.groups import ChannelGroup, channel_groups, prune_group, register_channel_rule  # noqa: E402
from netadapt.models import create_model, list_models, register_model  # noqa: E402
from netadapt.oracles import create_oracle, list_oracles, register_oracle  # noqa: E402
from netadapt.tasks import Task, create_task, register_task  # noqa: E402

__all__ = [
    "__version__",
    "RunConfig",
    "load_config",
    "config_from_dict",
    "build_lut",
    "dump_config",
    "create_model",
    "list_models",
    "register_model",
    "create_oracle",
    "list_oracles",
    "register_oracle",
    "Task",
    "create_task",
    "register_task",
    "ChannelGroup",
    "channel_groups",
    "prune_group",
    "register_channel_rule",
    "NetAdapt",
    "NetAdaptResult",
    "NetadaptError",
    "ConfigError",
    "ModelError",
    "DataError",
    "RunError",
]
