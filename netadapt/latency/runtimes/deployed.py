"""An exported network run by its deployment runtime, as a module a task can score: accuracy as deployed.

What ships is `final.onnx` in a runtime, not the PyTorch module: a runtime fuses BatchNorm, may reorder sums, and
OpenVINO picks bf16 on CPUs that have it, so its outputs, and the metrics on them, differ from PyTorch's.
`DeployedModel` wraps a runtime's runner (`runner(onnx_bytes, threads, device)`: numpy batch-1 input ->
output) in an `nn.Module` without parameters, so `Task.evaluate` scores it as it scores any network.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

from netadapt.errors import ConfigError
from netadapt.plugins.runtimes import get_runtime

__all__ = ["DeployedModel", "deployed_model", "onnx_runner", "openvino_runner", "RUNTIMES"]

Runner = Callable[[np.ndarray], np.ndarray]


class DeployedModel(nn.Module):
    """An ONNX network under a runtime: forward runs each image of the batch (the export is batch 1)."""

    def __init__(self, run: Runner, runtime: str, input_shape: tuple[int, ...]):
        super().__init__()
        self._run = run
        self.runtime = runtime  # "onnxruntime 1.32.0", "openvino 2026.5.1 (bf16)"
        self.input_shape = input_shape  # the export's fixed (1, C, H, W)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if tuple(x.shape[1:]) != tuple(self.input_shape[1:]):
            raise ConfigError(f"the exported network takes {list(self.input_shape[1:])} images, the data "
                              f"{list(x.shape[1:])}: export at the data's input_size to score it as deployed")
        images = x.detach().float().cpu().contiguous().numpy()
        return torch.cat([torch.from_numpy(np.array(self._run(images[i:i + 1]))) for i in range(len(images))])


def onnx_runner(model: bytes, threads: int, device: str = "cpu") -> Runner:
    from netadapt.latency.runtimes.onnx import ort_providers
    from netadapt.latency.runtimes.ort_timer import make_session

    session = make_session(model, threads, ort_providers(device))
    name = session.get_inputs()[0].name
    return lambda x: session.run(None, {name: x})[0]


def input_shape(model: bytes) -> tuple[int, ...]:
    """The exported network's fixed input shape, read from the ONNX graph."""
    import onnx

    graph = onnx.load_from_string(model).graph
    dims = graph.input[0].type.tensor_type.shape.dim
    return tuple(d.dim_value for d in dims)


def openvino_runner(model: bytes, threads: int, device: str = "cpu") -> Runner:
    from netadapt.latency.runtimes.openvino import compile_onnx

    compiled = compile_onnx(model, threads, device)
    request = compiled.create_infer_request()
    output = compiled.output(0)

    def run(x: np.ndarray) -> np.ndarray:
        return request.infer({0: x})[output]

    return run


_RUNNERS = {"onnxruntime": onnx_runner, "openvino": openvino_runner}
RUNTIMES = tuple(_RUNNERS)  # the runtimes an exported network can be scored under


def deployed_model(onnx: str | Path | bytes, runtime: str = "onnxruntime", threads: int = 2,
                   device: str = "cpu") -> DeployedModel:
    """The ONNX file (or bytes) `onnx` under `runtime` with `threads` threads on `device`, ready to evaluate."""
    if runtime not in _RUNNERS:
        raise ConfigError(f"--runtime: {runtime}: an exported model is scored under onnxruntime or openvino "
                          f"(torch runs the checkpoint itself: pass the .pt)")
    info = get_runtime(runtime)  # refused with the install hint where it cannot run here
    if not isinstance(onnx, bytes):
        path = Path(onnx)
        if not path.is_file():
            raise ConfigError(f"--checkpoint: {path} not found (an exported network: a run's final.onnx, or "
                              f"netadapt export CHECKPOINT --onnx PATH)")
        onnx = path.read_bytes()
    return DeployedModel(_RUNNERS[runtime](onnx, threads, device), f"{runtime} {info.version()}", input_shape(onnx))
