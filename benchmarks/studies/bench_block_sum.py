"""Why isolated blocks sum to more than the whole network: a decomposition measured in ONNX Runtime.

    python benchmarks/studies/bench_block_sum.py experiments/fastdepth.yaml --reps 3

In one process (one runtime), interleaved, for the reference FastDepth: the whole exported model; every layer
signature alone; an Identity model per signature (the per-call cost of a session run with that input: feed,
output allocation and copy); and the same three with NCHWc layout optimisation off (graph level EXTENDED), to
isolate the layout conversions (ReorderInput/ReorderOutput) each isolated conv pays at its edges. ORT's own
profiler then attributes kernel time in context (whole model) versus alone, and the signatures are timed on the
kernel clock build-lut uses (profiler kernel time without reorders). Writes benchmarks/results/block_sum.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

import numpy as np
import onnxruntime as ort
from onnx import TensorProto, helper

from netadapt.io import write_json_atomic
from netadapt.latency.build_lut import model_builder, model_template, reference_widths
from netadapt.latency.quiet import wait_until_quiet
from netadapt.latency.runtimes.onnx import OPSET, export_onnx, signature_onnx
from netadapt.latency.runtimes.ort_timer import random_feed, time_models, time_sessions
from netadapt.runs.config import load_config

RESULTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "results")


def identity_model(shape: list[int], inputs: int) -> bytes:
    names = [f"x{i}" for i in range(inputs)]
    ins = [helper.make_tensor_value_info(n, TensorProto.FLOAT, shape) for n in names]
    out = helper.make_tensor_value_info("y", TensorProto.FLOAT, None)
    node = helper.make_node("Identity", ["x0"], ["y"])
    graph = helper.make_graph([node], "identity", ins, [out])
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)]).SerializeToString()


def session(model: bytes, threads: int, level: str, profile_prefix: str | None = None) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.log_severity_level = 3
    if level == "extended":
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
    if profile_prefix:
        options.enable_profiling = True
        options.profile_file_prefix = profile_prefix
    return ort.InferenceSession(model, sess_options=options, providers=["CPUExecutionProvider"])


def profiled_kernel_us(model: bytes, threads: int, runs: int = 30) -> dict[str, float]:
    """Mean per-run kernel time by op type, from ORT's profiler (in-context attribution)."""
    with tempfile.TemporaryDirectory() as tmp:
        s = session(model, threads, "all", os.path.join(tmp, "p"))
        feed = random_feed(s)
        for _ in range(runs):
            s.run(None, feed)
        with open(s.end_profiling()) as fh:
            events = json.load(fh)
    per_op: dict[str, float] = {}
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            op = e["args"].get("op_name", "?")
            per_op[op] = per_op.get(op, 0.0) + e["dur"] / runs
    return per_op


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    cfg = load_config(args.config)
    threads = cfg.resource.threads
    sigs = model_template(cfg).signatures
    whole = export_onnx(model_builder(cfg)(reference_widths(cfg)), tuple(cfg.input_size))
    blocks = [signature_onnx(s) for s in sigs]
    idents = [identity_model([s.batch, s.in_channels, s.height, s.width], 2 if s.op == "add" else 1) for s in sigs]
    waited = wait_until_quiet()
    reps = []
    for rep in range(args.reps):
        row = {}
        for level in ("all", "extended"):
            sessions = [session(m, threads, level) for m in [whole] + blocks + idents]
            t = [x.median_ms for x in time_sessions(sessions, warmup=5, repeats=60, rounds=3)]
            n = len(sigs)
            row[level] = {"whole_ms": t[0], "sum_blocks_ms": sum(t[1:1 + n]), "sum_identity_ms": sum(t[1 + n:])}
        kernel = time_models(blocks, threads, warmup=5, repeats=60, rounds=3, clock="kernel")
        row["all"]["sum_blocks_kernel_clock_ms"] = sum(t.median_ms for t in kernel)
        with tempfile.TemporaryDirectory() as tmp:  # the same kernel clock, but the blocks interleaved
            profiled = [session(m, threads, "all", os.path.join(tmp, f"s{i}")) for i, m in enumerate(blocks)]
            mixed = time_sessions(profiled, warmup=5, repeats=60, rounds=3, clock="kernel")
        row["all"]["sum_blocks_kernel_clock_interleaved_ms"] = sum(t.median_ms for t in mixed)
        whole_kernel = time_models([whole], threads, warmup=5, repeats=60, rounds=3, clock="kernel")[0]
        row["all"]["whole_kernel_clock_ms"] = whole_kernel.median_ms
        reps.append(row)
        a, e = row["all"], row["extended"]
        print(f"rep {rep}: default opts: whole {a['whole_ms']:.2f} ms, blocks {a['sum_blocks_ms']:.2f} "
              f"({a['sum_blocks_ms'] / a['whole_ms'] - 1:+.0%}), identity runs {a['sum_identity_ms']:.2f}, "
              f"blocks on the kernel clock {a['sum_blocks_kernel_clock_ms']:.2f} "
              f"({a['sum_blocks_kernel_clock_ms'] / a['whole_ms'] - 1:+.0%}; interleaved "
              f"{a['sum_blocks_kernel_clock_interleaved_ms']:.2f}; whole {a['whole_kernel_clock_ms']:.2f}); "
              f"no NCHWc: whole {e['whole_ms']:.2f}, blocks {e['sum_blocks_ms']:.2f} "
              f"({e['sum_blocks_ms'] / e['whole_ms'] - 1:+.0%})", flush=True)
    whole_ops = profiled_kernel_us(whole, threads)
    block_ops: dict[str, float] = {}
    for b in blocks:
        for op, us in profiled_kernel_us(b, threads, runs=20).items():
            block_ops[op] = block_ops.get(op, 0.0) + us
    print("profiled kernel time per run [us], whole model vs blocks alone:")
    for op in sorted(set(whole_ops) | set(block_ops)):
        print(f"  {op:<16} {whole_ops.get(op, 0):>9.0f} {block_ops.get(op, 0):>9.0f}")
    result = {"config": args.config, "threads": threads, "signatures": len(sigs), "waited_s": round(waited),
              "reps": reps, "profiled_whole_us": whole_ops, "profiled_blocks_us": block_ops,
              "median": {level: {k: float(np.median([r[level][k] for r in reps])) for k in reps[0][level]}
                         for level in ("all", "extended")}}
    write_json_atomic(os.path.join(RESULTS, "block_sum.json"), result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
