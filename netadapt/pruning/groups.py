"""Channel groups: a conv's output channels together with every layer coupled to them, and their surgery.

Coupling comes from Torch-Pruning's DependencyGraph: the BatchNorm after a conv, a following depthwise conv, the
other side of an additive skip, the consumers of a concatenation. Torch-Pruning treats any op it does not know as
element-wise, without a word; that is wrong for ops that mix channels (PixelShuffle, a reshape across channels,
a mean over channels), so this module fails closed: every op in the traced graph must be a known channel-wise op
or have a rule registered with `register_channel_rule`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import torch
import torch_pruning as tp
from torch import nn
from torch_pruning import ops

from netadapt.errors import ModelError

__all__ = [
    "GroupMember",
    "ChannelGroup",
    "channel_groups",
    "channel_importance",
    "keep_indices",
    "prune_group",
    "pruned_copy",
    "register_channel_rule",
    "UnsupportedOpError",
]


class UnsupportedOpError(ModelError):
    """The coupling analysis met an op that may mix channels and has no rule."""


# Autograd ops that act on each channel separately: activations, element-wise arithmetic, spatial resampling
# and pooling. Names are torch's grad_fn class names, as Torch-Pruning records them.
CHANNELWISE_OPS = {
    "ReluBackward0", "Relu6Backward0", "HardtanhBackward0", "SigmoidBackward0", "TanhBackward0", "GeluBackward0",
    "SiluBackward0", "HardswishBackward0", "HardsigmoidBackward0", "LeakyReluBackward0", "EluBackward0",
    "MishBackward0", "SoftplusBackward0", "PreluKernelBackward0", "ClampBackward1", "ClampMinBackward0",
    "ClampMaxBackward0",
    "AddBackward0", "AddBackward1", "SubBackward0", "SubBackward1", "MulBackward0", "MulBackward1",
    "DivBackward0", "DivBackward1", "NegBackward0", "CloneBackward0", "NativeDropoutBackward0",
    "UpsampleNearest2DBackward0", "UpsampleNearest2DBackward1", "UpsampleBilinear2DBackward0",
    "UpsampleBilinear2DBackward1", "UpsampleBicubic2DBackward0", "UpsampleNearestExact2DBackward0",
    "MaxPool2DWithIndicesBackward0", "AvgPool2DBackward0", "AdaptiveAvgPool2DBackward0",
    "AdaptiveMaxPool2DBackward0", "ToCopyBackward0", "AliasBackward0",
}

# Ops that are channel-wise only for some arguments: a rule gets the grad_fn and says yes or no.
def _reduces_spatial_dims_only(grad_fn) -> bool:
    dims = getattr(grad_fn, "_saved_dim", None)
    if dims is None:
        return False
    ndim = len(getattr(grad_fn, "_saved_self_sym_sizes", ()) or ()) or 4
    return all((d % ndim) >= 2 for d in dims)


def _pads_spatial_dims_only(grad_fn) -> bool:
    pad = getattr(grad_fn, "_saved_pad", None)
    return pad is not None and len(pad) <= 4


_RULES: dict[str, Callable[[Any], bool]] = {
    "MeanBackward1": _reduces_spatial_dims_only,
    "SumBackward1": _reduces_spatial_dims_only,
    "ConstantPadNdBackward0": _pads_spatial_dims_only,
    "ReflectionPad2DBackward0": lambda _: True,
    "ReplicationPad2DBackward0": lambda _: True,
}

# Torch-Pruning node types whose channel bookkeeping it does itself and correctly.
_STRUCTURAL_TYPES = {ops.OPTYPE.CONV, ops.OPTYPE.DEPTHWISE_CONV, ops.OPTYPE.BN, ops.OPTYPE.LINEAR,
                     ops.OPTYPE.CONCAT, ops.OPTYPE.SPLIT, ops.OPTYPE.OUTPUT, ops.OPTYPE.PRELU,
                     ops.OPTYPE.GN, ops.OPTYPE.IN, ops.OPTYPE.LN}


def register_channel_rule(op_name: str, rule: str | Callable[[Any], bool] = "elementwise") -> None:
    """Declare how the autograd op `op_name` (e.g. "MyOpBackward0") treats channels.

    `"elementwise"`: it maps each input channel to the same output channel. A callable gets the op's grad_fn
    and returns whether this use of it is channel-wise. Only register ops you know to be channel-wise.
    """
    if rule == "elementwise":
        CHANNELWISE_OPS.add(op_name)
    elif callable(rule):
        _RULES[op_name] = rule
    else:
        raise ValueError("rule must be 'elementwise' or a callable(grad_fn) -> bool")


@dataclass(frozen=True)
class GroupMember:
    """One layer touched by a group: its module name, the pruning function, and root -> local channel map."""

    module: str
    action: str
    index_map: tuple[tuple[int, int], ...]
    handler: Callable = None  # Torch-Pruning's pruning function for this layer and dimension

    @property
    def prunes_output(self) -> bool:
        return self.action.endswith("prune_out_channels")


@dataclass(frozen=True)
class ChannelGroup:
    """Channels that must be pruned together. `width` is their count; `layers` every coupled module."""

    name: str
    width: int
    members: tuple[GroupMember, ...]

    @property
    def layers(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(m.module for m in self.members))

    @property
    def producers(self) -> tuple[str, ...]:
        """The convs/linears whose output channels this group is (not depthwise convs, not BN)."""
        return tuple(m.module for m in self.members if m.action in _PRODUCER_ACTIONS)


_PRODUCER_ACTIONS = {"ConvPruner.prune_out_channels", "LinearPruner.prune_out_channels"}


def _op_name(node) -> str:
    grad_fn = getattr(node, "grad_fn", None)
    return type(grad_fn).__name__ if grad_fn is not None else type(node.module).__name__


def _check_ops(graph: tp.DependencyGraph) -> None:
    for node in graph.module2node.values():
        if node.type in _STRUCTURAL_TYPES:
            continue
        name = _op_name(node)
        if node.type == ops.OPTYPE.ELEMENTWISE:
            if name in CHANNELWISE_OPS:
                continue
            rule = _RULES.get(name)
            if rule is not None and rule(node.grad_fn):
                continue
        if node.type == ops.OPTYPE.RESHAPE:
            name = f"reshape/view ({name})"
        raise UnsupportedOpError(
            f"channel groups: op {name} may mix channels, so the coupling of the layers around it is unknown; "
            f"if it maps each channel to itself, declare it with "
            f"netadapt.register_channel_rule({_op_name(node)!r}, 'elementwise'), otherwise keep the layers "
            f"that feed it out of pruning (ignored_layers)"
        )


def _names_by_width_layer(model: nn.Module) -> dict[str, str]:
    """Map conv module names to the model's own width-manifest names (e.g. encoder.1), where it has them."""
    width_layers = getattr(model, "width_layers", None)
    if width_layers is None:
        return {}
    modules = {id(m): n for n, m in model.named_modules()}
    return {modules[id(conv)]: label for label, conv in width_layers()}


