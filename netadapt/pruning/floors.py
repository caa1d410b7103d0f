"""How narrow pruning may cut each channel group: `netadapt.min_keep` of its width in the reference, at least
`netadapt.min_channels`, and per iteration no more than `netadapt.max_cut` of its channels at once."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import torch
from torch import nn

from netadapt.pruning.groups import ChannelGroup, channel_groups, prune_group
from netadapt.runs.config import NetAdaptConfig

__all__ = ["WidthFloors", "smallest_network"]


@dataclass(frozen=True)
class WidthFloors:
    """The narrowest width of each group: `floors` where netadapt.min_keep sets one, else `min_channels`."""

    min_channels: int
    min_keep: float = 0.0
    max_cut: float = 1.0
    floors: dict[str, int] = field(default_factory=dict)

    @classmethod
    def of(cls, settings: NetAdaptConfig, reference: nn.Module, example: torch.Tensor) -> "WidthFloors":
        """The floors of `reference`'s groups under `settings`. (Rounded before the ceiling, so that 0.07 of 100
        channels is 7, not the 8 that 7.000000000000001 would give.)"""
        floors: dict[str, int] = {}
        if settings.min_keep > 0:
            floors = {g.name: max(settings.min_channels, math.ceil(round(settings.min_keep * g.width, 9)))
                      for g in channel_groups(reference, example, exclude=settings.exclude)}
        return cls(settings.min_channels, settings.min_keep, settings.max_cut, floors)

    @property
    def keys(self) -> str:
        """The config keys that set the floors, for a message that says what to lower."""
        return "netadapt.min_keep or netadapt.min_channels" if self.min_keep > 0 else "netadapt.min_channels"

    def min_width(self, group: ChannelGroup) -> int:
        """The narrowest width `group` may be cut to (before rounding up to its grid)."""
        return self.floors.get(group.name, self.min_channels)

    def narrowest(self, group: ChannelGroup) -> int:
        """The narrowest width one iteration may cut `group` (at its current width) to: its floor, and with
        max_cut < 1 no more than that share of its channels at once (a step no group can make within it is
        halved, as any step no group can make)."""
        floor = self.min_width(group)
        if self.max_cut < 1:
            floor = max(floor, math.ceil(round((1 - self.max_cut) * group.width, 9)))
        return floor


def smallest_network(model: nn.Module, example: torch.Tensor, floors: WidthFloors, granularity: int,
                     exclude: tuple[str, ...] = ()) -> nn.Module:
    """A copy of `model` with every group not excluded at its floor (at least one grid step): the cheapest
    network the run could reach."""
    smallest = copy.deepcopy(model)
    for group in channel_groups(smallest, example, exclude=exclude):
        width = max(floors.min_width(group), granularity)
        if group.width > width:
            current = {g.name: g for g in channel_groups(smallest, example)}[group.name]
            prune_group(smallest, current, width)
    return smallest
