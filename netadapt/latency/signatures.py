"""Layer signatures: the unit a latency table times, and tracing a model into a list of them.

A signature is what ONNX Runtime executes as one kernel in the exported model: a conv with its BatchNorm folded
in and its ReLU/ReLU6 fused (`fused="bn+relu6"`; a bias without BatchNorm is `"bias"`), a nearest x2 upsample
(`op="resize"`), an element-wise add
of two tensors (`op="add"`), or a channel concatenation of two tensors (`op="concat"`; there `in_channels` and
`out_channels` are the channels of the first and the second input, the output has their sum). Channels, kernel,
stride, groups, input H x W and batch identify it. Any other op in a traced model is an error: a table that
silently skipped it would count it as 0 ms.
"""

from __future__ import annotations

import dataclasses
import operator
from dataclasses import dataclass
from typing import Any, Callable

import torch
import torch.nn.functional as F
from torch import fx, nn
from torch.fx.passes.shape_prop import ShapeProp

from netadapt.errors import ModelError

__all__ = ["LayerSignature", "SIGNATURE_FIELDS", "trace_signatures", "WidthsTemplate", "widths_template"]

SIGNATURE_FIELDS = ("op", "in_channels", "out_channels", "kernel", "stride", "groups", "height", "width", "batch",
                    "fused")


