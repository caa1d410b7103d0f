"""Uniform width scaling: every channel group cut by the same factor, the baseline NetAdapt must beat."""

from __future__ import annotations

import math

import torch
from torch import nn

from netadapt.pruning.groups import channel_groups, pruned_to_widths

__all__ = ["uniform_widths", "uniformly_pruned"]


def uniform_widths(widths: dict[str, int], scale: float, granularity: int, min_channels: int) -> dict[str, int]:
    """Each width times `scale`, rounded to the grid, at least max(min_channels, granularity), at most as is."""
    floor = max(min_channels, granularity)
    out = {}
    for name, width in widths.items():
        target = int(round(width * scale / granularity)) * granularity
        out[name] = min(width, max(floor, target))
    return out


def uniformly_pruned(model: nn.Module, example: torch.Tensor, scale: float, granularity: int,
                     min_channels: int, exclude: tuple[str, ...] = ()) -> nn.Module:
    """A copy of `model` with every group (but those `exclude` names) pruned (by L2 norm) to `scale` of its
    width."""
    targets = {}
    for g in channel_groups(model, example, exclude=exclude):  # a GroupNorm's group count coarsens its grid
        targets.update(uniform_widths({g.name: g.width}, scale, math.lcm(granularity, g.multiple_of), min_channels))
    return pruned_to_widths(model, example, targets)
