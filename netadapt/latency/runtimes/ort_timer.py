"""Time ONNX models in ONNX Runtime, batch 1; needs only numpy and onnxruntime.

This file is also the measuring script of a `build-lut --bundle` folder (copied there as `measure.py`), so it
must not import torch or netadapt. Models are timed interleaved in rounds: each round runs every model for a
block of calls, so slow drift of a shared machine touches every model alike. The first calls of each block are
untimed, because the previous session's thread pool may still be spinning.

Two clocks: wall time of `session.run` (what a deployment sees; used for whole networks), and kernel time from
ONNX Runtime's profiler (the sum of a run's node kernel durations, layout reorders excluded; used for layer
signatures). An isolated conv pays NCHW <-> NCHWc reorders at its edges and a session run's fixed cost, which
the whole network pays once or not at all; its kernel alone costs what it costs in context.
"""

from __future__ import annotations

import argparse
import bisect
import csv
import json
import os
import platform
import sys
import tempfile
import time
from dataclasses import dataclass

import numpy as np
import onnxruntime as ort

__all__ = ["Timing", "make_session", "random_feed", "sample_sessions", "block_timer", "time_sessions", "summarize",
           "kernel_samples", "time_models", "measure_bundle", "RESULT_FIELDS", "CLOCKS", "EXCLUDED_KERNELS"]

CLOCKS = ("wall", "kernel")
# Layout conversions and copies: an isolated kernel pays them at its edges; inside a network they mostly vanish.
EXCLUDED_KERNELS = frozenset({"ReorderInput", "ReorderOutput", "MemcpyFromHost", "MemcpyToHost", "Identity"})


@dataclass(frozen=True)
class Timing:
    """Latency samples of one model, in milliseconds: median, 10th and 90th percentiles, count."""

    median_ms: float
    p10_ms: float
    p90_ms: float
    repeats: int

    @property
    def spread(self) -> float:
        """(p90 - p10) / median: the relative spread of single calls."""
        return (self.p90_ms - self.p10_ms) / self.median_ms if self.median_ms > 0 else 0.0


def make_session(model: str | bytes, threads: int, provider: str = "CPUExecutionProvider",
                 profile_prefix: str | None = None) -> ort.InferenceSession:
    """A session with default options except the intra-op thread count: what a deployment gets.

    With `profile_prefix`, ONNX Runtime's profiler records every run (for kernel time; the graph is the same).
    """
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.log_severity_level = 3
    if profile_prefix is not None:
        options.enable_profiling = True
        options.profile_file_prefix = profile_prefix
    return ort.InferenceSession(model, sess_options=options, providers=[provider])


def random_feed(session: ort.InferenceSession, seed: int = 0) -> dict[str, np.ndarray]:
    """Random float32 inputs of the session's (static) input shapes."""
    rng = np.random.default_rng(seed)
    feed = {}
    for node in session.get_inputs():
        shape = [d if isinstance(d, int) else 1 for d in node.shape]
        feed[node.name] = rng.standard_normal(shape).astype(np.float32)
    return feed


def summarize(samples_ms: list[float]) -> Timing:
    values = np.asarray(samples_ms, dtype=np.float64)
    p10, median, p90 = np.percentile(values, [10, 50, 90])
    return Timing(float(median), float(p10), float(p90), int(values.size))


