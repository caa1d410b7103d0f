"""Where a latency table's error comes from: the measured side's block length, in-graph kernels against the
table, and the drift between the build's sitting and the validation's.

    python benchmarks/bench_table_error.py experiments/fastdepth.yaml \
        --table latency_tables/fastdepth-ort-cpu-2t.csv

Reads the networks of the table's fidelity report (NAME-fidelity.json) and, on an idle machine:

1. **blocks**: the 4 most over- and 4 most under-predicted networks, two sessions of each, timed round-robin
   with blocks of 10 calls (2 untimed first) and with the build's blocks (20 untimed, 60 timed): how far apart
   two sessions of one network read, and how both compare with the report's figure.
2. **in-graph**: the same 8 networks run once each with ONNX Runtime's profiler: kernel time per operator in the
   whole network (reorders included) against the table's isolated times per kind.
3. **forms** (nothing measured): each calibration form fitted on the report's own measurements (its networks
   and their neighbours), scored leave-one-family-out (a network with its neighbours left out at a time).
4. **joint**: the build's calibration networks and the report's 30 networks timed interleaved in one sitting;
   the calibration fitted on the first, scored on the second. Against the report's own figure, the gap is what
   the drift between two sittings costs.

Prints each part; writes benchmarks/results/table_error.json.
"""

from __future__ import annotations

import argparse
import bisect
import json
import os
import sys
import tempfile
from collections import defaultdict
from itertools import zip_longest

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from quiet import wait_until_quiet  # noqa: E402

from netadapt.io import write_json_atomic  # noqa: E402
from netadapt.latency.build_lut import (  # noqa: E402
    BuildOptions,
    calibration_widths,
    fit_calibration,
    model_builder,
    model_template,
    network_samples,
)
from netadapt.latency.fidelity import fidelity_metrics, result_from_json  # noqa: E402
from netadapt.latency.runtimes.onnx import export_onnx  # noqa: E402
from netadapt.latency.runtimes.ort_timer import make_session, random_feed  # noqa: E402
from netadapt.latency.table import Calibration, LatencyTable, reorder_load, signature_kind  # noqa: E402
from netadapt.runs.config import load_config  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def median_of(samples: list[list[float]]) -> float:
    return float(np.median([v for block in samples for v in block]))


def blocks_part(cfg, opts, widths, report_ms) -> list[dict]:
    rows = []
    for name, rounds, calls, warm in (("10-call blocks", 12, 10, 2), ("20 + 60-call blocks", 6, 60, 20)):
        samples = network_samples(cfg, widths + widths, opts, rounds, calls, block_warmup=warm)
        a = [median_of(s) for s in samples[:len(widths)]]
        b = [median_of(s) for s in samples[len(widths):]]
        apart = [abs(x - y) / min(x, y) for x, y in zip(a, b)]
        rows.append({"blocks": name, "copy_a_ms": a, "copy_b_ms": b, "copies_apart_max": max(apart),
                     "copies_apart_median": float(np.median(apart)),
                     "vs_report_median": float(np.median([x / r for x, r in zip(a, report_ms)]))})
        print(f"{name:20s} two sessions apart: median {np.median(apart):.1%}, max {max(apart):.1%}; "
              f"against the report's figure: x{rows[-1]['vs_report_median']:.3f}")
    return rows


def in_graph_part(cfg, table, widths, threads, calls=200, warmup=60) -> list[dict]:
    template = model_template(cfg)
    build = model_builder(cfg)
    rows = []
    for w in widths:
        isolated = defaultdict(float)
        for sig in template.signatures_for(w):
            isolated[signature_kind(sig)] += table.layer_ms(sig)
        session = make_session(export_onnx(build(w), tuple(cfg.input_size)), threads,
                               profile_prefix=os.path.join(tempfile.mkdtemp(), "p"))
        feed = random_feed(session)
        for _ in range(warmup + calls):
            session.run(None, feed)
        with open(session.end_profiling(), encoding="utf-8") as fh:
            events = json.load(fh)
        runs = sorted(e["ts"] for e in events if e.get("cat") == "Session" and e.get("name") == "model_run")
        runs = runs[warmup:]
        count = len(runs)
        per_op: dict[str, np.ndarray] = defaultdict(lambda count=count: np.zeros(count))
        for e in events:
            if e.get("cat") != "Node" or not e.get("name", "").endswith("_kernel_time"):
                continue
            k = bisect.bisect_right(runs, e["ts"]) - 1
            if k >= 0:
                per_op[e["args"].get("op_name", "?")][k] += e["dur"] / 1000.0
        in_graph = {op: float(np.median(v)) for op, v in sorted(per_op.items())}
        rows.append({"widths": list(w), "in_graph_ms": in_graph, "table_ms": dict(isolated)})
        print(f"{str(list(w)):90s} in graph {', '.join(f'{k} {v:.3f}' for k, v in in_graph.items())}")
        print(f"{'':90s} table    {', '.join(f'{k} {v:.3f}' for k, v in isolated.items() if v)}")
    return rows