@dataclass(frozen=True)
class LayerSignature:
    """One runtime kernel: `op` is conv, resize, add or concat; height/width are the input's spatial size."""

    op: str
    in_channels: int
    out_channels: int
    kernel: int = 1
    stride: int = 1
    groups: int = 1
    height: int = 1
    width: int = 1
    batch: int = 1
    fused: str = ""

    @property
    def depthwise(self) -> bool:
        return self.op == "conv" and self.groups > 1 and self.groups == self.in_channels == self.out_channels

    def family(self) -> tuple:
        """What must match exactly for two signatures to share an interpolation grid (all but the channels)."""
        groups = "dw" if self.depthwise else self.groups
        return (self.op, self.kernel, self.stride, groups, self.height, self.width, self.batch, self.fused)

    def label(self) -> str:
        g = "dw" if self.depthwise else f"g{self.groups}"
        fused = f"+{self.fused}" if self.fused else ""
        if self.op == "concat":
            return f"concat {self.in_channels}+{self.out_channels} @{self.height}x{self.width} b{self.batch}"
        return (f"{self.op}{fused} {self.in_channels}->{self.out_channels} k{self.kernel} s{self.stride} {g} "
                f"@{self.height}x{self.width} b{self.batch}")

    def to_row(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_row(cls, row: dict[str, Any]) -> "LayerSignature":
        ints = {f: int(row[f]) for f in SIGNATURE_FIELDS if f not in ("op", "fused")}
        return cls(op=str(row["op"]), fused=str(row.get("fused") or ""), **ints)


_ACTIVATIONS = {nn.ReLU: "relu", nn.ReLU6: "relu6"}
_ADD_TARGETS = (operator.add, operator.iadd, torch.add)
_CAT_TARGETS = (torch.cat, torch.concat)


def _channel_concat_inputs(node: fx.Node) -> list[fx.Node] | None:
    """The two inputs of a `torch.cat([a, b], dim=1)` node, or None if it is not one."""
    tensors = node.args[0] if node.args else node.kwargs.get("tensors")
    dim = node.args[1] if len(node.args) > 1 else node.kwargs.get("dim", 0)
    if not isinstance(tensors, (list, tuple)) or len(tensors) != 2 or not all(isinstance(t, fx.Node) for t in tensors):
        return None
    return list(tensors) if dim in (1, -3) else None


def _shape(node: fx.Node) -> tuple[int, ...]:
    meta = node.meta.get("tensor_meta")
    if meta is None:
        raise ModelError(f"trace: no shape recorded for node {node.name}")
    return tuple(meta.shape)


def _sole_user(node: fx.Node, modules: dict[str, nn.Module], kinds: tuple[type, ...]) -> fx.Node | None:
    users = list(node.users)
    if len(users) == 1 and users[0].op == "call_module" and isinstance(modules[users[0].target], kinds):
        return users[0]
    return None


def _conv_signature(node: fx.Node, conv: nn.Conv2d, modules: dict[str, nn.Module],
                    consumed: set[fx.Node]) -> LayerSignature:
    if conv.kernel_size[0] != conv.kernel_size[1] or conv.stride[0] != conv.stride[1] or conv.dilation != (1, 1):
        raise ModelError(f"trace: {node.target}: only square kernels and strides, no dilation, are tabulated")
    if conv.padding != ((conv.kernel_size[0] - 1) // 2,) * 2:
        raise ModelError(f"trace: {node.target}: only 'same' padding (kernel // 2) is tabulated")
    fused, tail = [], node
    bn = _sole_user(tail, modules, (nn.BatchNorm2d,))
    if bn is not None:
        fused.append("bn")
        consumed.add(bn)
        tail = bn
    elif conv.bias is not None:
        fused.append("bias")
    act = _sole_user(tail, modules, tuple(_ACTIVATIONS))
    if act is not None:
        fused.append(_ACTIVATIONS[type(modules[act.target])])
        consumed.add(act)
    n, c, h, w = _shape(node.args[0])
    return LayerSignature("conv", c, conv.out_channels, conv.kernel_size[0], conv.stride[0], conv.groups, h, w, n,
                          "+".join(fused))


def _is_nearest_x2(node: fx.Node) -> bool:
    kwargs = dict(node.kwargs)
    scale = kwargs.get("scale_factor", node.args[2] if len(node.args) > 2 else None)
    mode = kwargs.get("mode", node.args[3] if len(node.args) > 3 else "nearest")
    return mode == "nearest" and scale in (2, 2.0, (2, 2), (2.0, 2.0))


def trace_signatures(model: nn.Module, input_size: tuple[int, int], in_channels: int = 3) -> list[LayerSignature]:
    """The signatures of one batch-1 forward pass, in execution order; an op without a signature is an error."""
    was_training = model.training
    model.eval()
    try:
        graph = fx.symbolic_trace(model)
        param = next(model.parameters(), None)
        device = param.device if param is not None else torch.device("cpu")
        with torch.no_grad():
            ShapeProp(graph).propagate(torch.zeros(1, in_channels, *input_size, device=device))
    except ModelError:
        raise
    except Exception as err:  # fx cannot trace every model; say so instead of guessing its layers
        raise ModelError(f"trace: torch.fx could not trace {type(model).__name__} ({err}); "
                         f"pass the model's signatures explicitly") from None
    finally:
        model.train(was_training)
    modules = dict(graph.named_modules())
    consumed: set[fx.Node] = set()
    out: list[LayerSignature] = []
    for node in graph.graph.nodes:
        if node.op in ("placeholder", "output", "get_attr") or node in consumed:
            continue
        module = modules.get(node.target) if node.op == "call_module" else None
        if isinstance(module, nn.Conv2d):
            out.append(_conv_signature(node, module, modules, consumed))
        elif node.op == "call_function" and node.target is F.interpolate and _is_nearest_x2(node):
            n, c, h, w = _shape(node.args[0])
            out.append(LayerSignature("resize", c, c, 1, 1, 1, h, w, n))
        elif node.op == "call_function" and node.target in _ADD_TARGETS and all(
                isinstance(a, fx.Node) for a in node.args[:2]):
            n, c, h, w = _shape(node)
            out.append(LayerSignature("add", c, c, 1, 1, 1, h, w, n))
        elif node.op == "call_function" and node.target in _CAT_TARGETS and _channel_concat_inputs(node):
            first, second = (_shape(t) for t in _channel_concat_inputs(node))
            out.append(LayerSignature("concat", first[1], second[1], 1, 1, 1, first[2], first[3], first[0]))
        else:
            what = type(module).__name__ if module is not None else getattr(node.target, "__name__", node.target)
            raise ModelError(f"trace: node {node.name} ({what}) has no latency-table signature (tabulated: conv "
                             f"with optional BatchNorm and ReLU/ReLU6, nearest x2 interpolate, add, concat of two "
                             f"tensors on channels); extend "
                             f"netadapt.latency.signatures or time this model with resource.oracle=latency")
    return out


@dataclass(frozen=True)
class WidthsTemplate:
    """A model's signatures with each channel count tied to a `widths` index, for tracing-free prediction.

    `slots[i] = (in_slot, out_slot)`: an index into widths, or -1 when the count is fixed (then the traced
    value stands).
    """

    signatures: tuple[LayerSignature, ...]
    slots: tuple[tuple[int, int], ...]

    def signatures_for(self, widths: tuple[int, ...] | list[int]) -> list[LayerSignature]:
        """The signatures of the same model built with `widths` (no tracing, no model)."""
        out = []
        for sig, (si, so) in zip(self.signatures, self.slots):
            cin = widths[si] if si >= 0 else sig.in_channels
            cout = widths[so] if so >= 0 else sig.out_channels
            groups = cin if sig.groups > 1 and sig.groups == sig.in_channels else sig.groups
            out.append(dataclasses.replace(sig, in_channels=cin, out_channels=cout, groups=groups))
        return out


def _probe_widths(widths: tuple[int, ...], couple: Callable[[list[int]], list[int]]) -> list[int]:
    # distinct odd counts far above every real width, so each traced count names exactly one width slot
    base = max(widths) * 8 + 10001
    return couple([base + 2 * i for i in range(len(widths))])


def widths_template(build: Callable[[tuple[int, ...]], nn.Module], widths: tuple[int, ...],
                    input_size: tuple[int, int], couple: Callable[[list[int]], list[int]] = lambda w: w
                    ) -> WidthsTemplate:
    """Trace `build(probe_widths)` once and record which width slot each channel count comes from.

    `couple` makes a width list valid for the model (e.g. equal widths across a skip-add); the probe widths
    are distinct, so a traced count equal to probe[i] is width slot i.
    """
    probe = _probe_widths(widths, couple)
    with torch.device("meta"):  # shapes only: no weights are allocated, so wide probes cost nothing
        probe_model, model = build(tuple(probe)), build(tuple(widths))
    traced = trace_signatures(probe_model, input_size)
    index = {}
    for i, value in enumerate(probe):
        index.setdefault(value, i)
    slots = tuple((index.get(s.in_channels, -1), index.get(s.out_channels, -1)) for s in traced)
    actual = trace_signatures(model, input_size)
    return WidthsTemplate(tuple(actual), slots)