def sample_sessions(sessions: list[ort.InferenceSession], warmup: int = 5, repeats: int = 50, rounds: int = 5,
                    block_warmup: int = 2, settle_s: float = 0.0) -> tuple[list[list[list[float]]], list[list[int]]]:
    """Wall-time samples [session][round][call] in ms, interleaved in rounds, and each session's timed run indices.

    Every session gets `warmup` calls first, then each round runs every session for `block_warmup` untimed and its
    share of `repeats` timed calls. The run indices (0-based, counting every call) locate the timed calls in a
    profile.
    """
    feeds = [random_feed(s, i) for i, s in enumerate(sessions)]
    for session, feed in zip(sessions, feeds):
        for _ in range(warmup):
            session.run(None, feed)
    calls = [warmup] * len(sessions)
    samples: list[list[list[float]]] = [[] for _ in sessions]
    timed: list[list[int]] = [[] for _ in sessions]
    per_round = [repeats // rounds + (1 if r < repeats % rounds else 0) for r in range(rounds)]
    for count in per_round:
        for i, (session, feed) in enumerate(zip(sessions, feeds)):
            if settle_s > 0:
                time.sleep(settle_s)  # let the previous session's spinning workers go to sleep
            for _ in range(block_warmup):
                session.run(None, feed)
            calls[i] += block_warmup
            block = []
            for _ in range(count):
                start = time.perf_counter_ns()
                session.run(None, feed)
                block.append((time.perf_counter_ns() - start) / 1e6)
                timed[i].append(calls[i])
                calls[i] += 1
            samples[i].append(block)
    return samples, timed


def block_timer(session: ort.InferenceSession, warmup: int = 5, block_warmup: int = 2):
    """A function timing `calls` wall-clock calls of `session` (after `block_warmup` untimed ones), returning their
    median in ms: one block of a paired comparison (netadapt.latency.paired)."""
    feed = random_feed(session)
    for _ in range(warmup):
        session.run(None, feed)

    def block(calls: int) -> float:
        for _ in range(block_warmup):
            session.run(None, feed)
        samples = []
        for _ in range(calls):
            start = time.perf_counter_ns()
            session.run(None, feed)
            samples.append((time.perf_counter_ns() - start) / 1e6)
        return float(np.median(samples))

    return block


def time_sessions(sessions: list[ort.InferenceSession], warmup: int = 5, repeats: int = 50, rounds: int = 5,
                  block_warmup: int = 2, clock: str = "wall") -> list[Timing]:
    """Time each session `repeats` calls in total, split over `rounds` interleaved rounds, after `warmup` calls.

    clock="kernel" needs sessions made with a `profile_prefix`; it ends their profiling and reports, per timed
    call, the summed kernel time of the run's nodes other than EXCLUDED_KERNELS.
    """
    if clock not in CLOCKS:
        raise ValueError(f"clock: expected one of {CLOCKS}, found {clock!r}")
    samples, timed = sample_sessions(sessions, warmup, repeats, rounds, block_warmup)
    if clock == "wall":
        return [summarize([v for block in s for v in block]) for s in samples]
    out = []
    for session, runs in zip(sessions, timed):
        path = session.end_profiling()
        try:
            with open(path, encoding="utf-8") as fh:
                per_run = kernel_samples(json.load(fh))
        finally:
            os.remove(path)
        out.append(summarize([per_run[r] for r in runs]))
    return out


def kernel_samples(events: list[dict]) -> list[float]:
    """Per session run (in order), the summed kernel time in ms of its nodes other than EXCLUDED_KERNELS."""
    starts, ends = [], []
    for e in sorted((e for e in events if e.get("cat") == "Session" and e.get("name") == "model_run"),
                    key=lambda e: e["ts"]):
        starts.append(e["ts"])
        ends.append(e["ts"] + e["dur"])
    totals = [0.0] * len(starts)
    for e in events:
        if e.get("cat") != "Node" or not e.get("name", "").endswith("_kernel_time"):
            continue
        if e.get("args", {}).get("op_name") in EXCLUDED_KERNELS:
            continue
        i = bisect.bisect_right(starts, e["ts"]) - 1
        if i >= 0 and e["ts"] <= ends[i]:
            totals[i] += e["dur"] / 1000.0
    return totals


def time_models(models: list[str | bytes], threads: int, provider: str = "CPUExecutionProvider",
                warmup: int = 5, repeats: int = 50, rounds: int = 5, clock: str = "wall") -> list[Timing]:
    """Time models: on the wall clock interleaved in rounds; on the kernel clock one session at a time.

    Kernel time is taken one session at a time, all its calls back to back (`rounds` is ignored), as a kernel
    runs inside the whole network: interleaved with other sessions the same kernels measure much longer
    (benchmarks/bench_block_sum.py measures both; docs/latency.md has the figures).
    """
    if clock not in CLOCKS:
        raise ValueError(f"clock: expected one of {CLOCKS}, found {clock!r}")
    if clock == "wall":
        sessions = [make_session(m, threads, provider) for m in models]
        return time_sessions(sessions, warmup=warmup, repeats=repeats, rounds=rounds)
    out = []
    with tempfile.TemporaryDirectory(prefix="netadapt-prof-") as folder:
        # One prefix per session: the profiler names its file by the start time in ms, which sessions share.
        for i, model in enumerate(models):
            session = make_session(model, threads, provider, os.path.join(folder, f"s{i}"))
            out += time_sessions([session], warmup=warmup, repeats=repeats, rounds=1, clock="kernel")
            del session
    return out


RESULT_FIELDS = ("kind", "file", "widths", "op", "in_channels", "out_channels", "kernel", "stride", "groups",
                 "height", "width", "batch", "fused", "median_ms", "p10_ms", "p90_ms", "repeats")


def measure_bundle(folder: str, threads: int, out_csv: str, warmup: int = 10, repeats: int = 60, rounds: int = 3,
                   chunk: int = 24) -> None:
    """Measure every model a bundle's manifest lists (layer signatures, then whole networks) into a CSV."""
    with open(os.path.join(folder, "manifest.json"), encoding="utf-8") as fh:
        manifest = json.load(fh)
    entries = manifest["entries"]
    rows = []
    # Layer signatures on the kernel clock, whole networks on the wall clock (as build-lut measures them).
    groups = [[e for e in entries if e["kind"] == "signature"], [e for e in entries if e["kind"] != "signature"]]
    done = 0
    for group, clock in zip(groups, ("kernel", "wall")):
        for start in range(0, len(group), chunk):
            part = group[start:start + chunk]
            timings = time_models([os.path.join(folder, e["file"]) for e in part], threads, warmup=warmup,
                                  repeats=repeats, rounds=rounds, clock=clock)
            for entry, timing in zip(part, timings):
                row = dict.fromkeys(RESULT_FIELDS, "")
                row.update(entry.get("signature") or {})
                row.update(kind=entry["kind"], file=entry["file"],
                           widths=" ".join(str(w) for w in entry.get("widths") or []),
                           median_ms=f"{timing.median_ms:.6f}", p10_ms=f"{timing.p10_ms:.6f}",
                           p90_ms=f"{timing.p90_ms:.6f}", repeats=timing.repeats)
                rows.append(row)
            done += len(part)
            print(f"measured {done}/{len(entries)}", file=sys.stderr, flush=True)
    header = {"backend": "onnxruntime", "backend_version": ort.__version__, "threads": threads,
              "device": "cpu", "machine": platform.processor() or platform.machine(),
              "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "bundle": manifest.get("name", ""),
              "warmup": warmup, "repeats": repeats, "rounds": rounds, "signature_clock": "kernel"}
    tmp = out_csv + ".tmp"
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        fh.write("# " + json.dumps(header) + "\n")
        writer = csv.DictWriter(fh, fieldnames=list(RESULT_FIELDS), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, out_csv)


def main(argv: list[str] | None = None) -> int:
    here = os.path.dirname(os.path.abspath(__file__))
    parser = argparse.ArgumentParser(description="Measure the ONNX blocks of a netadapt latency bundle.")
    parser.add_argument("--bundle", default=here, help="bundle folder (default: this script's folder)")
    parser.add_argument("--threads", type=int, required=True, help="intra-op threads, as the deployment uses")
    parser.add_argument("--out", default="measured.csv", help="CSV to write (then: netadapt build-lut --import)")
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=60)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--chunk", type=int, default=24, help="models interleaved together")
    args = parser.parse_args(argv)
    measure_bundle(args.bundle, args.threads, args.out, args.warmup, args.repeats, args.rounds, args.chunk)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
