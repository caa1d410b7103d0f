"""Fidelity of a latency table against end-to-end ONNX Runtime measurement, three predictors side by side.

    python benchmarks/bench_lut_fidelity.py experiments/fastdepth.yaml \
        --table latency_tables/fastdepth-ort-cpu-2t.csv --n 40
    python benchmarks/bench_lut_fidelity.py experiments/fastdepth.yaml --table OTHER.csv \
        --rescore latency_tables/fastdepth-ort-cpu-2t-fidelity.json --out benchmarks/results/lut_rescore.json

Draws N random pruned FastDepth shapes (widths on the granularity grid, skip-coupled) and two one-group-pruned
neighbours of each, measures them all end to end (interleaved, the reference network once per chunk), and
compares the calibrated table, the naive per-layer sum and a conv-only sum. Prints a table; writes
benchmarks/results/lut_fidelity.json and a predicted-vs-measured plot. With --rescore it measures nothing: it
predicts the networks of an existing fidelity report with --table, so two tables are compared on the very
same measurements.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from quiet import wait_until_quiet  # noqa: E402

from netadapt.io import write_json_atomic  # noqa: E402
from netadapt.latency.build_lut import NETWORK_CALLS_PER_ROUND, BuildOptions  # noqa: E402
from netadapt.latency.fidelity import (  # noqa: E402
    format_fidelity,
    plot_fidelity,
    rescore,
    result_from_json,
    result_to_json,
    validate_table,
    validation_shapes,
)
from netadapt.latency.table import LatencyTable  # noqa: E402
from netadapt.runs.config import load_config  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--table", required=True)
    parser.add_argument("--n", type=int, default=40)
    parser.add_argument("--plot", default="docs/img/lut-fidelity.png")
    parser.add_argument("--out", default=os.path.join(RESULTS, "lut_fidelity.json"))
    parser.add_argument("--rounds", type=int, default=6, help="round-robin rounds over all networks")
    parser.add_argument("--calls", type=int, default=NETWORK_CALLS_PER_ROUND,
                        help="timed calls per network per round (after the block's untimed warm-up calls)")
    parser.add_argument("--rescore", help="a fidelity JSON to predict with --table instead of measuring")
    args = parser.parse_args()
    cfg = load_config(args.config)
    table = LatencyTable.read(args.table)
    table.check(backend=cfg.resource.backend, device=cfg.resource.device, threads=cfg.resource.threads,
                input_size=tuple(cfg.input_size))
    opts = BuildOptions.from_config(cfg)
    if args.rescore:
        with open(args.rescore, encoding="utf-8") as fh:
            measured = result_from_json(json.load(fh))
        if not measured.neighbour_widths:  # reports written before they were stored: replay the seeded draw
            parents, kids = validation_shapes(cfg, len(measured.widths), opts.granularity)
            if [tuple(p) for p in parents] != measured.widths:
                raise SystemExit(f"{args.rescore}: its networks are not the seeded validation draw; measure again")
            measured = dataclasses.replace(measured, neighbour_widths=[w for ks in kids for w in ks])
        result = rescore(measured, cfg, table)
        print(format_fidelity(result))
        write_json_atomic(args.out, {"config": args.config, "table": args.table, "rescored": args.rescore,
                                     **result_to_json(result)})
        return 0
    waited = wait_until_quiet()
    started = time.perf_counter()
    result = validate_table(cfg, table, args.n, opts, rounds=args.rounds, calls_per_round=args.calls,
                            progress=lambda m: print(m, file=sys.stderr, flush=True))
    seconds = time.perf_counter() - started
    print(format_fidelity(result))
    print(f"measured in {seconds:.0f} s (waited {waited:.0f} s for a quiet machine)")
    plot_fidelity(result, args.plot, title=f"{cfg.name}: {table.meta.backend} {table.meta.backend_version}, "
                                           f"{table.meta.threads} threads")
    write_json_atomic(args.out, {"config": args.config, "table": args.table, "seconds": round(seconds, 1),
                                 **result_to_json(result)})
    print(json.dumps(result.summary()["repeatability"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
