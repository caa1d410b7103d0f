"""The shape space of any prunable model, by channel group: what a latency table covers for a model whose builder
takes no widths (a ResNet-encoder FastDepth, a user's model by factory).

Slot i is channel group i of the reference (netadapt.pruning.groups); the network at some widths is the reference
with each group pruned to its width (by L2 norm, as the width search prunes), and a pruned network's widths are
read from each group's producing layer, so pricing one needs no analysis and no export.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from netadapt.errors import ModelError
from netadapt.latency.shapes import ShapeSpace
from netadapt.pruning.groups import channel_groups, prune_group, shares_channel_axes

__all__ = ["group_space"]


def group_space(model: nn.Module, example: torch.Tensor) -> ShapeSpace:
    """The space of `model`'s pruned shapes with its channel groups as slots."""
    groups = channel_groups(model, example)
    producers = []
    for group in groups:
        if not group.producers:
            raise ModelError(f"channel group {group.name}: no conv or linear layer produces it, so a pruned "
                             f"network's width cannot be read back; leave it out of pruning")
        producers.append(group.producers[0])
    names = [g.name for g in groups]
    reference = copy.deepcopy(model).cpu().eval()
    shared = shares_channel_axes(groups)

    def build(widths: tuple[int, ...]) -> nn.Module:
        net = copy.deepcopy(reference)
        current = {g.name: g for g in channel_groups(net, example.cpu())}
        for name, width in zip(names, widths):
            group = current[name]
            if width > group.width:
                raise ModelError(f"channel group {name}: width {width} is above the reference's {group.width}")
            if width < group.width:
                prune_group(net, group, width)
                if shared:
                    current = {g.name: g for g in channel_groups(net, example.cpu())}
        return net

    def widths_of(net: nn.Module) -> tuple[int, ...]:
        return tuple(int(net.get_submodule(p).out_channels) for p in producers)

    widths = widths_of(reference)
    return ShapeSpace(widths, build, widths_of, slots="channel groups",
                      description=f"channel groups {dict(zip(names, widths))}")
