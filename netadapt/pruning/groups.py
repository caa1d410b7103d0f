"""Channel groups: a conv's output channels together with every layer coupled to them, and their surgery.

Coupling comes from Torch-Pruning's DependencyGraph: the BatchNorm after a conv, a following depthwise conv, the
other side of an additive skip, the consumers of a concatenation. Torch-Pruning treats any op it does not know as
element-wise, without a word; that is wrong for ops that mix channels (PixelShuffle, a reshape across channels,
a mean over channels), so this module fails closed: every op in the traced graph must be a known channel-wise op
or have a rule registered with `register_channel_rule`.
"""

from __future__ import annotations

import copy
import fnmatch
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import torch
import torch_pruning as tp
from torch import nn
from torch.overrides import TorchFunctionMode
from torch_pruning import ops
from torch_pruning.dependency import graph as tp_graph

from netadapt.errors import ModelError

__all__ = [
    "GroupMember",
    "ChannelGroup",
    "channel_groups",
    "group_widths",
    "analyse_groups",
    "excluded_by",
    "channel_importance",
    "keep_indices",
    "prune_group",
    "pruned_copy",
    "pruned_to_widths",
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
    # the same on volumes (3D) and sequences (1D)
    "UpsampleNearest3DBackward0", "UpsampleNearest3DBackward1", "UpsampleTrilinear3DBackward0",
    "UpsampleTrilinear3DBackward1", "UpsampleNearestExact3DBackward0", "UpsampleNearest1DBackward0",
    "UpsampleLinear1DBackward0", "MaxPool3DWithIndicesBackward0", "AvgPool3DBackward0",
    "AdaptiveAvgPool3DBackward0", "AdaptiveMaxPool3DBackward0", "AvgPool1DBackward0",
    "AdaptiveAvgPool1DBackward0",
}

# Ops that are channel-wise only for some arguments: a rule gets the grad_fn and says yes or no.
def _reduces_spatial_dims_only(grad_fn) -> bool:
    dims = getattr(grad_fn, "_saved_dim", None)
    if dims is None:
        return False
    ndim = len(getattr(grad_fn, "_saved_self_sym_sizes", ()) or ()) or 4
    return all((d % ndim) >= 2 for d in dims)


def _pads_spatial_dims_only(grad_fn) -> bool:
    """A pad of at most the spatial dims (two numbers per dim, from the last): 4 for images, 6 for volumes."""
    pad = getattr(grad_fn, "_saved_pad", None)
    record = _RECORDS.get(grad_fn)
    spatial = len(record.in_shape) - 2 if record is not None and record.in_shape is not None else 2
    return pad is not None and len(pad) <= 2 * spatial


# What the analysis saw each op do, recorded while Torch-Pruning traces the model: for the tensor an op returned
# (keyed by its grad_fn), the shapes and strides of its first tensor argument and of its result, and for a
# concatenation the sizes of its inputs along the concatenated dim. Views and reshapes save too little on their
# grad_fn to tell whether they keep the channel axis; these records can.
@dataclass(frozen=True)
class OpRecord:
    op: str
    in_shape: tuple[int, ...] | None
    in_stride: tuple[int, ...] | None
    out_shape: tuple[int, ...]
    out_stride: tuple[int, ...]
    cat_sizes: tuple[int, ...] | None = None
    cat_dim: int | None = None
    arg_channels: tuple[int | None, ...] = ()  # dim 1 of each tensor argument (None below 2 dims)


_RECORDS: dict[Any, OpRecord] = {}

# Normalisation layers that act on each channel (or, for GroupNorm, each group of whole channels, which
# Torch-Pruning's GroupNorm rule keeps whole) but are built from several autograd ops: the reshapes inside them
# fold batch into channels and are not the model's own. grad_fn -> the layer whose forward made it.
_CHANNELWISE_LAYERS = (nn.modules.instancenorm._InstanceNorm, nn.GroupNorm, nn.modules.batchnorm._BatchNorm)
_INSIDE: dict[Any, str] = {}


