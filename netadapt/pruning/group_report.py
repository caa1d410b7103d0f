"""What will be pruned, before a run: every channel group of a model, the layers it couples, and why a group is
left alone (excluded by netadapt.exclude, or feeding the output), or why the whole analysis refused the model."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import torch
from torch import nn

from netadapt.errors import ModelError
from netadapt.pruning.groups import ChannelGroup, GroupMember, analyse_groups, excluded_by

__all__ = ["CoupledLayer", "GroupEntry", "GroupReport", "describe_groups"]


@dataclass(frozen=True)
class CoupledLayer:
    module: str
    role: str  # produces | depthwise | consumes | normalises | activation


@dataclass(frozen=True)
class GroupEntry:
    name: str
    width: int
    status: str  # prunable | excluded | fixed
    reason: str  # why not prunable ("" when it is)
    multiple_of: int
    layers: tuple[CoupledLayer, ...]


@dataclass(frozen=True)
class GroupReport:
    groups: tuple[GroupEntry, ...]
    refused: str | None  # the analysis' error, when it refused the model

    def to_json(self) -> dict:
        return {"groups": [asdict(g) for g in self.groups], "refused": self.refused,
                "prunable": sum(g.status == "prunable" for g in self.groups)}


def _role(model: nn.Module, member: GroupMember) -> str:
    module = model.get_submodule(member.module)
    if isinstance(module, (nn.modules.batchnorm._BatchNorm, nn.modules.instancenorm._InstanceNorm, nn.GroupNorm,
                           nn.LayerNorm)):
        return "normalises"
    if isinstance(module, nn.PReLU):
        return "activation"
    if member.prunes_output:
        groups = getattr(module, "groups", 1)
        return "depthwise" if groups > 1 and groups == getattr(module, "in_channels", 0) else "produces"
    return "consumes"


_ROLE_ORDER = {"produces": 0, "normalises": 1, "activation": 2, "depthwise": 3, "consumes": 4}


def _layers(model: nn.Module, group: ChannelGroup) -> tuple[CoupledLayer, ...]:
    """The group's layers, producers first, then in the model's module order within each role."""
    order = {n: i for i, (n, _) in enumerate(model.named_modules())}
    seen, out = set(), []
    for member in group.members:
        if member.module not in seen:
            seen.add(member.module)
            out.append(CoupledLayer(member.module, _role(model, member)))
    return tuple(sorted(out, key=lambda layer: (_ROLE_ORDER[layer.role], order[layer.module])))


def describe_groups(model: nn.Module, example_inputs: torch.Tensor, exclude: Sequence[str] = ()) -> GroupReport:
    """Every channel group of `model` with its coupled layers and status; a model the analysis refuses gives a
    report with no groups and the refusal (the op and the layer before it).

        >>> report = netadapt.describe_groups(model, torch.zeros(1, 3, 224, 224), exclude=["decoder.*"])
        >>> [(g.name, g.width, g.status) for g in report.groups][:2]
    """
    try:
        prunable, fixed = analyse_groups(model, example_inputs)
    except ModelError as err:
        return GroupReport((), str(err))
    entries = []
    order = {n: i for i, (n, _) in enumerate(model.named_modules())}
    for group in prunable:
        pattern = excluded_by(group, exclude, model)
        status, reason = ("excluded", f"netadapt.exclude: {pattern!r}") if pattern else ("prunable", "")
        entries.append((group, status, reason))
    entries += [(g, "fixed", "feeds the model's output, whose channels are fixed") for g in fixed]
    entries.sort(key=lambda e: min(order[m.module] for m in e[0].members))
    return GroupReport(tuple(GroupEntry(g.name, g.width, status, reason, g.multiple_of, _layers(model, g))
                             for g, status, reason in entries), None)
