"""netadapt: hardware-aware NetAdapt channel pruning for PyTorch encoder-decoders.

The layers, top to bottom (docs/architecture.md): app (CLI verbs, run, plots, export), pruning (the NetAdapt
loop), runs (config, run directory, checkpoints), oracles, latency and complexity, models and tasks, data,
plugins (the registries), and the shared modules errors, schema, io, interrupt, version.

Importing it bounds oneDNN's kernel cache at 512 entries unless ONEDNN_PRIMITIVE_CACHE_CAPACITY is set, and on
glibc has large blocks served from the heap and freed ones kept for reuse unless NETADAPT_REUSE_HEAP=0 (see
netadapt.runs.memory): a long run's memory then stays flat, and a CPU training step runs about a sixth faster. It
also registers every built-in model, task, oracle, runtime and executor, so the registries are complete before
any config is read.
"""

from netadapt.runs.memory import bound_onednn_cache, reuse_freed_blocks  # noqa: I001

bound_onednn_cache()  # before torch builds its first convolution kernel in this process
reuse_freed_blocks()  # before the first training step's tensors

import netadapt.latency.runtimes  # noqa: E402,F401  (registers onnxruntime, openvino, torch)
import netadapt.models  # noqa: E402,F401  (registers fastdepth, unet)
import netadapt.oracles  # noqa: E402,F401  (registers macs, params, latency, lut)
import netadapt.pruning.executors  # noqa: E402,F401  (registers sequential, ray)
import netadapt.runs.targets  # noqa: E402,F401  (registers targets: resource.targets)
import netadapt.tasks  # noqa: E402,F401  (registers depth, segmentation)
from netadapt.errors import ConfigError, DataError, ModelError, NetadaptError, RunError  # noqa: E402
from netadapt.latency.build_lut import build_lut  # noqa: E402
from netadapt.plugins.models import list_models, register_model  # noqa: E402
from netadapt.plugins.oracles import create_oracle, list_oracles, register_oracle  # noqa: E402
from netadapt.plugins.tasks import Task, create_task, register_task  # noqa: E402
from netadapt.pruning.engine import NetAdapt, NetAdaptResult  # noqa: E402
from netadapt.pruning.group_report import describe_groups  # noqa: E402
from netadapt.pruning.groups import ChannelGroup, channel_groups, prune_group, register_channel_rule  # noqa: E402
from netadapt.runs.checkpoint import create_model  # noqa: E402
from netadapt.runs.config import RunConfig, config_from_dict, dump_config, load_config  # noqa: E402
from netadapt.version import __version__  # noqa: E402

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
    "describe_groups",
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