def _mark_inside(name: str):
    def hook(module, inputs, output):
        start = getattr(output, "grad_fn", None)
        stops = {t.grad_fn for t in inputs if isinstance(t, torch.Tensor) and t.grad_fn is not None}
        stack, seen = [start] if start is not None else [], set()
        while stack:
            fn = stack.pop()
            if fn is None or fn in stops or fn in seen:
                continue
            seen.add(fn)
            _INSIDE[fn] = name
            stack.extend(next_fn for next_fn, _ in fn.next_functions)
    return hook


class _OpRecorder(TorchFunctionMode):
    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        if isinstance(out, torch.Tensor) and out.grad_fn is not None and out.grad_fn not in _RECORDS:
            first = next((a for a in args if isinstance(a, torch.Tensor)), None)
            sizes, dim = None, None
            if func in (torch.cat, torch.concat, torch.concatenate) and args and isinstance(args[0], (list, tuple)):
                dim = kwargs.get("dim", args[1] if len(args) > 1 else 0)
                dim = dim % out.dim()
                sizes = tuple(int(t.shape[dim]) for t in args[0])
                first = args[0][0]
            record = OpRecord(
                getattr(func, "__name__", str(func)),
                tuple(first.shape) if first is not None else None,
                tuple(first.stride()) if first is not None and first.layout == torch.strided else None,
                tuple(out.shape), tuple(out.stride()) if out.layout == torch.strided else (), sizes, dim,
                tuple(int(a.shape[1]) if a.dim() >= 2 else None for a in args if isinstance(a, torch.Tensor)))
            # A call can make several autograd steps (indexing slices one dim at a time): each gets the call's
            # record, whose shapes say what the call as a whole did to the batch and channel axes.
            stops = {a.grad_fn for a in _tensors(args) if a.grad_fn is not None}
            stack = [out.grad_fn]
            while stack:
                fn = stack.pop()
                if fn is None or fn in stops or fn in _RECORDS or type(fn).__name__ == "AccumulateGrad":
                    continue
                _RECORDS[fn] = record
                stack.extend(next_fn for next_fn, _ in fn.next_functions)
        return out


def _tensors(args) -> list[torch.Tensor]:
    out = []
    for a in args:
        if isinstance(a, torch.Tensor):
            out.append(a)
        elif isinstance(a, (list, tuple)):
            out += _tensors(a)
    return out


def _keeps_channel_axis(grad_fn) -> bool:
    """A view, reshape, squeeze, slice or as_strided that leaves the batch and channel axes as they were: it only
    rearranges or crops the spatial dims of each channel (flattening H x W, adding or dropping a trailing singleton
    dim, cropping)."""
    record = _RECORDS.get(grad_fn)
    if record is None or record.in_shape is None or len(record.in_shape) < 2 or len(record.out_shape) < 2:
        return False
    if record.in_shape[:2] != record.out_shape[:2]:
        return False
    if record.op == "as_strided" or type(grad_fn).__name__ == "AsStridedBackward0":
        return record.in_stride is not None and record.in_stride[1] == record.out_stride[1]
    return True


_RULES: dict[str, Callable[[Any], bool]] = {
    "MeanBackward1": _reduces_spatial_dims_only,
    "SumBackward1": _reduces_spatial_dims_only,
    "ConstantPadNdBackward0": _pads_spatial_dims_only,
    "ReflectionPad2DBackward0": lambda _: True,
    "ReplicationPad2DBackward0": lambda _: True,
    "ReflectionPad1DBackward0": lambda _: True,
    "ReplicationPad1DBackward0": lambda _: True,
    "ReflectionPad3DBackward0": lambda _: True,
    "ReplicationPad3DBackward0": lambda _: True,
    **{name: _keeps_channel_axis for name in (
        "ViewBackward0", "UnsafeViewBackward0", "ReshapeAliasBackward0", "SqueezeBackward0", "SqueezeBackward1",
        "SqueezeBackward2", "UnsqueezeBackward0", "SliceBackward0", "AsStridedBackward0", "TransposeBackward0",
        "PermuteBackward0")},
}

