"""An analytical device model (roofline with per-kernel overhead) and the estimated Jetson TX2 tables.

No TX2 is reachable here, so its tables are estimates, labelled `method: estimated` in their metadata. Per
kernel (a conv with its BN and activation, a resize, an add):

    t = overhead + flops / (peak * efficiency[kind]) + bytes / (bandwidth * memory_efficiency)

Peak FP32 rate and memory bandwidth come from the TX2 datasheet; overhead and memory efficiency are stated
assumptions; the two compute efficiencies (dense/pointwise conv, depthwise conv) are solved from two rows of
the FastDepth paper's TVM table, the standard and depthwise decoders. The skip-add row and the published
pruned model are then predicted, not fitted, and their errors reported (`python -m netadapt.app.tx2_tables`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from netadapt.errors import ConfigError
from netadapt.latency.onnx_graph import trace_signatures
from netadapt.latency.settings import TableSetup
from netadapt.latency.signatures import LayerSignature
from netadapt.latency.table import Calibration, LatencyTable, TableEntry, TableMeta
from netadapt.plugins.models import get_model_spec

__all__ = ["DeviceModel", "TX2_GPU", "TX2_CPU", "PAPER_TX2_TVM_MS", "PAPER_PRUNED_WIDTHS", "calibrate",
           "network_signatures", "tx2_report", "estimated_table"]

BYTES_PER_FLOAT = 4


@dataclass(frozen=True)
class DeviceModel:
    """Roofline device: peak FP32 GFLOP/s, DRAM GB/s, and the efficiencies and overhead of one kernel."""

    name: str
    peak_gflops: float
    bandwidth_gbs: float
    memory_efficiency: float
    overhead_us: float
    dense_efficiency: float = 1.0
    depthwise_efficiency: float = 1.0
    source: str = ""

    def parts(self, sig: LayerSignature) -> tuple[float, float, float]:
        """(overhead, dense compute, depthwise compute) of one kernel in ms at efficiency 1, memory included."""
        out_h, out_w = (sig.height + sig.stride - 1) // sig.stride, (sig.width + sig.stride - 1) // sig.stride
        n_in = sig.batch * sig.in_channels * sig.height * sig.width
        if sig.op == "conv":
            n_out = sig.batch * sig.out_channels * out_h * out_w
            weights = sig.out_channels * sig.in_channels // sig.groups * sig.kernel ** 2
            flops = 2.0 * n_out * sig.in_channels // sig.groups * sig.kernel ** 2
            moved = (n_in + n_out + weights) * BYTES_PER_FLOAT
        elif sig.op == "resize":
            flops, moved = 0.0, (n_in + 4 * n_in) * BYTES_PER_FLOAT
        elif sig.op == "add":
            flops, moved = float(n_in), 3 * n_in * BYTES_PER_FLOAT
        else:
            raise ConfigError(f"roofline: no cost model for op {sig.op!r} ({sig.label()})")
        fixed = self.overhead_us / 1e3 + moved / (self.bandwidth_gbs * self.memory_efficiency * 1e6)
        compute = flops / (self.peak_gflops * 1e6)
        return (fixed, 0.0, compute) if sig.depthwise else (fixed, compute, 0.0)

    def layer_ms(self, sig: LayerSignature) -> float:
        fixed, dense, depthwise = self.parts(sig)
        return fixed + dense / self.dense_efficiency + depthwise / self.depthwise_efficiency

    def network_ms(self, sigs: list[LayerSignature]) -> float:
        return sum(self.layer_ms(s) for s in sigs)


# NVIDIA Jetson TX2 module datasheet: 256-core Pascal GPU at up to 1.30 GHz (max-N), 2 Denver2 + 4 Cortex-A57
# CPU cores at up to 2.0 GHz, 128-bit LPDDR4 at 1866 MHz = 59.7 GB/s. FP32 rates: GPU 256 cores x 2 (FMA) x
# 1.30 GHz; CPU 6 cores x 8 FLOP/cycle (one 128-bit NEON FMA per cycle, assumed for both core types) x 2.0 GHz.
# Overheads and the memory efficiency are assumptions (a kernel launch on Tegra; a fork-join of the CPU pool).
TX2_GPU = DeviceModel("tx2-gpu", peak_gflops=256 * 2 * 1.30, bandwidth_gbs=59.7, memory_efficiency=0.5,
                      overhead_us=20.0, source="Jetson TX2 datasheet (GPU, max-N)")
TX2_CPU = DeviceModel("tx2-cpu", peak_gflops=6 * 8 * 2.0, bandwidth_gbs=59.7, memory_efficiency=0.5,
                      overhead_us=10.0, source="Jetson TX2 datasheet (CPU, max-N)")

# Reference figures from the FastDepth paper (TX2, TVM-compiled, Table "tab:tvm" and the pruning section), in
# ms. These are the paper's numbers, not measurements made here: the first two calibrate, the rest validate.
PAPER_TX2_TVM_MS = {
    "standard_decoder": {"gpu": 20.9, "cpu": 176.0},
    "depthwise_decoder": {"gpu": 8.3, "cpu": 50.0},
    "depthwise_skip_add": {"gpu": 8.2, "cpu": 66.0},
    "pruned": {"gpu": 5.6, "cpu": 37.0},
}
CALIBRATION_ROWS = ("standard_decoder", "depthwise_decoder")
PAPER_PRUNED_WIDTHS = (16, 56, 88, 120, 144, 256, 408, 376, 272, 288, 296, 328, 480, 512, 200, 256, 120, 56, 16)
# The paper's rows as `fastdepth` model options (MobileNet encoder, NNConv5 decoder).
PAPER_VARIANTS = {"standard_decoder": {"depthwise": False, "skip": "none"},
                  "depthwise_decoder": {"depthwise": True, "skip": "none"},
                  "depthwise_skip_add": {"depthwise": True, "skip": "add"},
                  "pruned": {"depthwise": True, "skip": "add"}}


def network_signatures(row: str, input_size: tuple[int, int] = (224, 224)) -> list[LayerSignature]:
    """Signatures of the paper's MobileNet-NNConv5 variants, built by the registered `fastdepth` model."""
    spec = get_model_spec("fastdepth")
    options = spec.options(**PAPER_VARIANTS[row])
    widths = PAPER_PRUNED_WIDTHS if row == "pruned" else None
    return trace_signatures(spec.build(options, widths, input_size), input_size)


