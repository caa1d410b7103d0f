"""The measured latency oracle (`latency`): export, run and time the whole model, batch 1, median in ms.

ONNX Runtime by default (the deployment runtime; `resource.backend` openvino or torch names another, see
netadapt.plugins.runtimes), at the configured input size, device and thread count. `measure` also gives the
spread of single calls, and benchmarks/bench_latency_repeatability.py measures how far two measurements of one
model disagree, which is what decides whether a 2.5% NetAdapt step is resolvable.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Protocol

from torch import nn

from netadapt.latency.settings import DEFAULT_MEASUREMENT, MeasurementSettings, TimingSection
from netadapt.plugins.oracles import register_oracle
from netadapt.plugins.runtimes import get_runtime

if TYPE_CHECKING:  # a runtime is imported only when something is timed
    from netadapt.latency.runtimes.ort_timer import Timing

__all__ = ["LatencyOracle", "PAIRED_WARMUP"]

# A fresh ONNX Runtime session runs slower than it will for its first few dozen calls. With 10 warm-up calls, five
# paired rounds put a FastDepth network at 0.95-1.01 of the reference where 300 interleaved calls put it at 0.906;
# with 60, at 0.84-0.92 (docs/latency.md). A paired comparison's fresh candidate session would look slower than its
# warm parent.
PAIRED_WARMUP = 60


@dataclass(frozen=True)
class LatencyOracle:
    """Whole-model latency in ms, measured."""

    input_size: tuple[int, int]
    backend: str = DEFAULT_MEASUREMENT.backend
    device: str = DEFAULT_MEASUREMENT.device
    threads: int = DEFAULT_MEASUREMENT.threads
    warmup: int = DEFAULT_MEASUREMENT.warmup
    repeats: int = DEFAULT_MEASUREMENT.repeats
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
        return get_runtime(self.backend).time_networks(models, self.input_size, self.threads, self.device,
                                                       self.warmup, self.repeats, self.rounds)

    def block_timer(self, model: nn.Module) -> Callable[[int], float]:
        """`block(calls)`: the median ms of `calls` calls of `model`, warmed up once with at least
        PAIRED_WARMUP calls; what a paired comparison (netadapt.latency.paired) times round by round."""
        return get_runtime(self.backend).block_timer(model, self.input_size, self.threads, self.device,
                                                     max(self.warmup, PAIRED_WARMUP))

    def measure(self, model: nn.Module) -> Timing:
        return self.measure_many([model])[0]

    def resource(self, model: nn.Module) -> float:
        return self.measure(model).median_ms

    def breakdown(self, model: nn.Module) -> None:
        return None


class TimedSetup(Protocol):
    """What the measured oracle reads of a run config: the input size and the `resource:` timing keys."""

    @property
    def input_size(self) -> tuple[int, int]: ...

    @property
    def resource(self) -> TimingSection: ...


@register_oracle("latency")
def _latency(setup: TimedSetup) -> LatencyOracle:
    timing = MeasurementSettings.of(setup.resource)
    get_runtime(timing.backend)  # refuse a runtime that cannot run here before anything is timed
    return LatencyOracle(tuple(setup.input_size), timing.backend, timing.device, timing.threads, timing.warmup,
                         timing.repeats)
