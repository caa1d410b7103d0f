"""The width search: for one channel group, the largest width on the granularity grid that meets a target."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from torch import nn

from netadapt.latency.paired import PairedSampler, PairedSaving
from netadapt.pruning.groups import ChannelGroup, pruned_copy

__all__ = ["WidthChoice", "candidate_widths", "search_width", "search_width_paired"]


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
    widths = candidate_widths(group.width, math.lcm(granularity, group.multiple_of), min_channels)
    if not widths:
        return None
    cache: dict[int, float] = {}

    def cost(w: int) -> float:
        if w not in cache:
            cache[w] = resource(pruned_copy(model, group, w))
        return cache[w]

    width = _largest_meeting(widths, lambda w: cost(w) <= target)
    if width is None:
        return None
    return WidthChoice(group=group.name, width=width, resource=cost(width), evaluations=len(cache))


def search_width_paired(model: nn.Module, group: ChannelGroup, required: float, sampler: PairedSampler,
                        parent_resource: float, granularity: int, min_channels: int,
                        hint: int | None = None) -> WidthChoice | None:
    """The width search on a measured oracle: a width meets the step when its copy saves at least `required` (a
    fraction) of the parent's latency, measured paired with the parent by `sampler`. The choice's resource is
    `parent_resource` less the measured saving.

    Each probe costs rounds of timing, so the search starts at `hint` (a width a cheap proxy such as MACs says
    meets the step) and gallops from there (1, 2, 4 grid steps, then bisection): two or three probes when the
    proxy is close, never more than a binary search plus a few when it is not."""
    widths = candidate_widths(group.width, math.lcm(granularity, group.multiple_of), min_channels)
    if not widths:
        return None
    verdicts: dict[int, PairedSaving] = {}

    def meets(i: int) -> bool:
        w = widths[i]
        if w not in verdicts:
            verdicts[w] = sampler.saving(lambda: pruned_copy(model, group, w), (group.name, w), required)
        return verdicts[w].meets

    start = widths.index(hint) if hint in widths else len(widths) // 2
    index = _first_meeting(len(widths), meets, start)
    if index is None:
        return None
    width = widths[index]
    return WidthChoice(group=group.name, width=width, resource=parent_resource * (1 - verdicts[width].mean),
                       evaluations=len(verdicts))


def _first_meeting(n: int, meets: Callable[[int], bool], start: int) -> int | None:
    """The smallest index in 0..n-1 that meets (meets is False up to some index, True from there), galloping
    from `start`; None if none meets."""
    if meets(start):
        hi, step, lo = start, 1, start - 1  # hi meets; look for a miss above it (smaller indices)
        while lo >= 0 and meets(lo):
            hi, step = lo, step * 2
            lo = hi - step
        lo = max(lo, -1)
    else:
        lo, step, hi = start, 1, start + 1  # lo misses; look for a meet below it (larger indices)
        while hi < n and not meets(hi):
            lo, step = hi, step * 2
            hi = lo + step
        if hi >= n:
            if lo == n - 1 or not meets(n - 1):
                return None
            hi = n - 1
    while hi - lo > 1:  # lo misses (or is -1), hi meets
        mid = (lo + hi) // 2
        if meets(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _largest_meeting(widths: list[int], meets: Callable[[int], bool]) -> int | None:
    """The largest of `widths` (largest first) that meets, by binary search, assuming smaller widths meet more;
    None if even the smallest misses."""
    if not meets(widths[-1]):
        return None
    lo, hi = 0, len(widths) - 1  # widths[hi] meets the target; find the smallest index (largest width) that does
    while lo < hi:
        mid = (lo + hi) // 2
        if meets(widths[mid]):
            hi = mid
        else:
            lo = mid + 1
    return widths[lo]