# The layers whose output channels root a group: 1D/2D/3D convolutions (transposed too) and linear layers.
_ROOTS = (nn.Conv1d, nn.Conv2d, nn.Conv3d, nn.ConvTranspose1d, nn.ConvTranspose2d, nn.ConvTranspose3d, nn.Linear)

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
    multiple_of: int = 1  # a GroupNorm among the members keeps its group count: widths must be multiples of it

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
        if getattr(node, "grad_fn", None) in _INSIDE:
            continue  # a step of a normalisation layer's own computation
        if not node.inputs and _of_parameters_only(node.grad_fn):
            continue  # reshapes a layer's own weight (PReLU's), not the activations
        if node.type in (ops.OPTYPE.ELEMENTWISE, ops.OPTYPE.RESHAPE, ops.OPTYPE.SLICE):
            if node.type == ops.OPTYPE.ELEMENTWISE and name in CHANNELWISE_OPS:
                continue
            rule = _RULES.get(name)
            if rule is not None and rule(node.grad_fn):
                continue
        if node.type == ops.OPTYPE.RESHAPE:
            name = f"reshape/view ({name})"
        raise UnsupportedOpError(
            f"channel groups: op {name}{_where(graph, node)} may mix channels, so the coupling of the layers "
            f"around it is unknown; if it maps each channel to itself, declare it with "
            f"netadapt.register_channel_rule({_op_name(node)!r}, 'elementwise'), otherwise leave the layers "
            f"that feed it out of pruning (netadapt.exclude)"
        )


def _of_parameters_only(grad_fn) -> bool:
    """Whether an op's inputs are all parameters (leaves of the autograd graph), no activations."""
    nexts = [fn for fn, _ in getattr(grad_fn, "next_functions", ())]
    return bool(nexts) and all(fn is None or type(fn).__name__ == "AccumulateGrad" for fn in nexts)


def _where(graph: tp.DependencyGraph, node) -> str:
    """' after <module>' for an op node: the nearest layer upstream of it, by the model's module names."""
    names = {m: n for n, m in graph.model.named_modules()}
    seen, frontier = set(), list(getattr(node, "inputs", []))
    while frontier:
        nxt = []
        for n in frontier:
            if id(n) in seen:
                continue
            seen.add(id(n))
            if isinstance(n.module, nn.Module) and n.module in names:
                return f" (after layer {names[n.module]!r})"
            nxt.extend(n.inputs)
        frontier = nxt
    return ""


def _names_by_width_layer(model: nn.Module) -> dict[str, str]:
    """Map conv module names to the model's own width-manifest names (e.g. encoder.1), where it has them."""
    width_layers = getattr(model, "width_layers", None)
    if width_layers is None:
        return {}
    modules = {id(m): n for n, m in model.named_modules()}
    return {modules[id(conv)]: label for label, conv in width_layers()}


def _fill_concat_sizes(graph: tp.DependencyGraph) -> None:
    """Give every concatenation the sizes its inputs had in the trace, where Torch-Pruning would infer them from
    the layers around it (and fails when an input does not come straight from a layer: a pad, a crop, an op)."""
    for node in graph.module2node.values():
        if node.type == ops.OPTYPE.CONCAT:
            record = _RECORDS.get(node.grad_fn)
            if record is not None and record.cat_sizes is not None and record.cat_dim == 1:
                node.module.concat_sizes = list(record.cat_sizes)


def _cut_broadcast_edges(graph: tp.DependencyGraph) -> None:
    """An element-wise product or sum with a one-channel map broadcast over the channels (an attention gate's
    coefficients) leaves the map's channel out of the coupling: Torch-Pruning would tie the map's producer to the
    gated features' channels."""
    for node in list(graph.module2node.values()):
        record = _RECORDS.get(getattr(node, "grad_fn", None))
        if node.type != ops.OPTYPE.ELEMENTWISE or record is None or len(record.out_shape) < 2:
            continue
        channels = record.out_shape[1]
        if channels == 1 or 1 not in record.arg_channels:
            continue
        nexts = [fn for fn, _ in node.grad_fn.next_functions]
        for arg_index, arg_channels in enumerate(record.arg_channels):
            if arg_channels != 1 or arg_index >= len(nexts):
                continue
            for in_node in [n for n in node.inputs if n.grad_fn is nexts[arg_index]]:
                node.inputs.remove(in_node)
                in_node.outputs.remove(node)
                node.dependencies = [d for d in node.dependencies if d.target is not in_node]
                in_node.dependencies = [d for d in in_node.dependencies if d.target is not node]