def channel_groups(model: nn.Module, example_inputs: torch.Tensor | Sequence,
                   ignored_layers: Iterable[nn.Module] = ()) -> list[ChannelGroup]:
    """The prunable channel groups of `model`, in forward order. Groups that feed the output are excluded.

    Raises UnsupportedOpError naming any op the analysis does not understand.

        >>> model = netadapt.create_model(netadapt.config_from_dict({"input_size": [64, 64]}))
        >>> groups = netadapt.channel_groups(model, torch.zeros(1, 3, 64, 64))
        >>> [(g.name, g.width) for g in groups][:2]
        [('encoder.0', 32), ('encoder.1+decoder.4', 64)]
    """
    if isinstance(example_inputs, torch.Tensor) and example_inputs.shape[0] == 1:
        # At batch 1, torch's CPU inference path wraps some convs in squeeze/unsqueeze, which the tracer would
        # record as separate ops; a batch of two traces the plain convolution.
        example_inputs = example_inputs.expand(2, *example_inputs.shape[1:]).contiguous()
    was_training = model.training
    try:
        graph = tp.DependencyGraph().build_dependency(model, example_inputs=example_inputs,
                                                      ignored_layers=list(ignored_layers), verbose=False)
    finally:
        model.train(was_training)  # tracing leaves the model in eval mode
    _check_ops(graph)
    names = {m: n for n, m in model.named_modules()}
    labels = _names_by_width_layer(model)
    order = {n: i for i, n in enumerate(names.values())}
    groups = []
    for tp_group in graph.get_all_groups(root_module_types=(nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
        members, feeds_output = [], False
        for item in tp_group.items:
            dep, local = item.dep, item.idxs
            target = dep.target
            # A sink (a layer nothing consumes) produces the model's output, whose channels are fixed.
            if target.type == ops.OPTYPE.OUTPUT or (dep.handler.__name__ == "prune_out_channels"
                                                    and not target.outputs):
                feeds_output = True
                continue
            if not isinstance(target.module, nn.Module) or target.module not in names:
                continue  # element-wise and concat nodes carry no weights
            action = dep.handler.__qualname__
            members.append(GroupMember(module=names[target.module], action=action,
                                       index_map=tuple(zip(item.root_idxs, local)), handler=dep.handler))
        if feeds_output or not members:
            continue
        width = len(tp_group.items[0].root_idxs)
        producers = [m.module for m in members if m.action in _PRODUCER_ACTIONS] or [members[0].module]
        producers.sort(key=lambda n: order[n])
        name = "+".join(labels.get(p, p) for p in producers)
        groups.append(ChannelGroup(name=name, width=width, members=tuple(members)))
    groups.sort(key=lambda g: min(order[m.module] for m in g.members if m.action in _PRODUCER_ACTIONS
                                  or m is g.members[0]))
    return groups


def _weight_slices(module: nn.Module, member: GroupMember, locals_: list[int]) -> list[torch.Tensor]:
    weight = getattr(module, "weight", None)
    if weight is None or isinstance(module, nn.modules.batchnorm._BatchNorm):
        return []
    transposed = isinstance(module, nn.ConvTranspose2d)
    out_dim = 1 if transposed else 0
    if member.prunes_output:
        dim = out_dim
    else:
        if getattr(module, "groups", 1) != 1:
            return []
        dim = 1 - out_dim
    index = torch.as_tensor(locals_, dtype=torch.long, device=weight.device)
    return [weight.detach().index_select(dim, index).transpose(0, dim).reshape(len(locals_), -1)]


def channel_importance(model: nn.Module, group: ChannelGroup) -> torch.Tensor:
    """L2 norm of each channel's weights, taken over every coupled conv/linear of the group (NetAdapt's rule)."""
    squares = torch.zeros(group.width, dtype=torch.float64)
    for member in group.members:
        module = model.get_submodule(member.module)
        roots = [r for r, _ in member.index_map]
        for rows in _weight_slices(module, member, [loc for _, loc in member.index_map]):
            squares.index_add_(0, torch.as_tensor(roots), rows.double().pow(2).sum(1).cpu())
    return squares.sqrt()


def keep_indices(model: nn.Module, group: ChannelGroup, keep: int | Sequence[int]) -> list[int]:
    """The root channel indices `prune_group` would keep: the `keep` largest by L2 norm, or the given ones."""
    if isinstance(keep, int):
        if not 1 <= keep <= group.width:
            raise ValueError(f"prune_group: keep={keep} is outside 1..{group.width} for group {group.name}")
        ranked = torch.argsort(channel_importance(model, group), descending=True, stable=True).tolist()
        return sorted(_keep_every_producer(group, ranked, keep))
    kept = sorted(set(int(i) for i in keep))
    if not kept or kept[0] < 0 or kept[-1] >= group.width:
        raise ValueError(f"prune_group: channel indices must lie in 0..{group.width - 1} for group {group.name}")
    return kept


def _keep_every_producer(group: ChannelGroup, ranked: list[int], keep: int) -> list[int]:
    """The top `keep` of `ranked`, swapped so that every producer of a concatenated group keeps a channel."""
    kept = ranked[:keep]
    owners = [{root for root, _ in m.index_map} for m in group.members if m.action in _PRODUCER_ACTIONS]
    for roots in owners:
        if roots and not roots & set(kept):
            best = next(r for r in ranked if r in roots)
            for i in range(len(kept) - 1, -1, -1):  # drop the weakest channel whose producer keeps others
                if sum(1 for o in owners if kept[i] in o and len(o & set(kept)) > 1) == \
                        sum(1 for o in owners if kept[i] in o):
                    kept[i] = best
                    break
            else:
                raise ValueError(f"prune_group: keep={keep} cannot leave a channel to every producer of {group.name}")
    return kept


def prune_group(model: nn.Module, group: ChannelGroup, keep: int | Sequence[int]) -> list[int]:
    """Prune `group` in place, keeping `keep` channels (the largest by L2 norm) or the given channel indices.

    Every coupled layer keeps the same channels. Returns the kept root indices. Analyse the groups again after
    pruning: a group's members refer to the layers as they were.

        >>> group = netadapt.channel_groups(model, x)[0]
        >>> kept = netadapt.prune_group(model, group, 16)          # the 16 largest-norm channels
        >>> kept = netadapt.prune_group(model, netadapt.channel_groups(model, x)[0], [0, 2, 5])  # these three
    """
    kept = keep_indices(model, group, keep)
    removed = set(range(group.width)) - set(kept)
    if not removed:
        return kept
    done = set()
    for member in group.members:
        key = (member.module, member.action)
        if key in done:
            continue
        done.add(key)
        local = sorted(loc for root, loc in member.index_map if root in removed)
        if local:
            member.handler(model.get_submodule(member.module), local)
    return kept


def pruned_copy(model: nn.Module, group: ChannelGroup, keep: int | Sequence[int]) -> nn.Module:
    """A deep copy of `model` with `group` pruned; the original is untouched."""
    clone = copy.deepcopy(model)
    prune_group(clone, group, keep)
    return clone

