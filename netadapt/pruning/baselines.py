"""The baselines NetAdapt is compared with at equal resource: one-shot global L2 pruning, and the search that brings a
baseline's knob (a uniform width factor, a global keep ratio) to a target resource. Uniform scaling itself is in
netadapt.pruning.uniform."""

from __future__ import annotations

from typing import Callable, TypeVar

import torch
from torch import nn

from netadapt.pruning.groups import channel_groups, channel_importance, pruned_to_widths
from netadapt.pruning.uniform import uniformly_pruned

__all__ = ["global_l2_widths", "global_l2_pruned", "largest_fitting", "uniform_at", "global_l2_at"]

M = TypeVar("M")


def global_l2_widths(model: nn.Module, example: torch.Tensor, keep_share: float, granularity: int,
                     min_channels: int) -> dict[str, int]:
    """One-shot global pruning: the channels of all groups ranked together by L2 norm, each group's norms divided by
    their mean so that layers of different scale compete fairly; the top `keep_share` of all channels stay, each
    group's count rounded to the grid, at least max(granularity, min_channels), at most its width."""
    scores = []
    groups = channel_groups(model, example)
    for g in groups:
        imp = channel_importance(model, g)
        scores += [(float(v / imp.mean()), g.name) for v in imp]
    scores.sort(reverse=True)
    kept = scores[: max(1, int(len(scores) * keep_share))]
    counts = {g.name: 0 for g in groups}
    for _, name in kept:
        counts[name] += 1
    floor = max(granularity, min_channels)
    return {g.name: min(g.width, max(floor, round(counts[g.name] / granularity) * granularity)) for g in groups}


def global_l2_pruned(model: nn.Module, example: torch.Tensor, keep_share: float, granularity: int,
                     min_channels: int) -> nn.Module:
    """A copy of `model` pruned one-shot to its global-L2 widths at `keep_share` (each group by L2 norm)."""
    return pruned_to_widths(model, example, global_l2_widths(model, example, keep_share, granularity, min_channels))


def largest_fitting(build: Callable[[float], M], resource: Callable[[M], float], target: float, lo: float,
                    hi: float, steps: int = 12) -> tuple[float, M]:
    """Bisection of a knob that grows the resource monotonically, in [lo, hi]: the largest value probed whose
    network fits `target`, with that network; `lo`'s network when none fits."""
    best = None
    for _ in range(steps):
        mid = (lo + hi) / 2
        model = build(mid)
        if resource(model) <= target:
            best, lo = (mid, model), mid
        else:
            hi = mid
    if best is None:
        best = (lo, build(lo))
    return best


def uniform_at(model: nn.Module, example: torch.Tensor, resource: Callable[[nn.Module], float], target: float,
               granularity: int, min_channels: int) -> tuple[float, nn.Module]:
    """The largest uniform width factor (and its network) whose resource fits `target`."""
    return largest_fitting(lambda s: uniformly_pruned(model, example, s, granularity, min_channels), resource,
                           target, 0.05, 1.0)


def global_l2_at(model: nn.Module, example: torch.Tensor, resource: Callable[[nn.Module], float], target: float,
                 granularity: int, min_channels: int) -> tuple[float, nn.Module]:
    """The largest global-L2 keep share (and its network) whose resource fits `target`."""
    return largest_fitting(lambda k: global_l2_pruned(model, example, k, granularity, min_channels), resource,
                           target, 0.05, 1.0)