def _dependency_graph(model: nn.Module, example_inputs, ignored: list) -> tp.DependencyGraph:
    """Torch-Pruning's dependency graph, traced with every op's shapes recorded; any failure inside it becomes a
    ModelError naming the op (and the layer before it) that it failed on."""
    update = tp_graph.index_mapping.update_index_mapping

    def update_with_sizes(graph):
        _fill_concat_sizes(graph)
        _cut_broadcast_edges(graph)
        return update(graph)

    tp_graph.index_mapping.update_index_mapping = update_with_sizes
    hooks = [m.register_forward_hook(_mark_inside(n)) for n, m in model.named_modules()
             if isinstance(m, _CHANNELWISE_LAYERS)]
    # In-place activations rewrite the history of the tensor they modify (a CopySlices over a view) and hide the
    # layer that made it; the trace runs them out of place, which computes the same.
    inplace = [m for m in model.modules() if getattr(m, "inplace", False) is True]
    for m in inplace:
        m.inplace = False
    layer_outputs: list[torch.Tensor] = []
    hooks += [m.register_forward_hook(lambda _m, _i, out: layer_outputs.append(out))
              for m in model.modules() if isinstance(m, (nn.modules.conv._ConvNd, nn.Linear))]
    try:
        with _OpRecorder():
            return tp.DependencyGraph().build_dependency(
                model, example_inputs=example_inputs, ignored_layers=ignored, verbose=False,
                output_transform=lambda out: _with_dead_ends(out, layer_outputs))
    except ModelError:
        raise
    except Exception as err:  # inside Torch-Pruning: a user cannot act on its traceback
        raise ModelError(f"channel groups: the dependency analysis failed{_failed_at(err, model)} "
                         f"({type(err).__name__}: {err}); leave that part of the model out of pruning "
                         f"(netadapt.exclude), or declare its op with netadapt.register_channel_rule") from err
    finally:
        tp_graph.index_mapping.update_index_mapping = update
        for hook in hooks:
            hook.remove()
        for m in inplace:
            m.inplace = True


def _with_dead_ends(out, layer_outputs: list) -> list:
    """The model's outputs, plus the outputs of layers that ran but reach no output (a head computed and
    dropped): the trace walks back from the outputs and would never see those layers, though they consume
    channels too."""
    outputs = [t for t in tp.utils.flatten_as_list(out) if isinstance(t, torch.Tensor)]
    reached = _reachable([t.grad_fn for t in outputs])
    dead = [t for t in layer_outputs if isinstance(t, torch.Tensor) and t.grad_fn is not None
            and t.grad_fn not in reached]
    # Only the last layer of a dead chain: the earlier ones are reached from it.
    inner = _reachable([fn for t in dead for fn, _ in t.grad_fn.next_functions])
    return outputs + [t for t in dead if t.grad_fn not in inner]


def _reachable(roots: list) -> set:
    seen, stack = set(), [r for r in roots if r is not None]
    while stack:
        fn = stack.pop()
        if fn is None or fn in seen:
            continue
        seen.add(fn)
        stack.extend(next_fn for next_fn, _ in fn.next_functions)
    return seen


def _failed_at(err: BaseException, model: nn.Module) -> str:
    """' at op X (after layer Y)' from the innermost frame of `err` that was handling a graph node."""
    names = {m: n for n, m in model.named_modules()}
    tb, found = err.__traceback__, None
    while tb is not None:
        for value in tb.tb_frame.f_locals.values():
            if isinstance(value, tp_graph.Node):
                found = value
        tb = tb.tb_next
    if found is None:
        return ""
    if isinstance(found.module, nn.Module) and found.module in names:
        return f" at layer {names[found.module]!r}"
    graph = type("G", (), {"model": model})()
    return f" at op {_op_name(found)}{_where(graph, found)}"


