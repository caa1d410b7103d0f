"""ONNX export and ONNX Runtime timing: whole models (what a deployment runs) and single layer signatures.

Whole models go through torch's TorchScript exporter (opset 17): BatchNorm is folded into the convs at export
and ONNX Runtime fuses ReLU/Clip into them, so one conv signature is one runtime kernel. Signature models are
written directly with `onnx.helper` in the same form, so building a table needs no tracing or export.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np
import torch
from onnx import TensorProto, helper, numpy_helper
from torch import nn

from netadapt.errors import ConfigError
from netadapt.io import atomic_path
from netadapt.latency.runtimes.ort_timer import Timing, time_models
from netadapt.latency.signatures import LayerSignature

__all__ = ["OPSET", "export_onnx", "export_onnx_file", "signature_onnx", "ort_providers", "time_onnx_models", "Timing"]

OPSET = 17


def export_onnx(model: nn.Module, input_size: tuple[int, int], in_channels: int = 3, batch: int = 1) -> bytes:
    """The model in eval mode as ONNX bytes, static shapes, batch `batch`."""
    was_training = model.training
    model.eval()
    buffer = io.BytesIO()
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            device = next(model.parameters()).device
            dummy = torch.zeros(batch, in_channels, *input_size, device=device)
            torch.onnx.export(model, (dummy,), buffer, dynamo=False, opset_version=OPSET,
                              input_names=["input"], output_names=["output"], do_constant_folding=True)
    finally:
        model.train(was_training)
    return buffer.getvalue()


def _const(name: str, values: np.ndarray) -> TensorProto:
    return numpy_helper.from_array(np.ascontiguousarray(values), name)


def export_onnx_file(model: nn.Module, input_size: tuple[int, int], path: str | Path) -> Path:
    """Write `model` as ONNX to `path` atomically and return the path."""
    data = export_onnx(model, input_size)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def signature_onnx(sig: LayerSignature, seed: int = 0) -> bytes:
    """A one-kernel ONNX model for a signature, in the form the exporter gives the same layer."""
    rng = np.random.default_rng(seed)
    shape_in = [sig.batch, sig.in_channels, sig.height, sig.width]
    inputs = [helper.make_tensor_value_info("x", TensorProto.FLOAT, shape_in)]
    nodes, inits = [], []
    if sig.op in ("conv", "deconv"):
        nodes += _conv_nodes(sig, rng, inits)
    elif sig.op == "resize":
        inits.append(_const("scales", np.array([1, 1, 2, 2], np.float32)))
        nodes.append(helper.make_node("Resize", ["x", "", "scales"], ["y"], mode="nearest",
                                      coordinate_transformation_mode="asymmetric", nearest_mode="floor"))
    elif sig.op in ("add", "mul"):
        if sig.fused == "bcast":  # a product with a one-channel map, a constant as in an unpooling mask
            inits.append(_const("m", rng.standard_normal((1, 1, sig.height, sig.width)).astype(np.float32)))
            second = "m"
        else:
            inputs.append(helper.make_tensor_value_info("x2", TensorProto.FLOAT, shape_in))
            second = "x2"
        nodes.append(helper.make_node(sig.op.capitalize(), ["x", second], ["y"]))
    elif sig.op == "concat":
        shape_second = [sig.batch, sig.out_channels, sig.height, sig.width]
        inputs.append(helper.make_tensor_value_info("x2", TensorProto.FLOAT, shape_second))
        nodes.append(helper.make_node("Concat", ["x", "x2"], ["y"], axis=1))
    elif sig.op == "act":
        nodes += _activation_nodes(sig.fused, "x", inits)
    elif sig.op == "maxpool":
        pad = (sig.kernel - 1) // 2
        nodes.append(helper.make_node("MaxPool", ["x"], ["y"], kernel_shape=[sig.kernel] * 2,
                                      strides=[sig.stride] * 2, pads=[pad] * 4))
    else:
        raise ConfigError(f"signature {sig.label()}: no ONNX form for op {sig.op!r} (known: conv, deconv, resize, "
                          f"add, mul, concat, act, maxpool)")
    output = helper.make_tensor_value_info("y", TensorProto.FLOAT, None)
    graph = helper.make_graph(nodes, "signature", inputs, [output], initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="netadapt")
    return model.SerializeToString()


def _activation_nodes(fused: str, source: str, inits: list) -> list:
    """Relu or Clip(0, 6) from `source` to "y", as the exporter writes nn.ReLU and nn.ReLU6."""
    act = [f for f in fused.split("+") if f in ("relu", "relu6")]
    if act == ["relu"]:
        return [helper.make_node("Relu", [source], ["y"])]
    if act == ["relu6"]:
        inits += [_const("lo", np.array(0.0, np.float32)), _const("hi", np.array(6.0, np.float32))]
        return [helper.make_node("Clip", [source, "lo", "hi"], ["y"])]
    return []


def _conv_nodes(sig: LayerSignature, rng: np.random.Generator, inits: list) -> list:
    """A Conv ('same' padding) or a ConvTranspose (output stride x input), then its fused activation."""
    k = sig.kernel
    if sig.op == "conv":
        weight_shape = (sig.out_channels, sig.in_channels // sig.groups, k, k)
        pads, extra = [k // 2] * 4, {}
    else:
        output_padding = (k - sig.stride) % 2
        pad = (k - sig.stride + output_padding) // 2
        weight_shape = (sig.in_channels, sig.out_channels // sig.groups, k, k)
        pads, extra = [pad] * 4, {"output_padding": [output_padding] * 2}
    inits.append(_const("w", rng.standard_normal(weight_shape).astype(np.float32) * 0.05))
    conv_inputs = ["x", "w"]
    if {"bn", "bias"} & set(sig.fused.split("+")):  # a folded BatchNorm leaves a bias behind
        inits.append(_const("b", rng.standard_normal(sig.out_channels).astype(np.float32)))
        conv_inputs.append("b")
    tail = _activation_nodes(sig.fused, "c", inits)
    op = "Conv" if sig.op == "conv" else "ConvTranspose"
    conv = helper.make_node(op, conv_inputs, ["c" if tail else "y"], kernel_shape=[k, k], strides=[sig.stride] * 2,
                            pads=pads, group=sig.groups, **extra)
    return [conv] + tail


def ort_providers(device: str) -> str:
    """The ONNX Runtime execution provider for a device; cuda needs onnxruntime-gpu."""
    import onnxruntime as ort

    provider = {"cpu": "CPUExecutionProvider", "cuda": "CUDAExecutionProvider"}[device]
    if provider not in ort.get_available_providers():
        raise ConfigError(f"resource.device: {device} needs the {provider} of ONNX Runtime, which this install "
                          f"lacks (available: {', '.join(ort.get_available_providers())}); install "
                          f"onnxruntime-gpu or use resource.device=cpu")
    return provider


def time_onnx_models(models: list[bytes], threads: int, device: str = "cpu", warmup: int = 5, repeats: int = 50,
                     rounds: int = 5, clock: str = "wall") -> list[Timing]:
    """Time ONNX models interleaved in one process (one runtime only: never mix with torch timing).

    clock="wall" times session.run; clock="kernel" reports the profiler's kernel time without layout reorders.
    """
    return time_models(models, threads, ort_providers(device), warmup=warmup, repeats=repeats, rounds=rounds,
                       clock=clock)


def onnx_block_timer(model: bytes, threads: int, device: str = "cpu", warmup: int = 5):
    """A paired comparison's block timer for an ONNX model: `block(calls)` -> median wall ms of `calls` calls."""
    from netadapt.latency.runtimes.ort_timer import block_timer, make_session

    return block_timer(make_session(model, threads, ort_providers(device)), warmup=warmup)
