"""The width search: for one channel group, the largest width on the granularity grid that meets a target."""

from __future__ import annotations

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
    widths = candidate_widths(group.width, granularity, min_channels)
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
                        parent_resource: float, granularity: int, min_channels: int) -> WidthChoice | None:
    """The same binary search on a measured oracle: a width meets the step when its copy saves at least `required`
    (a fraction) of the parent's latency, measured paired with the parent by `sampler`. The choice's resource is
    `parent_resource` less the measured saving."""
    widths = candidate_widths(group.width, granularity, min_channels)
    if not widths:
        return None
    verdicts: dict[int, PairedSaving] = {}

    def meets(w: int) -> bool:
        if w not in verdicts:
            verdicts[w] = sampler.saving(lambda: pruned_copy(model, group, w), (group.name, w), required)
        return verdicts[w].meets

    width = _largest_meeting(widths, meets)
    if width is None:
        return None
    return WidthChoice(group=group.name, width=width, resource=parent_resource * (1 - verdicts[width].mean),
                       evaluations=len(verdicts))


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
