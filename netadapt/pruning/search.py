"""The width search: for one channel group, the largest width on the granularity grid that meets a target."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from torch import nn

from netadapt.latency.paired import PairedSampler, PairedSaving
from netadapt.pruning.groups import ChannelGroup, pruned_copy

__all__ = ["WidthChoice", "candidate_widths", "search_width", "search_width_paired", "width_slots"]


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

    Each probe prunes a copy of `model` (by L2 norm) and asks `resource` for it. Where `resource` prices widths
    alone (`of_widths`, a table's template) and the model says which layers its widths are (`width_layers`), the
    probes price the model's widths with the group's set to theirs, and only the width found is pruned, to be
    priced on its copy; where that price differs, the search runs again with a copy at every probe.
    """
    widths = candidate_widths(group.width, math.lcm(granularity, group.multiple_of), min_channels)
    if not widths:
        return None
    cache: dict[int, float] = {}

    def cost(w: int) -> float:
        if w not in cache:
            cache[w] = resource(pruned_copy(model, group, w))
        return cache[w]

    probes = _probes_by_widths(model, group, resource)
    if probes is not None:
        width = _largest_meeting(widths, lambda w: probes.cost(w) <= target)
        if width is None:
            return None
        if cost(width) == probes.cost(width):
            return WidthChoice(group=group.name, width=width, resource=cost(width), evaluations=len(probes.priced))
    width = _largest_meeting(widths, lambda w: cost(w) <= target)
    if width is None:
        return None
    return WidthChoice(group=group.name, width=width, resource=cost(width), evaluations=len(cache))


@dataclass(frozen=True)
class _WidthsProbes:
    """A group's widths priced from the model's widths, with no copy of the model: `slots` are those it sets."""

    before: tuple[int, ...]
    slots: tuple[int, ...]
    of_widths: Callable[[tuple[int, ...]], float]
    priced: dict[int, float]

    def cost(self, width: int) -> float:
        if width not in self.priced:
            self.priced[width] = self.of_widths(tuple(width if i in self.slots else v
                                                      for i, v in enumerate(self.before)))
        return self.priced[width]


def width_slots(model: nn.Module, group: ChannelGroup) -> tuple[int, ...] | None:
    """The slots of `model.widths` a cut of `group` sets to the group's width, or None where a cut's widths cannot be
    read off that way: a model that does not say which layers its widths are (`width_layers`), a group that sets
    no slot, or a width layer whose output channels the group shares with another (a cut would not set that width
    to the group's)."""
    width_layers = getattr(model, "width_layers", None)
    if width_layers is None:
        return None
    before = tuple(model.widths)
    slot_of = {id(layer): i for i, (_, layer) in enumerate(width_layers())}
    slots = set()
    for member in group.members:
        layer = model.get_submodule(member.module)
        if member.prunes_output and id(layer) in slot_of:
            slot = slot_of[id(layer)]
            if len(member.index_map) != before[slot] or before[slot] != group.width:
                return None
            slots.add(slot)
    return tuple(sorted(slots)) or None


def _probes_by_widths(model: nn.Module, group: ChannelGroup,
                      resource: Callable[[nn.Module], float]) -> _WidthsProbes | None:
    """Probes of `group`'s widths priced by `resource.of_widths`, or None where that cannot be done: no such
    price, or no `width_slots` for the group."""
    of_widths = getattr(resource, "of_widths", None)
    slots = width_slots(model, group) if of_widths is not None else None
    if slots is None:
        return None
    return _WidthsProbes(tuple(model.widths), slots, of_widths, {})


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
