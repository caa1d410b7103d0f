"""The width search: for one channel group, the largest width on the granularity grid that meets a target."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from torch import nn

from netadapt.pruning.groups import ChannelGroup, pruned_copy

__all__ = ["WidthChoice", "candidate_widths", "search_width"]


@dataclass(frozen=True)
class WidthChoice:
    group: str
    width: int
    resource: float
    evaluations: int


def candidate_widths(width: int, granularity: int, min_channels: int) -> list[int]:
    """Widths below `width` on the grid (multiples of `granularity`), at least `min_channels`, largest first."""
    top = (width - 1) // granularity * granularity
    floor = max(min_channels, granularity)
    return list(range(top, floor - 1, -granularity))


def search_width(model: nn.Module, group: ChannelGroup, target: float, resource: Callable[[nn.Module], float],
                 granularity: int, min_channels: int) -> WidthChoice | None:
    """Binary search over the grid, assuming the resource grows with the width; None if even the smallest misses.

    Each probe prunes a copy of `model` (by L2 norm) and asks `resource` for it.
    """
    widths = candidate_widths(group.width, granularity, min_channels)
    if not widths:
        return None
    cache: dict[int, float] = {}

    def cost(w: int) -> float:
        if w not in cache:
            cache[w] = resource(pruned_copy(model, group, w))
        return cache[w]

    smallest = widths[-1]
    if cost(smallest) > target:
        return None
    lo, hi = 0, len(widths) - 1  # widths[hi] meets the target; find the smallest index (largest width) that does
    while lo < hi:
        mid = (lo + hi) // 2
        if cost(widths[mid]) <= target:
            hi = mid
        else:
            lo = mid + 1
    return WidthChoice(group=group.name, width=widths[lo], resource=cost(widths[lo]), evaluations=len(cache))
