"""Do two builds of a table on one host agree entry by entry? Pairs of tables, signature by signature.

    cd benchmarks/results/tables && python ../../studies/bench_table_repeatability.py \
        --config ../../../experiments/fastdepth-quick.yaml \
        --pair epyc-auto-20261224T0054.csv epyc-auto-20261224T0437.csv \
        --pair epyc-3pass-20261224T0707.csv epyc-3pass-20261224T0715.csv --out ../table_repeatability.json

A table's entry is one signature's isolated kernel time, measured once per build. Over the signatures both tables
of a pair hold, this prints the share whose two times differ by more than 20% and by more than 50%, the median
and the 95th percentile of the ratio's distance from 1, and the same over the signatures of the configured
reference network (the entries every proposal's saving is read from). Reads tables only; times nothing.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from netadapt.io import write_json_atomic
from netadapt.latency.shapes import config_space, space_template
from netadapt.latency.table import LatencyTable
from netadapt.runs.config import load_config


def agreement(a: LatencyTable, b: LatencyTable, only: set | None = None) -> dict:
    """How far apart two tables' entries are over the signatures both measured (or those of `only`)."""
    common = [s for s in a.entries if s in b.entries and (only is None or s in only)]
    ratio = np.array([b.entries[s].median_ms / a.entries[s].median_ms for s in common])
    off = np.abs(np.log(ratio))
    return {"signatures": len(common), "over_20pct": float(np.mean(off > np.log(1.2))),
            "over_50pct": float(np.mean(off > np.log(1.5))), "median_off": float(np.exp(np.median(off)) - 1),
            "p95_off": float(np.exp(np.percentile(off, 95)) - 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="experiments/fastdepth-quick.yaml")
    parser.add_argument("--pair", nargs=2, action="append", required=True, metavar=("TABLE_A", "TABLE_B"))
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    cfg = load_config(args.config)
    space = config_space(cfg)
    reference = set(space_template(space, tuple(cfg.input_size)).signatures_for(space.widths))
    rows = []
    print(f"{'pair':64s} {'passes':>6s} {'set':>9s} {'n':>5s} {'>20%':>6s} {'>50%':>6s} {'median':>7s} {'p95':>6s}")
    for path_a, path_b in args.pair:
        a, b = LatencyTable.read(path_a), LatencyTable.read(path_b)
        passes = f"{a.meta.measurement.get('passes', 1)}/{b.meta.measurement.get('passes', 1)}"
        for name, only in (("all", None), ("reference", reference)):
            found = agreement(a, b, only)
            rows.append({"a": path_a, "b": path_b, "passes": passes, "set": name, **found})
            label = f"{Path(path_a).name} vs {Path(path_b).name}"
            print(f"{label[-64:]:64s} {passes:>6s} {name:>9s} {found['signatures']:5d} {found['over_20pct']:6.1%} "
                  f"{found['over_50pct']:6.1%} {found['median_off']:7.1%} {found['p95_off']:6.1%}")
    if args.out:
        write_json_atomic(args.out, {"date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "pairs": rows})


if __name__ == "__main__":
    main()
