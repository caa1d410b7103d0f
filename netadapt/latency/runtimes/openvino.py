"""OpenVINO timing on this CPU, batch 1: the same ONNX a deployment ships, compiled by OpenVINO's CPU plugin.

Each model is compiled with the latency hint and the configured thread count (INFERENCE_NUM_THREADS), what a
latency-bound deployment asks for; everything else is OpenVINO's default, including the inference precision it
picks for this CPU (recorded beside the version). Whole networks are timed on the wall clock of a synchronous
`infer()` with inputs set once, interleaved in rounds like ONNX Runtime sessions. Signatures may be timed on
the kernel clock instead: the per-node times of OpenVINO's performance counters summed over the executed
nodes, reorders and the graph's inputs and outputs excluded, one model at a time (as ONNX Runtime's kernel clock).

Needs the optional extra: `pip install 'netadapt[openvino]'`.
"""

from __future__ import annotations

import functools
import os
import tempfile
import time
from typing import Any, Callable

import numpy as np

from netadapt.errors import ConfigError
from netadapt.latency.runtimes.ort_timer import Timing, summarize

__all__ = ["openvino_missing", "openvino_version", "compile_onnx", "time_openvino_models", "openvino_samples",
           "openvino_block_timer", "EXCLUDED_NODE_TYPES"]

INSTALL_HINT = "the openvino package is not installed; pip install 'netadapt[openvino]' (or openvino)"
# Nodes that move or reformat data at a lone kernel's edges, and the graph's ends: not the layer's work.
EXCLUDED_NODE_TYPES = frozenset({"Reorder", "Parameter", "Result", "Input", "Output", "Convert"})


def openvino_missing() -> str | None:
    """None when openvino imports here, else the install hint."""
    try:
        import openvino  # noqa: F401
    except ImportError:
        return INSTALL_HINT
    return None


def _ov():
    try:
        import openvino
    except ImportError:
        raise ConfigError(f"resource.backend: openvino: {INSTALL_HINT}") from None
    return openvino


def _device(device: str) -> str:
    if device != "cpu":
        raise ConfigError(f"resource.device: {device}: the openvino backend times this machine's CPU; use "
                          f"resource.device=cpu")
    return "CPU"


@functools.lru_cache(maxsize=1)
def _core():
    """One OpenVINO Core per process, as OpenVINO intends: every compiled model and request made here is owned
    by it, and it outlives them."""
    return _ov().Core()


def openvino_version() -> str:
    """OpenVINO's version and the inference precision its CPU plugin picks here, e.g. "2026.5.0 (bf16)" on a CPU
    with bfloat16 support: latencies measured under it are that precision's."""
    ov = _ov()
    precision = _core().get_property("CPU", "INFERENCE_PRECISION_HINT")
    name = precision.get_type_name() if hasattr(precision, "get_type_name") else str(precision)
    return f"{ov.__version__.split('-')[0]} ({name})"


def compile_onnx(model: bytes, threads: int, device: str = "cpu", profile: bool = False) -> Any:
    """ONNX bytes compiled for the CPU with the latency hint and `threads` inference threads."""
    core = _core()
    handle, path = tempfile.mkstemp(suffix=".onnx", prefix="netadapt-ov-")
    try:
        with os.fdopen(handle, "wb") as fh:
            fh.write(model)
        network = core.read_model(path)
    finally:
        os.remove(path)
    config = {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_NUM_THREADS": int(threads)}
    if profile:
        config["PERF_COUNT"] = True
    return core.compile_model(network, _device(device), config)


def _request(compiled: Any, seed: int = 0) -> Any:
    """An infer request with random float32 inputs of the model's static shapes set once."""
    ov = _ov()
    rng = np.random.default_rng(seed)
    request = compiled.create_infer_request()
    for port in compiled.inputs:
        shape = [int(d) for d in port.get_shape()]
        request.set_tensor(port, ov.Tensor(rng.standard_normal(shape).astype(np.float32)))
    return request


def _timed(request: Any) -> float:
    start = time.perf_counter_ns()
    request.infer()
    return (time.perf_counter_ns() - start) / 1e6


def openvino_samples(models: list[bytes], threads: int, device: str = "cpu", warmup: int = 5, repeats: int = 50,
                     rounds: int = 5, block_warmup: int = 2) -> list[list[list[float]]]:
    """Wall-time samples [model][round][call] in ms: every model warmed up, then each round runs every model for
    `block_warmup` untimed and its share of `repeats` timed calls."""
    requests = [_request(compile_onnx(m, threads, device), i) for i, m in enumerate(models)]
    for request in requests:
        for _ in range(warmup):
            request.infer()
    samples: list[list[list[float]]] = [[] for _ in requests]
    per_round = [repeats // rounds + (1 if r < repeats % rounds else 0) for r in range(rounds)]
    for count in per_round:
        for request, out in zip(requests, samples):
            for _ in range(block_warmup):
                request.infer()
            out.append([_timed(request) for _ in range(count)])
    return samples


def _kernel_ms(request: Any) -> float:
    """The summed real time in ms of the last call's executed nodes other than EXCLUDED_NODE_TYPES."""
    total = 0.0
    for info in request.profiling_info:
        if info.node_type in EXCLUDED_NODE_TYPES or not str(info.status).endswith("EXECUTED"):
            continue  # layout moves, the graph's ends, and nodes not run or optimized out
        total += info.real_time.total_seconds() * 1000.0
    return total


def time_openvino_models(models: list[bytes], threads: int, device: str = "cpu", warmup: int = 5,
                         repeats: int = 50, rounds: int = 5, clock: str = "wall") -> list[Timing]:
    """Time ONNX models under OpenVINO: on the wall clock interleaved in rounds; on the kernel clock one model
    at a time, all its calls back to back (`rounds` is ignored), as ONNX Runtime's kernel clock."""
    if clock == "wall":
        samples = openvino_samples(models, threads, device, warmup, repeats, rounds)
        return [summarize([v for block in s for v in block]) for s in samples]
    if clock != "kernel":
        raise ValueError(f"clock: expected wall or kernel, found {clock!r}")
    out = []
    for i, model in enumerate(models):
        request = _request(compile_onnx(model, threads, device, profile=True), i)
        for _ in range(warmup):
            request.infer()
        values = []
        for _ in range(repeats):
            request.infer()
            values.append(_kernel_ms(request))
        out.append(summarize(values))
    return out


def openvino_block_timer(model: bytes, threads: int, device: str = "cpu", warmup: int = 5,
                         block_warmup: int = 2) -> Callable[[int], float]:
    """A paired comparison's block timer: `block(calls)` -> the median wall ms of `calls` calls."""
    request = _request(compile_onnx(model, threads, device))
    for _ in range(warmup):
        request.infer()

    def block(calls: int) -> float:
        for _ in range(block_warmup):
            request.infer()
        return float(np.median([_timed(request) for _ in range(calls)]))

    return block
