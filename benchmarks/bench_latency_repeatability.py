"""Repeatability of the measured latency oracle: one model measured several times, interleaved with others.

    python benchmarks/bench_latency_repeatability.py experiments/fastdepth.yaml --trials 6

Each trial times the reference FastDepth and three pruned shapes interleaved (one ONNX Runtime process). The
spread of the reference's trial medians says which relative step the oracle can resolve. Writes
benchmarks/results/latency_repeatability.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from quiet import wait_until_quiet  # noqa: E402

from netadapt.io import write_json_atomic  # noqa: E402
from netadapt.latency.build_lut import BuildOptions, measure_networks, random_widths, reference_widths  # noqa: E402
from netadapt.runs.config import load_config  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--trials", type=int, default=6)
    args = parser.parse_args()
    cfg = load_config(args.config)
    opts = BuildOptions.from_config(cfg)
    rng = np.random.default_rng(7)
    shapes = [reference_widths(cfg)] + [random_widths(cfg, rng, opts.granularity) for _ in range(3)]
    waited = wait_until_quiet()
    trials = [measure_networks(cfg, shapes, opts, chunk=len(shapes)) for _ in range(args.trials)]
    per_model = np.array(trials).T
    rows = []
    print(f"{'model':<10} {'median ms':>10} {'cv':>7} {'range':>7}")
    for i, values in enumerate(per_model):
        name = "reference" if i == 0 else f"pruned-{i}"
        cv = values.std(ddof=1) / values.mean()
        spread = (values.max() - values.min()) / np.median(values)
        rows.append({"model": name, "widths": list(shapes[i]), "trial_medians_ms": values.round(4).tolist(),
                     "cv": float(cv), "range": float(spread)})
        print(f"{name:<10} {np.median(values):>10.3f} {cv:>7.2%} {spread:>7.2%}")
    result = {"config": args.config, "repeats_per_trial": opts.repeats, "threads": opts.threads,
              "waited_s": round(waited), "models": rows,
              "median_cv": float(np.median([r["cv"] for r in rows]))}
    write_json_atomic(os.path.join(RESULTS, "latency_repeatability.json"), result)
    print(json.dumps({"median_cv": result["median_cv"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
