"""How many rounds of whole-network timing does a table's calibration need? One sitting, refitted on fewer rounds.

    python benchmarks/studies/bench_calibration_rounds.py experiments/fastdepth-quick.yaml --table TABLE.csv \
        --rounds 6 3 2 1 --networks 25 13 --calls 60 30 --out-dir runs/calibration-rounds

A build times its signatures, then its calibration networks (the reference and 24 random pruned shapes) end to
end, round-robin, `calibration_rounds` rounds of NETWORK_BLOCK_WARMUP untimed and NETWORK_CALLS_PER_ROUND timed
calls each, and fits the calibration on each network's median (netadapt.latency.build_lut.build_table). This
study times those networks exactly so, for the most rounds asked, once; then, for every (rounds, networks) pair,
fits the calibration on the first `rounds` rounds of the first `networks` networks (and, for each `--calls`, the
first that many timed calls of each round: what a block of NETWORK_BLOCK_WARMUP and that many calls measures), and
writes `TABLE`'s entries with that calibration as a table of its own (`r{rounds}-n{networks}.csv` in `--out-dir`,
`-c{calls}` added below NETWORK_CALLS_PER_ROUND). Score the tables side
by side with benchmarks/bench_table_truth.py. Prints each variant's calls, the seconds its rounds took here (the
sampling time shared out by calls) and its fit.
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

from netadapt.io import write_json_atomic
from netadapt.latency.build_lut import (
    NETWORK_BLOCK_WARMUP,
    NETWORK_CALLS_PER_ROUND,
    BuildOptions,
    calibration_widths,
    fit_calibration,
    model_template,
    network_samples,
)
from netadapt.latency.fingerprint import device_fingerprint
from netadapt.latency.table import LatencyTable
from netadapt.runs.config import load_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config")
    parser.add_argument("--table", required=True, help="a table built on this machine: its entries are kept")
    parser.add_argument("--rounds", type=int, nargs="+", default=[6, 3, 2, 1])
    parser.add_argument("--networks", type=int, nargs="+", default=[25],
                        help="calibration networks, the reference first (a build uses 25)")
    parser.add_argument("--calls", type=int, nargs="+", default=[NETWORK_CALLS_PER_ROUND],
                        help=f"timed calls of each round to keep (a build times {NETWORK_CALLS_PER_ROUND})")
    parser.add_argument("--out-dir", required=True)
    args = parser.parse_args()

    cfg = load_config(args.config)
    table = LatencyTable.read(args.table)
    opts = BuildOptions.from_config(cfg).resolved()
    template = model_template(cfg)
    widths = calibration_widths(cfg, max(args.networks) - 1, opts.seed, opts.granularity)
    fingerprint = device_fingerprint(opts.backend, opts.device, opts.threads)
    print(f"device: {fingerprint.describe()} ({fingerprint.key})")
    started = time.perf_counter()
    samples = network_samples(cfg, widths, opts, max(args.rounds))  # [network][round][timed call]
    seconds = time.perf_counter() - started
    calls_all = len(widths) * max(args.rounds) * (NETWORK_BLOCK_WARMUP + NETWORK_CALLS_PER_ROUND)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    print(f"{'variant':>14} {'calls':>6} {'seconds':>8} {'fit MAPE':>9}  calibration")
    for networks, rounds, kept in itertools.product(args.networks, args.rounds, args.calls):
        medians = [float(np.median([v for block in s[:rounds] for v in block[:kept]])) for s in samples[:networks]]
        calibration = fit_calibration(table, [(template.signatures_for(w), ms)
                                              for w, ms in zip(widths[:networks], medians)])
        name = f"r{rounds}-n{networks}" + (f"-c{kept}" if kept < NETWORK_CALLS_PER_ROUND else "")
        csv_path, _ = table.with_calibration(calibration).write(out_dir / f"{name}.csv")
        calls = networks * rounds * (NETWORK_BLOCK_WARMUP + kept)
        row = {"variant": name, "rounds": rounds, "networks": networks, "calls_per_round": kept, "calls": calls,
               "seconds": round(seconds * calls / calls_all, 1), "fit_mape": calibration.fit_mape,
               "intercept_ms": calibration.intercept_ms, "scale": calibration.scale, "table": str(csv_path)}
        rows.append(row)
        print(f"{name:>14} {calls:>6} {row['seconds']:>8} {calibration.fit_mape:>8.1%}  "
              f"intercept {calibration.intercept_ms:+.3f} ms, conv x{calibration.scale['conv']:.3f}, "
              f"dwconv x{calibration.scale['dwconv']:.3f}, memory x{calibration.scale['add']:.3f}")
    write_json_atomic(out_dir / "calibration_rounds.json",
                      {"config": args.config, "table": args.table, "device": fingerprint.to_json(),
                       "sampling_seconds": round(seconds, 1), "rows": rows})


if __name__ == "__main__":
    main()
