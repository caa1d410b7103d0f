"""The measured latency oracle (`latency`): export, run and time the whole model, batch 1, median in ms.

ONNX Runtime by default (the deployment runtime; `resource.backend=torch` times torch eager instead), at the
configured input size, device and thread count. `measure` also gives the spread of single calls, and
benchmarks/bench_latency_repeatability.py measures how far two measurements of one model disagree, which
is what decides whether a 2.5% NetAdapt step is resolvable.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

from torch import nn

from netadapt.plugins.oracles import register_oracle

if TYPE_CHECKING:  # onnxruntime is imported only when something is timed
    from netadapt.latency.runtimes.ort_timer import Timing

__all__ = ["LatencyOracle"]


@dataclass(frozen=True)
class LatencyOracle:
    """Whole-model latency in ms, measured."""

    input_size: tuple[int, int]
    backend: str = "onnxruntime"
    device: str = "cpu"
    threads: int = 2
    warmup: int = 10
    repeats: int = 60
    rounds: int = 3
    name: str = "latency"
    unit: str = "ms"

    @property
    def target(self) -> str:
        """What is timed: this machine under the configured runtime, device and threads."""
        threads = f", {self.threads} thread{'s' if self.threads != 1 else ''}" if self.device == "cpu" else ""
        return f"this machine: {self.device}, {self.backend}{threads}"

    def measure_many(self, models: list[nn.Module]) -> list[Timing]:
        """Time several models interleaved in rounds, so drift of a shared machine touches all alike."""
        if self.backend == "onnxruntime":
            from netadapt.latency.runtimes.onnx import export_onnx, time_onnx_models

            exported = [export_onnx(m, self.input_size) for m in models]
            return time_onnx_models(exported, self.threads, self.device, self.warmup, self.repeats, self.rounds)
        from netadapt.latency.runtimes.torch import time_torch_models

        shapes = [[(1, 3, *self.input_size)]] * len(models)
        return time_torch_models(models, shapes, self.threads, self.device, self.warmup, self.repeats,
                                 self.rounds)

    def block_timer(self, model: nn.Module) -> Callable[[int], float]:
        """`block(calls)`: the median ms of `calls` calls of `model`, warmed up once; what a paired comparison
        (netadapt.latency.paired) times round by round."""
        if self.backend == "onnxruntime":
            from netadapt.latency.runtimes.onnx import export_onnx, onnx_block_timer

            return onnx_block_timer(export_onnx(model, self.input_size), self.threads, self.device, self.warmup)
        from netadapt.latency.runtimes.torch import torch_block_timer

        return torch_block_timer(copy.deepcopy(model), (1, 3, *self.input_size), self.threads, self.device,
                                 self.warmup)

    def measure(self, model: nn.Module) -> Timing:
        return self.measure_many([model])[0]

    def resource(self, model: nn.Module) -> float:
        return self.measure(model).median_ms

    def breakdown(self, model: nn.Module) -> None:
        return None


@register_oracle("latency")
def _latency(cfg: Any) -> LatencyOracle:
    res = cfg.resource
    extra = {k: getattr(res, k) for k in ("warmup", "repeats") if hasattr(res, k)}
    return LatencyOracle(tuple(cfg.input_size), res.backend, res.device, res.threads, **extra)
