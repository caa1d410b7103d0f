"""The spread step (`netadapt.spread`): one more proposal per iteration, the iteration's reduction spread over every
channel group at once, each scaled by one factor from the current network.

Where NetAdapt's own proposals take a step out of a single group, this one is a uniform width-scaling step from
where the search stands: the largest factor whose network meets the iteration's target, every group on its grid
and no narrower than its floor (`netadapt.min_keep`, `min_channels`, `max_cut`). It competes with the per-group
proposals in the screen and the short-term fine-tune like any other. At large steps a 5-step fine-tune recovers
such a spread cut better than a quarter of one full-resolution group (docs/studies/quick-levers.md).

A kept spread step is one prune-history entry `[SPREAD, 0, [[group, width, kept channel indices], ...]]`, its
cuts in the order they were made; `restore` replays them.
"""

from __future__ import annotations

import copy
import math
from typing import Callable, Sequence

import torch
from torch import nn

from netadapt.errors import ConfigError, RunError
from netadapt.pruning.floors import WidthFloors
from netadapt.pruning.groups import ChannelGroup, channel_groups, keep_indices, prune_group, shares_channel_axes
from netadapt.pruning.search import width_slots
from netadapt.pruning.uniform import uniform_widths
from netadapt.runs.config import NetAdaptConfig

__all__ = ["SPREAD", "is_spread", "check_spread", "spread_widths", "spread_cut", "restore_spread"]

SPREAD = "(spread)"  # the group column of a spread step's rows: no channel group is named so


def is_spread(entry_or_group: str | Sequence) -> bool:
    """Whether a group name, or a prune-history entry, is a spread step."""
    name = entry_or_group if isinstance(entry_or_group, str) else entry_or_group[0]
    return name == SPREAD


def check_spread(settings: NetAdaptConfig, measured: bool, confirms_steps: bool) -> None:
    """Refuse netadapt.spread where every step is measured one group at a time (a measured oracle, or
    resource.confirm: true): a spread step is priced by a table or a count."""
    if settings.spread and (measured or confirms_steps):
        where = "a measured oracle (resource.oracle: latency)" if measured else "resource.confirm: true"
        raise ConfigError(f"netadapt.spread: a spread step is priced by the oracle's table or count; with {where} "
                          f"every step is measured one group at a time. Use resource.oracle: lut or macs "
                          f"(resource.confirm: stop measures the stop alone), or spread: false")


def _scaled(groups: list[ChannelGroup], scale: float, granularity: int, floors: WidthFloors) -> dict[str, int]:
    """Every group's width times `scale` on its grid (`uniform_widths`), no narrower than one iteration may cut it."""
    widths = {}
    for g in groups:
        grid = math.lcm(granularity, g.multiple_of)
        narrowest = math.ceil(max(floors.narrowest(g), grid) / grid) * grid
        widths.update(uniform_widths({g.name: g.width}, scale, grid, narrowest))
    return widths


def spread_widths(model: nn.Module, groups: list[ChannelGroup], example: torch.Tensor,
                  price: Callable[[nn.Module], float], target: float, granularity: int,
                  floors: WidthFloors, probes: int = 14) -> tuple[dict[str, int], float] | None:
    """The widths of the largest common factor (bisected in `probes` steps) whose cut of `model` is priced at or
    below `target`, and that price; None where even every group at its narrowest misses it, or nothing is cut.

    Where `price` prices widths alone (`of_widths`, a table's template) and every group says which of
    `model.widths` a cut sets (`width_slots`), the probes price widths with no cut, and only the widths found are
    cut, to be priced on their copy; where that price differs, the search runs again with a cut at every probe."""
    by_cut = _cached(lambda widths: float(price(spread_cut(model, example, widths, groups)[0])))
    by_widths = _widths_price(model, groups, price)
    found = _largest_factor(groups, by_widths or by_cut, target, granularity, floors, probes)
    if found is not None and by_widths is not None and by_cut(found) != by_widths(found):
        found = _largest_factor(groups, by_cut, target, granularity, floors, probes)
    return None if found is None else (found, by_cut(found))


def _cached(cost: Callable[[dict[str, int]], float]) -> Callable[[dict[str, int]], float]:
    """`cost` of a widths dict, each one computed once."""
    cache: dict[tuple, float] = {}

    def cached(widths: dict[str, int]) -> float:
        key = tuple(widths.items())
        if key not in cache:
            cache[key] = cost(widths)
        return cache[key]
    return cached


def _widths_price(model: nn.Module, groups: list[ChannelGroup], price: Callable[[nn.Module], float]
                  ) -> Callable[[dict[str, int]], float] | None:
    """The price of `model` with each group at a width, from `model.widths` with the groups' slots set, or None
    where that cannot be read off: no `of_widths`, groups sharing a channel axis, or a group with no slots."""
    of_widths = getattr(price, "of_widths", None)
    if of_widths is None or shares_channel_axes(groups):
        return None
    slots = {g.name: width_slots(model, g) for g in groups}
    if any(s is None for s in slots.values()):
        return None
    before = tuple(model.widths)

    def cost(widths: dict[str, int]) -> float:
        values = list(before)
        for name, width in widths.items():
            for slot in slots[name]:
                values[slot] = width
        return float(of_widths(tuple(values)))
    return _cached(cost)


def _largest_factor(groups: list[ChannelGroup], cost: Callable[[dict[str, int]], float], target: float,
                    granularity: int, floors: WidthFloors, probes: int) -> dict[str, int] | None:
    """The widths of the largest common factor, bisected in `probes` steps, whose `cost` is at most `target`."""
    lo, hi, best = 0.0, 1.0, None
    for _ in range(probes):
        mid = (lo + hi) / 2
        widths = _scaled(groups, mid, granularity, floors)
        if cost(widths) <= target:
            best, lo = widths, mid
        else:
            hi = mid
    if best is None or all(best[g.name] == g.width for g in groups):  # the last probe is every group at its floor
        return None
    return best


def spread_cut(model: nn.Module, example: torch.Tensor, widths: dict[str, int],
               groups: list[ChannelGroup] | None = None) -> tuple[nn.Module, list[list]]:
    """A copy of `model` with each group cut (by L2 norm) to its width in `widths`, and the cuts made, in order:
    [[group, width, kept channel indices], ...]. `groups`: `model`'s channel groups, where the caller has them."""
    clone = copy.deepcopy(model)
    groups = groups if groups is not None else channel_groups(model, example)
    shared = shares_channel_axes(groups)
    current = {g.name: g for g in groups}
    cuts = []
    for name, width in widths.items():
        group = current[name]
        if width >= group.width:
            continue
        kept = keep_indices(clone, group, width)
        prune_group(clone, group, kept)
        cuts.append([name, width, kept])
        if shared:  # a cut moved another group's indices on a shared axis: analyse again
            current = {g.name: g for g in channel_groups(clone, example)}
    return clone, cuts


def restore_spread(model: nn.Module, cuts: list, example: torch.Tensor, where: str) -> None:
    """Replay a spread step's recorded cuts on `model` in place (`where`: the step, for the error)."""
    found = channel_groups(model, example)
    shared = shares_channel_axes(found)
    groups = {g.name: g for g in found}
    for name, _, kept in cuts:
        if name not in groups:
            raise RunError(f"cannot restore the pruned network: {where} cut group {name!r}, which no longer exists")
        prune_group(model, groups[name], list(kept))
        if shared:
            groups = {g.name: g for g in channel_groups(model, example)}
