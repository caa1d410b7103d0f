"""Torch eager timing on cpu or cuda, batch 1; signature modules for torch-backend tables.

Run it in a process of its own: torch's and ONNX Runtime's thread pools both spin while idle, so timing the
two interleaved in one process inflates both. On cuda every timed call is bracketed by CUDA events and
synchronised, since kernel launches return before the work is done.
"""

from __future__ import annotations

import statistics
import time

import torch
import torch.nn.functional as F
from torch import nn

from netadapt.errors import ConfigError
from netadapt.latency.runtimes.ort_timer import Timing, summarize
from netadapt.latency.signatures import LayerSignature

__all__ = ["signature_module", "torch_samples", "time_torch_models", "torch_block_timer", "resolve_device"]


class _Resize(nn.Module):
    def forward(self, x):
        return F.interpolate(x, scale_factor=2, mode="nearest")


class _Add(nn.Module):
    def forward(self, x, y):
        return x + y


def signature_module(sig: LayerSignature) -> nn.Module:
    """An eval-mode module computing one signature (conv with optional BN and ReLU/ReLU6, resize, add)."""
    if sig.op == "resize":
        return _Resize().eval()
    if sig.op == "add":
        return _Add().eval()
    if sig.op != "conv":
        raise ConfigError(f"signature {sig.label()}: no torch form for op {sig.op!r} (known: conv, resize, add)")
    fused = sig.fused.split("+") if sig.fused else []
    layers = [nn.Conv2d(sig.in_channels, sig.out_channels, sig.kernel, sig.stride, sig.kernel // 2,
                        groups=sig.groups, bias="bias" in fused)]
    if "bn" in fused:
        layers.append(nn.BatchNorm2d(sig.out_channels))
    if "relu" in fused:
        layers.append(nn.ReLU(inplace=True))
    if "relu6" in fused:
        layers.append(nn.ReLU6(inplace=True))
    return nn.Sequential(*layers).eval()


def resolve_device(device: str) -> torch.device:
    if device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("resource.device: cuda requested but torch sees no CUDA device; use resource.device=cpu")
    return torch.device(device)


def _timed_call(module: nn.Module, inputs: list[torch.Tensor], device: torch.device) -> float:
    if device.type == "cuda":
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        module(*inputs)
        end.record()
        torch.cuda.synchronize(device)
        return float(start.elapsed_time(end))
    begin = time.perf_counter_ns()
    module(*inputs)
    return (time.perf_counter_ns() - begin) / 1e6


def torch_samples(modules: list[nn.Module], input_shapes: list[list[tuple[int, ...]]], threads: int,
                  device: str = "cpu", warmup: int = 5, repeats: int = 50, rounds: int = 5
                  ) -> list[list[list[float]]]:
    """Samples [module][round][call] in ms of eval-mode modules under torch.inference_mode, interleaved in rounds
    like ort_timer.sample_sessions (one untimed call opens each block)."""
    dev = resolve_device(device)
    torch.set_num_threads(threads)
    generator = torch.Generator().manual_seed(0)
    prepared = []
    for module, shapes in zip(modules, input_shapes):
        inputs = [torch.randn(*s, generator=generator).to(dev) for s in shapes]
        prepared.append((module.eval().to(dev), inputs))
    samples: list[list[list[float]]] = [[] for _ in prepared]
    with torch.inference_mode():
        for module, inputs in prepared:
            for _ in range(warmup):
                module(*inputs)
            if dev.type == "cuda":
                torch.cuda.synchronize(dev)
        per_round = [repeats // rounds + (1 if r < repeats % rounds else 0) for r in range(rounds)]
        for count in per_round:
            for (module, inputs), out in zip(prepared, samples):
                module(*inputs)
                out.append([_timed_call(module, inputs, dev) for _ in range(count)])
    return samples


def time_torch_models(modules: list[nn.Module], input_shapes: list[list[tuple[int, ...]]], threads: int,
                      device: str = "cpu", warmup: int = 5, repeats: int = 50, rounds: int = 5) -> list[Timing]:
    """Time eval-mode modules interleaved in rounds under torch.inference_mode, like ort_timer.time_sessions."""
    samples = torch_samples(modules, input_shapes, threads, device, warmup, repeats, rounds)
    return [summarize([v for block in s for v in block]) for s in samples]


def torch_block_timer(module: nn.Module, input_shape: tuple[int, ...], threads: int, device: str = "cpu",
                      warmup: int = 5):
    """A paired comparison's block timer for an eval-mode module: `block(calls)` -> median ms of `calls` calls."""
    dev = resolve_device(device)
    torch.set_num_threads(threads)
    module = module.eval().to(dev)
    inputs = [torch.randn(*input_shape, generator=torch.Generator().manual_seed(0)).to(dev)]
    with torch.inference_mode():
        for _ in range(warmup):
            module(*inputs)

    def block(calls: int) -> float:
        with torch.inference_mode():
            module(*inputs)
            return statistics.median(_timed_call(module, inputs, dev) for _ in range(calls))

    return block