def calibrate(device: DeviceModel, rows: dict[str, float]) -> DeviceModel:
    """Solve the dense and depthwise efficiencies so the model reproduces exactly the two given networks."""
    a, y = [], []
    for row, ms in rows.items():
        parts = np.array([device.parts(s) for s in network_signatures(row)]).sum(axis=0)
        a.append(parts[1:])
        y.append(ms - parts[0])
    inverse = np.linalg.solve(np.array(a), np.array(y))
    if np.any(inverse <= 0):
        raise ConfigError(f"roofline: calibrating {device.name} on {list(rows)} gives a non-positive efficiency "
                          f"({1 / inverse}); the fixed overhead or memory terms exceed a calibration row")
    return dataclasses.replace(device, dense_efficiency=float(1 / inverse[0]),
                               depthwise_efficiency=float(1 / inverse[1]))


def tx2_report() -> dict[str, Any]:
    """Both calibrated TX2 models, their parameters, and predicted vs paper ms for every row."""
    out = {}
    for unit, base in (("gpu", TX2_GPU), ("cpu", TX2_CPU)):
        model = calibrate(base, {r: PAPER_TX2_TVM_MS[r][unit] for r in CALIBRATION_ROWS})
        rows = {}
        for row, ref in PAPER_TX2_TVM_MS.items():
            predicted = model.network_ms(network_signatures(row))
            rows[row] = {"paper_ms": ref[unit], "predicted_ms": round(predicted, 3),
                         "error": round(predicted / ref[unit] - 1, 4), "calibration": row in CALIBRATION_ROWS}
        out[unit] = {"model": dataclasses.asdict(model), "rows": rows}
    return out


def estimated_table(setup: TableSetup, device: DeviceModel, unit: str) -> LatencyTable:
    """A table over the signatures build-lut would measure for `setup`, each estimated by the device model."""
    from netadapt.latency.build_lut import BuildOptions, enumerate_signatures, model_template, reference_widths

    opts = dataclasses.replace(BuildOptions.from_config(setup), align=16)  # the GPU's blocks, as the table was built
    sigs = enumerate_signatures(model_template(setup), reference_widths(setup), opts.granularity, opts.grid_points,
                                opts.align)
    entries = [TableEntry(s, m, m, m, 0) for s in sigs for m in [device.layer_ms(s)]]
    how = (f"ESTIMATE, not a measurement: roofline per kernel, t = {device.overhead_us} us + flops / "
           f"({device.peak_gflops:.1f} GFLOP/s x efficiency) + bytes / ({device.bandwidth_gbs} GB/s x "
           f"{device.memory_efficiency}); efficiencies dense {device.dense_efficiency:.3f}, depthwise "
           f"{device.depthwise_efficiency:.3f}, solved from the FastDepth paper's TX2 TVM rows "
           f"{list(CALIBRATION_ROWS)} ({device.source})")
    meta = TableMeta(name="", backend="tvm (estimated)", backend_version="n/a", device=device.name,
                     threads=6 if unit == "cpu" else 0, input_size=tuple(setup.input_size),
                     granularity=opts.granularity, align=opts.align, method="estimated", how=how,
                     machine="NVIDIA Jetson TX2 (modelled)",
                     model=f"fastdepth depthwise skip-add, {list(reference_widths(setup))}",
                     measurement={"device_model": dataclasses.asdict(device)}, calibration=Calibration())
    return LatencyTable(meta, entries)
