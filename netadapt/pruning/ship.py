"""Which network to ship: NetAdapt's final network against uniform width scaling at its latency, at equal training.

With `netadapt.compare_uniform: true` a run also cuts the reference uniformly (every group by one factor, the
largest whose resource fits the final network's), then, where this machine times the networks, moves the factor
until the uniform network's measured latency matches the final's (`measured_match`: a table can price two shapes
alike that run at different speeds). It gives the uniform network the final network's long-term recipe (seed and
teacher too) for as many steps as the final network had in all, scores both on the test split and times both end to
end beside the reference in one interleaved sitting. `ship_verdict` says which is better on the task's metric, by
how much, and whether the two were at equal measured latency; `final.pt` stays NetAdapt's.

Equal training is equal fine-tune steps in all (`FineTuneSteps`): the final network carries the short-term fine-tune
of every iteration it kept (each kept proposal's weights are the next iteration's start) before its long-term one,
so the uniform network's long-term fine-tune is that many steps longer.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import torch
from torch import nn

from netadapt.pruning.baselines import largest_fitting
from netadapt.pruning.uniform import uniformly_pruned
from netadapt.runs.config import NetAdaptConfig, TrainConfig

__all__ = ["UniformCounterpart", "FineTuneSteps", "uniform_counterpart", "measured_match", "ship_verdict",
           "EQUAL_LATENCY"]

# Two networks whose measured latencies differ by at most this share are at equal latency for the verdict: about
# the spread of one interleaved comparison on a shared 2-core machine.
EQUAL_LATENCY = 0.03


@dataclass(frozen=True)
class FineTuneSteps:
    """The fine-tune steps NetAdapt's final network had: `path`, the short-term (or refining) steps of the
    iterations it kept, and `long_term`; the uniform network gets their sum as one long-term fine-tune."""

    path: int
    long_term: int

    @classmethod
    def of(cls, na: NetAdaptConfig, iterations: int) -> "FineTuneSteps":
        """A run of `iterations` kept iterations under `netadapt:` settings `na`: each kept proposal had the
        short-term fine-tune, or with `refine.top` the refining one (`refine.steps` in all, from the parent)."""
        per_iteration = na.refine.steps if na.refine.top else na.short_term.steps
        return cls(iterations * per_iteration, na.long_term.steps)

    @property
    def total(self) -> int:
        return self.path + self.long_term

    def uniform_recipe(self, long_term: TrainConfig) -> TrainConfig:
        """The uniform network's fine-tune: the final's long-term recipe for `total` steps."""
        return replace(long_term, steps=self.total)

    def to_json(self) -> dict:
        return {"netadapt_path": self.path, "netadapt_long_term": self.long_term, "uniform": self.total}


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


def measured_match(build: Callable[[float], nn.Module], ratio: Callable[[nn.Module], float],
                   start: UniformCounterpart, tolerance: float = EQUAL_LATENCY, probes: int = 6) -> UniformCounterpart:
    """The uniform factor whose network's measured latency is nearest the final network's, from `start` (the
    table's or the count's match): `ratio(model)` times a network beside the final one and gives their latency
    ratio. Latency grows about as the square of the factor, so each probe moves the factor by the square root
    of the ratio it measured (inside the bracket the probes found); it stops within `tolerance`, after `probes`
    measurements at most. The result's `resource` is the measured ratio to the final network."""
    scale, model = start.scale, start.model
    lo, hi = 0.05, 1.0
    best = None
    for _ in range(probes):
        r = ratio(model)
        if best is None or abs(r - 1) < abs(best.resource - 1):
            best = UniformCounterpart(round(scale, 4), r, model)
        if abs(r - 1) <= tolerance:
            break
        lo, hi = (scale, hi) if r < 1 else (lo, scale)
        margin = (hi - lo) * 0.1  # never probe a bracket's end again
        scale = min(max(scale / r ** 0.5, lo + margin), hi - margin)
        model = build(scale)
    return best


def ship_verdict(metric: str, higher_is_better: bool, netadapt: dict, uniform: dict, steps: FineTuneSteps) -> dict:
    """{netadapt, uniform, better, by, equal_latency, steps, sentence}: `netadapt` and `uniform` each hold `test`
    (the metric) and `latency_ms` (measured in the same sitting); `by` is the metric's difference in the better one's
    favour; `equal_latency` whether their latencies are within EQUAL_LATENCY of each other; `steps` the fine-tune
    steps each had."""
    gain = netadapt["test"] - uniform["test"]
    if not higher_is_better:
        gain = -gain
    better = "netadapt" if gain >= 0 else "uniform"
    slower = netadapt["latency_ms"] / uniform["latency_ms"] - 1  # NetAdapt's latency over uniform's, minus 1
    equal = abs(slower) <= EQUAL_LATENCY
    name = "NetAdapt" if better == "netadapt" else f"uniform x{uniform['scale']:g}"
    if equal:
        speed = f"at equal measured latency (within {EQUAL_LATENCY:.0%})"
    else:
        speed = (f"but NetAdapt's network measured {abs(slower):.0%} {'slower' if slower > 0 else 'faster'}, so "
                 f"this is not an equal-latency comparison")
    sentence = (f"ship {name}'s network: test {metric} {netadapt['test']:.4f} (NetAdapt, {netadapt['latency_ms']:.2f}"
                f" ms) against {uniform['test']:.4f} (uniform x{uniform['scale']:g}, {uniform['latency_ms']:.2f} ms)"
                f" after the same {steps.total} fine-tune steps ({steps.path} short-term along NetAdapt's path and "
                f"{steps.long_term} long-term; {steps.total} long-term for uniform), {abs(gain):.4f} in {name}'s "
                f"favour {speed}")
    return {"metric": metric, "netadapt": netadapt, "uniform": uniform, "better": better, "by": abs(gain),
            "equal_latency": equal, "steps": steps.to_json(), "sentence": sentence}
