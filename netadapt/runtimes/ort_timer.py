"""Time ONNX models in ONNX Runtime, batch 1; needs only numpy and onnxruntime.

This file is also the measuring script of a `build-lut --bundle` folder (copied there as `measure.py`), so it
must not import torch or netadapt. Models are timed interleaved in rounds: each round runs every model for a
block of calls, so slow drift of a shared machine touches every model alike. The first calls of each block are
untimed, because the previous session's thread pool may still be spinning.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import sys
import time
from dataclasses import dataclass

import numpy as np
import onnxruntime as ort

__all__ = ["Timing", "make_session", "random_feed", "time_sessions", "summarize", "measure_bundle", "RESULT_FIELDS"]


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


def make_session(model: str | bytes, threads: int, provider: str = "CPUExecutionProvider") -> ort.InferenceSession:
    """A session with default options except the intra-op thread count: what a deployment gets."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.log_severity_level = 3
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


def time_sessions(sessions: list[ort.InferenceSession], warmup: int = 5, repeats: int = 50, rounds: int = 5,
                  block_warmup: int = 2) -> list[Timing]:
    """Time each session `repeats` calls in total, split over `rounds` interleaved rounds, after `warmup` calls."""
    feeds = [random_feed(s, i) for i, s in enumerate(sessions)]
    for session, feed in zip(sessions, feeds):
        for _ in range(warmup):
            session.run(None, feed)
    samples: list[list[float]] = [[] for _ in sessions]
    per_round = [repeats // rounds + (1 if r < repeats % rounds else 0) for r in range(rounds)]
    for count in per_round:
        for session, feed, out in zip(sessions, feeds, samples):
            for _ in range(block_warmup):
                session.run(None, feed)
            for _ in range(count):
                start = time.perf_counter_ns()
                session.run(None, feed)
                out.append((time.perf_counter_ns() - start) / 1e6)
    return [summarize(s) for s in samples]


RESULT_FIELDS = ("kind", "file", "widths", "op", "in_channels", "out_channels", "kernel", "stride", "groups",
                 "height", "width", "batch", "fused", "median_ms", "p10_ms", "p90_ms", "repeats")


def measure_bundle(folder: str, threads: int, out_csv: str, warmup: int = 10, repeats: int = 60, rounds: int = 3,
                   chunk: int = 24) -> None:
    """Measure every model a bundle's manifest lists (layer signatures, then whole networks) into a CSV."""
    with open(os.path.join(folder, "manifest.json"), encoding="utf-8") as fh:
        manifest = json.load(fh)
    entries = manifest["entries"]
    rows = []
    for start in range(0, len(entries), chunk):
        part = entries[start:start + chunk]
        sessions = [make_session(os.path.join(folder, e["file"]), threads) for e in part]
        for entry, timing in zip(part, time_sessions(sessions, warmup, repeats, rounds)):
            row = dict.fromkeys(RESULT_FIELDS, "")
            row.update(entry.get("signature") or {})
            row.update(kind=entry["kind"], file=entry["file"],
                       widths=" ".join(str(w) for w in entry.get("widths") or []),
                       median_ms=f"{timing.median_ms:.6f}", p10_ms=f"{timing.p10_ms:.6f}",
                       p90_ms=f"{timing.p90_ms:.6f}", repeats=timing.repeats)
            rows.append(row)
        print(f"measured {min(start + chunk, len(entries))}/{len(entries)}", file=sys.stderr, flush=True)
    header = {"backend": "onnxruntime", "backend_version": ort.__version__, "threads": threads,
              "device": "cpu", "machine": platform.processor() or platform.machine(),
              "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "bundle": manifest.get("name", ""),
              "warmup": warmup, "repeats": repeats, "rounds": rounds}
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