def channel_groups(model: nn.Module, example_inputs: torch.Tensor | Sequence,
                   ignored_layers: Iterable[nn.Module] = (), exclude: Sequence[str] = ()) -> list[ChannelGroup]:
    """The prunable channel groups of `model`, in forward order. Groups that feed the output are left out, and so
    is every group that touches a layer `exclude` names (module paths or glob patterns, netadapt.exclude).

    Raises UnsupportedOpError naming any op the analysis does not understand, and ModelError for a pattern that
    names no layer of the model.

        >>> model = netadapt.create_model(netadapt.config_from_dict({"input_size": [64, 64]}))
        >>> groups = netadapt.channel_groups(model, torch.zeros(1, 3, 64, 64))
        >>> [(g.name, g.width) for g in groups][:2]
        [('encoder.0', 32), ('encoder.1+decoder.4', 64)]
        >>> netadapt.channel_groups(model, torch.zeros(1, 3, 64, 64), exclude=["decoder.*"])  # encoder-only
    """
    groups, _ = analyse_groups(model, example_inputs, ignored_layers)
    if not exclude:
        return groups
    excluded_by(groups[0] if groups else ChannelGroup("", 0, ()), exclude, model)  # every pattern names a layer
    return [g for g in groups if excluded_by(g, exclude) is None]


def group_widths(model: nn.Module, example_inputs: torch.Tensor | Sequence) -> dict[str, int]:
    """Each channel group's width, by group name: the shape of a pruned network."""
    return {g.name: g.width for g in channel_groups(model, example_inputs)}


def excluded_by(group: ChannelGroup, exclude: Sequence[str], model: nn.Module | None = None) -> str | None:
    """The first `exclude` pattern that names a layer whose output channels are the group's (its producers, a
    depthwise follower, their norms), or None: an excluded layer keeps its width, though a group it consumes may
    still shrink its input. With `model`, a pattern that names no layer of it is a ModelError."""
    if model is not None:
        layers = [n for n, _ in model.named_modules() if n]
        for pattern in exclude:
            if not any(fnmatch.fnmatchcase(n, pattern) for n in layers):
                raise ModelError(f"netadapt.exclude: {pattern!r} names no layer of the model; layers are module "
                                 f"paths such as {', '.join(repr(n) for n in layers[:4])} (netadapt groups CONFIG "
                                 f"lists them), and glob patterns ('decoder.*') match them")
    widths = [m.module for m in group.members if m.prunes_output]
    for pattern in exclude:
        if any(fnmatch.fnmatchcase(layer, pattern) for layer in widths):
            return pattern
    return None


def analyse_groups(model: nn.Module, example_inputs: torch.Tensor | Sequence,
                   ignored_layers: Iterable[nn.Module] = ()) -> tuple[list[ChannelGroup], list[ChannelGroup]]:
    """Every channel group of `model`, in forward order: (the prunable ones, the ones that feed the output)."""
    if isinstance(example_inputs, torch.Tensor) and example_inputs.shape[0] == 1:
        # At batch 1, torch's CPU inference path wraps some convs in squeeze/unsqueeze, which the tracer would
        # record as separate ops; a batch of two traces the plain convolution.
        example_inputs = example_inputs.expand(2, *example_inputs.shape[1:]).contiguous()
    was_training = model.training
    try:
        graph = _dependency_graph(model, example_inputs, list(ignored_layers))
        _check_ops(graph)
    finally:
        model.train(was_training)  # tracing leaves the model in eval mode
        _RECORDS.clear()
        _INSIDE.clear()
    names = {m: n for n, m in model.named_modules()}
    labels = _names_by_width_layer(model)
    order = {n: i for i, n in enumerate(names.values())}
    groups, fixed = [], []
    for tp_group in graph.get_all_groups(root_module_types=_ROOTS):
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
        if not members:
            continue
        width = len(tp_group.items[0].root_idxs)
        producers = [m.module for m in members if m.action in _PRODUCER_ACTIONS] or [members[0].module]
        producers.sort(key=lambda n: order[n])
        name = "+".join(labels.get(p, p) for p in producers)
        multiple = 1
        for m in members:
            module = model.get_submodule(m.module)
            if isinstance(module, nn.GroupNorm):
                multiple = math.lcm(multiple, module.num_groups)
        (fixed if feeds_output else groups).append(
            ChannelGroup(name=name, width=width, members=tuple(members), multiple_of=multiple))

    def first_layer(g: ChannelGroup) -> int:
        return min(order[m.module] for m in g.members if m.action in _PRODUCER_ACTIONS or m is g.members[0])

    return sorted(groups, key=first_layer), sorted(fixed, key=first_layer)