def forms_part(cfg, table, report) -> dict:
    template = model_template(cfg)
    widths = list(report.widths) + list(report.neighbour_widths)
    y = np.array(list(report.measured) + list(report.neighbour_measured))
    family = np.array(list(range(len(report.widths))) + list(report.neighbour_parent))
    parts = [table.with_calibration(Calibration()).parts(template.signatures_for(w)) for w in widths]
    total = np.array([p["conv"] + p["dwconv"] + p["memory"] for p in parts])
    reorder = np.array([reorder_load(template.signatures_for(w), table.meta.align) for w in widths])
    kinds = [np.array([p[k] for p in parts]) for k in ("conv", "dwconv", "memory")]
    ones = np.ones(len(y))
    forms = {"one scale": [total], "one scale + reorder": [total, reorder], "per kind": kinds,
             "per kind + reorder": kinds + [reorder]}
    out = {}
    for name, columns in forms.items():
        x = np.column_stack(columns + [ones])
        errors = np.zeros(len(y))
        for f in range(len(report.widths)):
            train, test = family != f, family == f
            coef, *_ = np.linalg.lstsq(x[train], y[train], rcond=None)
            errors[test] = np.abs(x[test] @ coef - y[test]) / y[test]
        parents = errors[:len(report.widths)]
        out[name] = {"mape": float(parents.mean()), "within_10": float(np.mean(parents <= 0.10))}
        print(f"form {name:22s} leave-one-family-out MAPE {parents.mean():.1%}, "
              f"{np.mean(parents <= 0.10):.0%} within +-10%")
    return out


def joint_part(cfg, table, opts, widths) -> dict:
    template = model_template(cfg)
    calibration_set = calibration_widths(cfg, opts.calibration_networks, opts.seed, opts.granularity)
    shapes = [x for pair in zip_longest(calibration_set, widths) for x in pair if x is not None]
    medians: dict[tuple, float] = {}
    for w, s in zip(shapes, network_samples(cfg, shapes, opts, opts.calibration_rounds)):
        medians.setdefault(tuple(w), median_of(s))
    calibration = fit_calibration(table, [(template.signatures_for(w), medians[tuple(w)]) for w in calibration_set])
    refit = table.with_calibration(calibration)
    predicted = [refit.predict(template.signatures_for(w)) for w in widths]
    measured = [medians[tuple(w)] for w in widths]
    errors = np.abs(np.array(predicted) / np.array(measured) - 1)
    out = {"calibration": {"intercept_ms": calibration.intercept_ms, "scale_conv": calibration.scale["conv"],
                           "reorder_ms": calibration.reorder_ms, "fit_mape": calibration.fit_mape},
           "mape": float(errors.mean()), "within_10": float(np.mean(errors <= 0.10)), "measured_ms": measured,
           "predicted_ms": predicted}
    print(f"joint sitting: calibration fitted on {len(calibration_set)} networks, scored on {len(widths)}: "
          f"MAPE {out['mape']:.1%}, {out['within_10']:.0%} within +-10%")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--table", required=True)
    parser.add_argument("--parts", nargs="+", default=["blocks", "in-graph", "forms", "joint"],
                        choices=["blocks", "in-graph", "forms", "joint"])
    parser.add_argument("--out", default=os.path.join(RESULTS, "table_error.json"))
    args = parser.parse_args()
    cfg = load_config(args.config)
    table = LatencyTable.read(args.table)
    stem = os.path.splitext(args.table)[0]
    with open(f"{stem}-fidelity.json", encoding="utf-8") as fh:
        report = result_from_json(json.load(fh))
    opts = BuildOptions.from_config(cfg)
    measured = np.array(report.measured)
    residual = np.array(report.predicted["lut"]) / measured - 1
    order = np.argsort(residual)
    extremes = [int(i) for i in list(order[:4]) + list(order[-4:])]
    widths = [tuple(report.widths[i]) for i in extremes]
    out: dict = {"config": args.config, "table": args.table, "report": fidelity_metrics(report, "lut"),
                 "extremes": [{"widths": list(report.widths[i]), "report_ms": float(measured[i]),
                               "report_residual": float(residual[i])} for i in extremes]}
    if "forms" in args.parts:
        out["forms"] = forms_part(cfg, table, report)
    if set(args.parts) - {"forms"}:
        out["waited_s"] = wait_until_quiet()
    if "blocks" in args.parts:
        out["blocks"] = blocks_part(cfg, opts, widths, [float(measured[i]) for i in extremes])
    if "in-graph" in args.parts:
        out["in_graph"] = in_graph_part(cfg, table, widths, opts.threads)
    if "joint" in args.parts:
        out["joint"] = joint_part(cfg, table, opts, [tuple(w) for w in report.widths])
    if os.path.exists(args.out):  # keep the parts not run this time
        with open(args.out, encoding="utf-8") as fh:
            out = {**json.load(fh), **out}
    write_json_atomic(args.out, out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
