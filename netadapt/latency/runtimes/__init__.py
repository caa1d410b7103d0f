"""Runtimes a latency is measured under: ONNX Runtime (the deployment default), OpenVINO and torch eager, and
the interleaved timing harness they share; netadapt.latency.runtimes.builtin registers them."""

from netadapt.latency.runtimes import builtin  # noqa: F401  (registers onnxruntime, openvino, torch)