def _weight_slices(module: nn.Module, member: GroupMember, locals_: list[int]) -> list[torch.Tensor]:
    weight = getattr(module, "weight", None)
    if weight is None or not isinstance(module, (nn.modules.conv._ConvNd, nn.Linear)):
        return []  # norms, PReLU: not filters; NetAdapt ranks channels by their filters
    transposed = isinstance(module, nn.modules.conv._ConvTransposeNd)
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
        if keep % group.multiple_of:
            raise ValueError(f"prune_group: keep={keep} for group {group.name}, whose GroupNorm has "
                             f"{group.multiple_of} groups: keep a multiple of {group.multiple_of}")
        importance = channel_importance(model, group)
        if group.multiple_of > 1:
            return _keep_per_norm_group(importance, group.multiple_of, keep)
        ranked = torch.argsort(importance, descending=True, stable=True).tolist()
        return sorted(_keep_every_producer(group, ranked, keep))
    kept = sorted(set(int(i) for i in keep))
    if not kept or kept[0] < 0 or kept[-1] >= group.width:
        raise ValueError(f"prune_group: channel indices must lie in 0..{group.width - 1} for group {group.name}")
    return kept


def _keep_per_norm_group(importance: torch.Tensor, groups: int, keep: int) -> list[int]:
    """The largest-norm keep / groups channels of each run of width / groups consecutive channels, so each of
    GroupNorm's groups stays a group (it normalises consecutive channels together)."""
    size, per = len(importance) // groups, keep // groups
    kept = []
    for g in range(groups):
        block = importance[g * size:(g + 1) * size]
        kept += [g * size + int(i) for i in torch.argsort(block, descending=True, stable=True)[:per]]
    return sorted(kept)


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
            try:
                member.handler(model.get_submodule(member.module), local)
            except Exception as err:  # inside Torch-Pruning's surgery: name the layer, not its traceback
                raise ModelError(f"prune_group: pruning group {group.name} failed at layer {member.module!r} "
                                 f"({member.action}: {type(err).__name__}: {err}); leave it out of pruning "
                                 f"(netadapt.exclude)") from err
    return kept


def shares_channel_axes(groups: Sequence[ChannelGroup]) -> bool:
    """Whether two of `groups` cut one layer's channel axis (a concatenation's consumer): then a cut of one moves
    the other's indices, and each cut needs a fresh analysis; else one analysis serves every cut."""
    axes = [axis for g in groups for axis in dict.fromkeys((m.module, m.action) for m in g.members)]
    return len(axes) != len(set(axes))


def pruned_copy(model: nn.Module, group: ChannelGroup, keep: int | Sequence[int]) -> nn.Module:
    """A deep copy of `model` with `group` pruned; the original is untouched."""
    clone = copy.deepcopy(model)
    prune_group(clone, group, keep)
    return clone


def pruned_to_widths(model: nn.Module, example_inputs: torch.Tensor | Sequence,
                     widths: dict[str, int]) -> nn.Module:
    """A deep copy of `model` with each named group pruned (by L2 norm) to the given width, in the given order.

    A width at or above the group's own leaves it as it is; a name that is not one of the model's groups is an
    error that lists them.
    """
    clone = copy.deepcopy(model)
    found = channel_groups(clone, example_inputs)
    shared = shares_channel_axes(found)
    groups = {g.name: g for g in found}
    for name, width in widths.items():
        if name not in groups:
            raise ModelError(f"pruned_to_widths: no channel group {name!r} in this model; its groups: "
                             f"{', '.join(groups)}")
        if width < groups[name].width:
            prune_group(clone, groups[name], width)
            if shared:  # a cut moved another group's indices on a shared axis: analyse again
                groups = {g.name: g for g in channel_groups(clone, example_inputs)}
    return clone
