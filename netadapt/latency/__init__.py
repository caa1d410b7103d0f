"""Latency measurement: layer signatures, the runtimes that time them (ONNX Runtime, torch), lookup tables,
`build-lut`, the fidelity report, and the roofline estimate behind the TX2 tables."""
