"""Which network to ship: NetAdapt's final network against uniform width scaling at its latency, at equal training.

With `netadapt.compare_uniform: true` a run also cuts the reference uniformly (every group by one factor, the largest
whose resource fits the final network's), gives it the final network's long-term fine-tune (same recipe, steps, seed
and teacher), scores both on the test split and times both end to end beside the reference in one interleaved
sitting. `ship_verdict` says which is better on the task's metric and by how much; `final.pt` stays NetAdapt's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import nn

from netadapt.pruning.baselines import largest_fitting
from netadapt.pruning.uniform import uniformly_pruned

__all__ = ["UniformCounterpart", "uniform_counterpart", "ship_verdict"]


@dataclass(frozen=True)
class UniformCounterpart:
    """The uniformly scaled reference whose resource fits the final network's: its factor and its price."""

    scale: float
    resource: float
    model: nn.Module


def uniform_counterpart(reference: nn.Module, example: torch.Tensor, price: Callable[[nn.Module], float],
                        target: float, granularity: int, min_channels: int,
                        exclude: tuple[str, ...] = ()) -> UniformCounterpart:
    """The largest uniform factor (bisected in [0.05, 1]) whose network `price`s at or below `target`."""
    scale, model = largest_fitting(
        lambda s: uniformly_pruned(reference, example, s, granularity, min_channels, exclude=exclude),
        price, target, 0.05, 1.0)
    return UniformCounterpart(round(scale, 4), float(price(model)), model)


def ship_verdict(metric: str, higher_is_better: bool, netadapt: dict, uniform: dict) -> dict:
    """{netadapt, uniform, better, by, sentence}: `netadapt` and `uniform` each hold `test` (the metric) and
    `latency_ms` (measured in the same sitting); `by` is the metric's difference in the better one's favour."""
    gain = netadapt["test"] - uniform["test"]
    if not higher_is_better:
        gain = -gain
    better = "netadapt" if gain >= 0 else "uniform"
    speed = uniform["latency_ms"] / netadapt["latency_ms"]
    sentence = (f"ship {'NetAdapt' if better == 'netadapt' else 'uniform x' + format(uniform['scale'], 'g')}'s "
                f"network: test {metric} {netadapt['test']:.4f} (NetAdapt, {netadapt['latency_ms']:.2f} ms) against "
                f"{uniform['test']:.4f} (uniform x{uniform['scale']:g}, {uniform['latency_ms']:.2f} ms), "
                f"{abs(gain):.4f} in {'its' if better == 'netadapt' else 'uniform'}'s favour; NetAdapt's measured "
                f"{speed:.2f}x the uniform network's speed, after the same long-term fine-tune")
    return {"metric": metric, "netadapt": netadapt, "uniform": uniform, "better": better, "by": abs(gain),
            "sentence": sentence}
