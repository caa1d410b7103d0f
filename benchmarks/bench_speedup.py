"""Measured speedup of pruned checkpoints over their reference on this machine, over several sittings.

    python benchmarks/bench_speedup.py experiments/references/fastdepth-24k.pt \
        benchmarks/results/flagship-record/final.pt --sittings 10 --out benchmarks/results/flagship_speedup.json

Each checkpoint is rebuilt (`netadapt.app.export.checkpoint_model`) and, in every sitting, all of them are timed end
to end in the configured runtime, interleaved in rounds (netadapt's LatencyOracle.measure_many: batch 1, warm-up,
`--repeats` calls over `--rounds` rounds); a sitting waits for a quiet machine first. The speedup of a sitting is
the reference's median over the checkpoint's; the bench prints each sitting's milliseconds and the median speedup
over the sittings, with this machine's device fingerprint and its load before and after.
"""

from __future__ import annotations

import argparse
import os
import statistics

from netadapt.app.export import checkpoint_model
from netadapt.io import write_json_atomic
from netadapt.latency.fingerprint import device_fingerprint
from netadapt.latency.quiet import wait_until_quiet
from netadapt.oracles.latency import LatencyOracle


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("reference", help="the reference checkpoint")
    parser.add_argument("checkpoints", nargs="+", help="pruned checkpoints to time against it")
    parser.add_argument("--runtime", default="onnxruntime", choices=["onnxruntime", "openvino", "torch"])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--sittings", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=200, help="timed calls per network and sitting")
    parser.add_argument("--rounds", type=int, default=10, help="interleaved rounds per sitting")
    parser.add_argument("--max-wait", type=float, default=300.0, help="seconds to wait for a quiet machine")
    parser.add_argument("--out", help="write the sittings and the summary as JSON here")
    args = parser.parse_args()

    paths = [args.reference, *args.checkpoints]
    built = [checkpoint_model(p) for p in paths]
    sizes = {size for _, size in built}
    if len(sizes) != 1:
        raise SystemExit(f"the checkpoints take different input sizes {sorted(sizes)}: time them separately")
    models = [m.cpu().eval() for m, _ in built]
    timer = LatencyOracle(sizes.pop(), backend=args.runtime, device="cpu", threads=args.threads, warmup=20,
                          repeats=args.repeats, rounds=args.rounds)
    here = device_fingerprint(args.runtime, "cpu", args.threads)
    print(f"device: {here.describe()}; load average {os.getloadavg()[0]:.2f}")
    sittings = []
    for sitting in range(args.sittings):
        waited = wait_until_quiet(max_wait=args.max_wait)
        ms = [t.median_ms for t in timer.measure_many(models)]
        sittings.append({"ms": ms, "speedups": [ms[0] / m for m in ms[1:]], "waited_s": waited})
        print(f"sitting {sitting + 1}: " + ", ".join(f"{m:.3f} ms" for m in ms)
              + "; speedups " + ", ".join(f"{s:.2f}x" for s in sittings[-1]["speedups"]), flush=True)
    medians = [statistics.median(s["speedups"][i] for s in sittings) for i in range(len(args.checkpoints))]
    for path, speedup in zip(args.checkpoints, medians):
        print(f"{path}: {speedup:.2f}x over {args.reference} (median of {args.sittings} sittings)")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    if args.out:
        write_json_atomic(args.out, {"reference": args.reference, "checkpoints": args.checkpoints,
                                     "runtime": args.runtime, "threads": args.threads, "device": here.to_json(),
                                     "sittings": sittings, "median_speedups": medians})


if __name__ == "__main__":
    main()
