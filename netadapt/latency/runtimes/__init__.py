"""Runtimes a latency is measured under: ONNX Runtime (the deployment default) and torch eager, and the
interleaved timing harness they share."""
