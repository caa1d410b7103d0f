"""The built-in runtimes behind netadapt.plugins.runtimes: onnxruntime, openvino and torch.

Each adapter imports its runtime only when something is timed, so naming one costs nothing. ONNX Runtime and
OpenVINO time the same ONNX export of a network (netadapt.latency.runtimes.onnx.export_onnx) and the same
one-kernel signature models; torch times the eager modules themselves.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Callable

from torch import nn

from netadapt.plugins.runtimes import register_runtime

__all__ = ["OnnxRuntime", "OpenVino", "TorchEager"]


def _onnx_models(models: list[nn.Module], input_size: tuple[int, int]) -> list[bytes]:
    from netadapt.latency.runtimes.onnx import export_onnx

    return [export_onnx(m, input_size) for m in models]


def _signature_models(signatures: list[Any]) -> list[bytes]:
    from netadapt.latency.runtimes.onnx import signature_onnx

    return [signature_onnx(s) for s in signatures]


@dataclass(frozen=True)
class OnnxRuntime:
    """ONNX Runtime's CPU (or CUDA) execution provider: the deployment default."""

    name: str = "onnxruntime"
    clocks: tuple[str, ...] = ("wall", "kernel")

    def available(self) -> str | None:
        return None

    def version(self) -> str:
        import onnxruntime

        return onnxruntime.__version__

    def time_networks(self, models, input_size, threads, device, warmup, repeats, rounds):
        from netadapt.latency.runtimes.onnx import time_onnx_models

        return time_onnx_models(_onnx_models(models, input_size), threads, device, warmup, repeats, rounds)

    def network_samples(self, models, input_size, threads, device, warmup, repeats, rounds):
        from netadapt.latency.runtimes.onnx import ort_providers
        from netadapt.latency.runtimes.ort_timer import make_session, sample_sessions

        provider = ort_providers(device)
        sessions = [make_session(m, threads, provider) for m in _onnx_models(models, input_size)]
        return sample_sessions(sessions, warmup=warmup, repeats=repeats, rounds=rounds)[0]

    def block_timer(self, model, input_size, threads, device, warmup) -> Callable[[int], float]:
        from netadapt.latency.runtimes.onnx import onnx_block_timer

        return onnx_block_timer(_onnx_models([model], input_size)[0], threads, device, warmup)

    def time_signatures(self, signatures, threads, device, warmup, repeats, rounds, clock):
        from netadapt.latency.runtimes.onnx import time_onnx_models

        return time_onnx_models(_signature_models(signatures), threads, device, warmup, repeats, rounds,
                                clock=clock)


@dataclass(frozen=True)
class OpenVino:
    """OpenVINO's CPU plugin, latency hint (netadapt.latency.runtimes.openvino); the `openvino` extra."""

    name: str = "openvino"
    clocks: tuple[str, ...] = ("wall", "kernel")

    def available(self) -> str | None:
        from netadapt.latency.runtimes.openvino import openvino_missing

        return openvino_missing()

    def version(self) -> str:
        from netadapt.latency.runtimes.openvino import openvino_version

        return openvino_version()

    def time_networks(self, models, input_size, threads, device, warmup, repeats, rounds):
        from netadapt.latency.runtimes.openvino import time_openvino_models

        return time_openvino_models(_onnx_models(models, input_size), threads, device, warmup, repeats, rounds)

    def network_samples(self, models, input_size, threads, device, warmup, repeats, rounds):
        from netadapt.latency.runtimes.openvino import openvino_samples

        return openvino_samples(_onnx_models(models, input_size), threads, device, warmup, repeats, rounds)

    def block_timer(self, model, input_size, threads, device, warmup) -> Callable[[int], float]:
        from netadapt.latency.runtimes.openvino import openvino_block_timer

        return openvino_block_timer(_onnx_models([model], input_size)[0], threads, device, warmup)

    def time_signatures(self, signatures, threads, device, warmup, repeats, rounds, clock):
        from netadapt.latency.runtimes.openvino import time_openvino_models

        return time_openvino_models(_signature_models(signatures), threads, device, warmup, repeats, rounds,
                                    clock=clock)


def _signature_inputs(sig: Any) -> list[tuple[int, ...]]:
    shape = (sig.batch, sig.in_channels, sig.height, sig.width)
    if sig.op == "concat":
        return [shape, (sig.batch, sig.out_channels, sig.height, sig.width)]
    two = sig.op == "add" or (sig.op == "mul" and sig.fused != "bcast")
    return [shape, shape] if two else [shape]


@dataclass(frozen=True)
class TorchEager:
    """Torch eager under inference mode, cpu or cuda (CUDA events around each call)."""

    name: str = "torch"
    clocks: tuple[str, ...] = ("wall",)

    def available(self) -> str | None:
        return None

    def version(self) -> str:
        import torch

        return torch.__version__

    def time_networks(self, models, input_size, threads, device, warmup, repeats, rounds):
        from netadapt.latency.runtimes.torch import time_torch_models

        shapes = [[(1, 3, *input_size)]] * len(models)
        return time_torch_models(models, shapes, threads, device, warmup, repeats, rounds)

    def network_samples(self, models, input_size, threads, device, warmup, repeats, rounds):
        from netadapt.latency.runtimes.torch import torch_samples

        shapes = [[(1, 3, *input_size)]] * len(models)
        return torch_samples(models, shapes, threads, device, warmup, repeats, rounds)

    def block_timer(self, model, input_size, threads, device, warmup) -> Callable[[int], float]:
        from netadapt.latency.runtimes.torch import torch_block_timer

        return torch_block_timer(copy.deepcopy(model), (1, 3, *input_size), threads, device, warmup)

    def time_signatures(self, signatures, threads, device, warmup, repeats, rounds, clock):
        from netadapt.latency.runtimes.torch import signature_module, time_torch_models

        return time_torch_models([signature_module(s) for s in signatures],
                                 [_signature_inputs(s) for s in signatures], threads, device, warmup, repeats,
                                 rounds)


for _runtime in (OnnxRuntime(), OpenVino(), TorchEager()):
    register_runtime(_runtime)
