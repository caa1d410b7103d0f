"""A model's layer signatures read from its exported ONNX graph: what ONNX Runtime executes.

The model is exported as a deployment would export it (netadapt.latency.runtimes.onnx), then given ONNX
Runtime's basic graph optimisations (constants folded, BatchNorm folded into convs, no-ops such as Dropout and
Identity removed) and shape inference. Each remaining node becomes one signature (netadapt.latency.signatures),
a ReLU or ReLU6 right after a conv or transposed conv joining it, as the runtime fuses them. No torch.fx tracing:
any forward that exports prices, whatever Python it is written in. An op without a signature is an error naming
the node (its name carries the module path) and the fix.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
from torch import nn

from netadapt.errors import ModelError
from netadapt.latency.signatures import LayerSignature

__all__ = ["trace_signatures", "graph_signatures"]

_SUPPORTED = ("Conv and ConvTranspose (with BatchNorm folded, ReLU/ReLU6 fused), nearest x2 Resize, Add and Mul "
              "(same shape, or Mul by a one-channel map), Concat of two tensors on channels, Relu, Clip(0, 6), "
              "MaxPool")
_FIX = ("price this model with resource.oracle=latency (measured), or extend netadapt.latency.onnx_graph with a "
        "signature for it")


def trace_signatures(model: nn.Module, input_size: tuple[int, int], in_channels: int = 3) -> list[LayerSignature]:
    """The signatures of `model` at batch 1 and `input_size`, in execution order; an op without one is an error."""
    from netadapt.latency.runtimes.onnx import export_onnx

    try:
        data = export_onnx(model, input_size, in_channels)  # restores the model's training mode itself
    except ModelError:
        raise
    except Exception as err:  # an export failure is the model's: say which and what to do
        raise ModelError(f"latency signatures: {type(model).__name__} does not export to ONNX "
                         f"({str(err).splitlines()[0] if str(err) else type(err).__name__}); {_FIX}") from None
    return graph_signatures(_optimised(data))


def _optimised(data: bytes):
    """The model after ONNX Runtime's basic optimisations, with every tensor's shape inferred."""
    import onnx
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
    options.log_severity_level = 3
    with tempfile.TemporaryDirectory(prefix="netadapt-graph-") as folder:
        path = os.path.join(folder, "optimised.onnx")
        options.optimized_model_filepath = path
        ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
        graph = onnx.load(path)
    return onnx.shape_inference.infer_shapes(graph)


class _Graph:
    """Shapes, constants and consumers of an ONNX graph, for reading nodes."""

    def __init__(self, model):
        from onnx import numpy_helper

        g = model.graph
        self.constants = {t.name: numpy_helper.to_array(t) for t in g.initializer}
        for node in g.node:
            if node.op_type == "Constant":
                for attr in node.attribute:
                    if attr.name == "value":
                        self.constants[node.output[0]] = numpy_helper.to_array(attr.t)
        self.shapes: dict[str, tuple[int, ...]] = {}
        for info in list(g.input) + list(g.value_info) + list(g.output):
            dims = info.type.tensor_type.shape.dim
            if dims and all(d.HasField("dim_value") for d in dims):
                self.shapes[info.name] = tuple(d.dim_value for d in dims)
        self.consumers: dict[str, list] = {}
        for node in g.node:
            for name in node.input:
                self.consumers.setdefault(name, []).append(node)
        self.outputs = {o.name for o in g.output}
        self.nodes = list(g.node)

    def shape(self, name: str, node) -> tuple[int, ...]:
        if name in self.constants:
            return tuple(self.constants[name].shape)
        if name not in self.shapes:
            raise ModelError(f"latency signatures: node {node.name or node.op_type} ({node.op_type}): the shape of "
                             f"{name!r} is not static; export the model with a fixed input size")
        return self.shapes[name]

    def sole_consumer(self, name: str):
        users = self.consumers.get(name, [])
        return users[0] if len(users) == 1 and name not in self.outputs else None


def _attrs(node) -> dict:
    from onnx import helper

    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def _unsupported(node, why: str = "") -> ModelError:
    reason = f": {why}" if why else ""
    return ModelError(f"latency signatures: node {node.name or node.op_type} ({node.op_type}) has no latency-table "
                      f"signature{reason} (tabulated: {_SUPPORTED}); {_FIX}")


def _activation(graph: _Graph, node) -> str | None:
    """"relu" or "relu6" for a Relu or a Clip to [0, 6], else None."""
    if node.op_type == "Relu":
        return "relu"
    if node.op_type == "Clip":
        attrs = _attrs(node)  # opset < 11 keeps the bounds as attributes, later ones as inputs
        bounds = [attrs.get("min"), attrs.get("max")]
        for i, name in enumerate(list(node.input[1:3])):
            if name in graph.constants:
                bounds[i] = float(np.asarray(graph.constants[name]).reshape(-1)[0])
        if bounds == [0.0, 6.0]:
            return "relu6"
    return None


def _conv(graph: _Graph, node, consumed: set[int]) -> LayerSignature:
    a = _attrs(node)
    weight = graph.shape(node.input[1], node)
    kernel = a.get("kernel_shape", list(weight[2:]))
    strides = a.get("strides", [1, 1])
    dilations = a.get("dilations", [1, 1])
    pads = a.get("pads", [0, 0, 0, 0])
    if len(kernel) != 2:
        raise _unsupported(node, f"a {len(kernel)}-d kernel (2-d convs are tabulated)")
    if kernel[0] != kernel[1] or strides[0] != strides[1] or any(d != 1 for d in dilations):
        raise _unsupported(node, f"kernel {list(kernel)}, strides {list(strides)}, dilations {list(dilations)} "
                                 f"(square kernels and strides, no dilation)")
    groups = int(a.get("group", 1))
    n, c, h, w = graph.shape(node.input[0], node)
    if node.op_type == "Conv":
        if list(pads) != [(kernel[0] - 1) // 2] * 4:
            raise _unsupported(node, f"pads {list(pads)} ('same' padding, kernel // 2, is tabulated)")
        op, cout = "conv", int(weight[0])
    else:
        out = graph.shape(node.output[0], node)
        if out[2:] != (h * strides[0], w * strides[1]):
            raise _unsupported(node, f"output {out[2]}x{out[3]} from {h}x{w} (a transposed conv whose output is "
                                     f"stride x its input is tabulated)")
        op, cout = "deconv", int(weight[1]) * groups
    fused = ["bias"] if len(node.input) > 2 and node.input[2] else []
    tail = node.output[0]
    follower = graph.sole_consumer(tail)
    act = _activation(graph, follower) if follower is not None else None
    if act is not None:
        fused.append(act)
        consumed.add(id(follower))
    return LayerSignature(op, int(c), cout, int(kernel[0]), int(strides[0]), groups, int(h), int(w), int(n),
                          "+".join(fused))


def _resize(graph: _Graph, node) -> LayerSignature:
    a = _attrs(node)
    n, c, h, w = graph.shape(node.input[0], node)
    out = graph.shape(node.output[0], node)
    mode = a.get("mode", b"nearest")
    mode = mode.decode() if isinstance(mode, bytes) else mode
    if mode != "nearest" or out != (n, c, 2 * h, 2 * w):
        raise _unsupported(node, f"mode {mode!r}, {h}x{w} -> {out[2]}x{out[3]} (nearest x2 is tabulated)")
    return LayerSignature("resize", int(c), int(c), 1, 1, 1, int(h), int(w), int(n))


def _binary(graph: _Graph, node) -> LayerSignature:
    first, second = (graph.shape(name, node) for name in node.input[:2])
    out = graph.shape(node.output[0], node)
    if len(out) != 4:
        raise _unsupported(node, f"a {len(out)}-d output (NCHW tensors are tabulated)")
    n, c, h, w = out
    op = node.op_type.lower()
    if first == second == out and not any(name in graph.constants for name in node.input[:2]):
        return LayerSignature(op, c, c, 1, 1, 1, h, w, n)
    other = second if first == out else first
    if op == "mul" and len(other) == 4 and other[1] == 1 and (first == out or second == out):
        return LayerSignature("mul", c, c, 1, 1, 1, h, w, n, "bcast")
    raise _unsupported(node, f"shapes {list(first)} and {list(second)} (two tensors of one shape, or a product with "
                             f"a one-channel map, are tabulated)")


def _concat(graph: _Graph, node) -> LayerSignature:
    axis = _attrs(node).get("axis", 0)
    shapes = [graph.shape(name, node) for name in node.input]
    if len(shapes) != 2 or axis not in (1, -3) or any(len(s) != 4 for s in shapes):
        raise _unsupported(node, f"{len(shapes)} inputs on axis {axis} (two NCHW tensors on channels are "
                                 f"tabulated)")
    (n, c1, h, w), (_, c2, _, _) = shapes
    return LayerSignature("concat", c1, c2, 1, 1, 1, h, w, n)


def _maxpool(graph: _Graph, node) -> LayerSignature:
    a = _attrs(node)
    kernel, strides = a.get("kernel_shape", [1, 1]), a.get("strides", [1, 1])
    if len(kernel) != 2 or kernel[0] != kernel[1] or strides[0] != strides[1]:
        raise _unsupported(node, f"kernel {list(kernel)}, strides {list(strides)} (square 2-d pooling is "
                                 f"tabulated)")
    n, c, h, w = graph.shape(node.input[0], node)
    return LayerSignature("maxpool", c, c, int(kernel[0]), int(strides[0]), 1, h, w, n)


def graph_signatures(model) -> list[LayerSignature]:
    """The signatures of an optimised, shape-inferred ONNX model (see `trace_signatures`), in node order."""
    graph = _Graph(model)
    consumed: set[int] = set()
    out: list[LayerSignature] = []
    for node in graph.nodes:
        if id(node) in consumed or node.op_type == "Constant":
            continue
        kind = node.op_type
        if kind in ("Conv", "ConvTranspose"):
            out.append(_conv(graph, node, consumed))
        elif kind == "Resize":
            out.append(_resize(graph, node))
        elif kind in ("Add", "Mul"):
            out.append(_binary(graph, node))
        elif kind == "Concat":
            out.append(_concat(graph, node))
        elif kind == "MaxPool":
            out.append(_maxpool(graph, node))
        elif kind in ("Relu", "Clip") and _activation(graph, node) is not None:
            shape = graph.shape(node.input[0], node)
            if len(shape) != 4:
                raise _unsupported(node, f"a {len(shape)}-d input (NCHW tensors are tabulated)")
            n, c, h, w = shape
            out.append(LayerSignature("act", c, c, 1, 1, 1, h, w, n, _activation(graph, node)))
        else:
            raise _unsupported(node)
    return out
