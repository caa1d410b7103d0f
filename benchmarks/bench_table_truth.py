"""Does a latency table predict this machine? Random pruned networks timed end to end, tables side by side.

    python benchmarks/bench_table_truth.py experiments/fastdepth-quick.yaml \
        --tables latency_tables/fastdepth-ort-cpu-2t.csv ~/.cache/netadapt/tables/KEY/fastdepth-quick.csv

Draws N random pruned shapes of the configured model (a keep level per network, uniform in [0.3, 1] or in
--levels, jittered by +-25% per width; or, with --draw independent, each width uniform in 30-100% of the
reference's, or in --levels), adds a run's own shapes with --run (every --every-th iteration), rounds them
to the granularity grid, and times each one end to end here with its own harness: torch's exporter, a plain
ONNX Runtime session with default options and the configured threads, networks interleaved in rounds (in a new
random order each round, untimed warm-up calls before every block), the median over all rounds. None of
netadapt's timing code is used, so the table's own measurement protocol is not what checks it. Then every
table given predicts every shape, and the bench prints MAPE, the share within +-10%, Spearman's rank
correlation and the error on the saving against the reference (what a pruning step consumes), with this
machine's device fingerprint and its load average before and after. Writes the JSON (--out) and, with
--plot, predicted against measured.
"""

from __future__ import annotations

import argparse
import io
import os
import random
import statistics
import time
import warnings
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from netadapt.io import write_json_atomic
from netadapt.latency.fidelity import spearman
from netadapt.latency.fingerprint import device_fingerprint
from netadapt.latency.shapes import config_space, space_template
from netadapt.latency.table import LatencyTable
from netadapt.pruning.groups import channel_groups
from netadapt.runs.config import load_config
from netadapt.runs.rundir import read_rows


def draw_shapes(space, n: int, seed: int, granularity: int, draw: str, levels: tuple[float, float] = (0.3, 1.0)
                ) -> list[tuple[int, ...]]:
    """The reference's widths, then `n` random pruned shapes on the granularity grid, coupled as the model needs:
    keep ratios drawn in `levels` (a level per network, or one per width with the independent draw)."""
    rng = np.random.default_rng(seed)
    shapes = [tuple(space.widths)]
    while len(shapes) < n + 1:
        level = rng.uniform(*levels)
        widths = []
        for w in space.widths:
            keep = rng.uniform(*levels) if draw == "independent" else min(1.0, level * rng.uniform(0.75, 1.25))
            widths.append(int(min(w, max(granularity, granularity * round(w * keep / granularity)))))
        shape = tuple(space.couple(widths))
        if shape not in shapes:
            shapes.append(shape)
    return shapes


def run_shapes(run_dir: str, space, input_size: tuple[int, int], every: int) -> list[tuple[int, ...]]:
    """The widths after every `every`-th iteration of a run (and after its last), from its history.csv, as the
    space's width slots: each channel group's width given to every layer the group names."""
    reference = space.build(tuple(space.widths))
    example = torch.zeros(1, 3, *input_size)
    names = [g.name for g in channel_groups(reference, example)]
    labels = [label for label, _ in reference.width_layers()]
    rows = read_rows(Path(run_dir) / "history.csv")
    picked = rows[::every] + ([rows[-1]] if (len(rows) - 1) % every else [])
    shapes = []
    for row in picked:
        by_label = {part: int(w) for name, w in zip(names, row["widths"].split()) for part in name.split("+")}
        shapes.append(tuple(space.couple([by_label.get(label, w) for label, w in zip(labels, space.widths)])))
    return shapes


def onnx_bytes(model: torch.nn.Module, input_size: tuple[int, int]) -> bytes:
    model.eval()
    buffer = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (torch.zeros(1, 3, *input_size),), buffer, dynamo=False, opset_version=17,
                          input_names=["input"], output_names=["output"])
    return buffer.getvalue()


def time_interleaved(models: list[bytes], threads: int, rounds: int, calls: int, warmup: int, seed: int
                     ) -> list[list[float]]:
    """Wall-time samples (ms) per model: `rounds` rounds, each model once per round in a shuffled order."""
    sessions = []
    for data in models:
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        sessions.append(ort.InferenceSession(data, sess_options=options, providers=["CPUExecutionProvider"]))
    feed = {"input": np.random.default_rng(0).standard_normal(
        [d if isinstance(d, int) else 1 for d in sessions[0].get_inputs()[0].shape]).astype(np.float32)}
    samples: list[list[float]] = [[] for _ in sessions]
    order = list(range(len(sessions)))
    shuffle = random.Random(seed)
    for _ in range(rounds):
        shuffle.shuffle(order)
        for i in order:
            for _ in range(warmup):
                sessions[i].run(None, feed)
            for _ in range(calls):
                start = time.perf_counter_ns()
                sessions[i].run(None, feed)
                samples[i].append((time.perf_counter_ns() - start) / 1e6)
    return samples


def scores(predicted: list[float], measured: list[float]) -> dict[str, float]:
    """Fidelity on the pruned shapes (index 0, the reference, is the anchor of the saving error)."""
    p, m = np.array(predicted[1:]), np.array(measured[1:])
    errors = np.abs(p - m) / m
    saving_p = 1 - p / predicted[0]
    saving_m = 1 - m / measured[0]
    return {"mape": float(errors.mean()), "within_10": float((errors <= 0.10).mean()),
            "spearman": spearman(list(p), list(m)), "max_error": float(errors.max()),
            "saving_mae_points": float(np.abs(saving_p - saving_m).mean() * 100),
            "bias": float(np.mean((p - m) / m))}


def load() -> float:
    return float(open("/proc/loadavg").read().split()[0]) if os.path.exists("/proc/loadavg") else float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--tables", nargs="+", required=True, help="tables to score (CSV paths)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    parser.add_argument("--n", type=int, default=30, help="random pruned shapes (the reference is timed too)")
    parser.add_argument("--seed", type=int, default=2026, help="shape draw (the tables' own draws use others)")
    parser.add_argument("--draw", choices=("level", "independent"), default="level")
    parser.add_argument("--levels", nargs=2, type=float, default=(0.3, 1.0), metavar=("LOW", "HIGH"),
                        help="the keep ratios drawn (default 0.3 1.0; 0.1 0.5 for deep compression)")
    parser.add_argument("--run", help="also time a run's shapes: after every --every-th iteration and its last")
    parser.add_argument("--every", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--calls", type=int, default=40, help="timed calls per network per round")
    parser.add_argument("--warmup", type=int, default=15, help="untimed calls before each block")
    parser.add_argument("--out", default="benchmarks/results/table_truth.json")
    parser.add_argument("--plot", help="a PNG of predicted against measured")
    args = parser.parse_args()

    cfg = load_config(args.config, args.set)
    space = config_space(cfg)
    template = space_template(space, tuple(cfg.input_size))
    shapes = draw_shapes(space, args.n, args.seed, cfg.netadapt.granularity, args.draw, tuple(args.levels))
    if args.run:
        shapes += [w for w in run_shapes(args.run, space, tuple(cfg.input_size), args.every) if w not in shapes]
    fingerprint = device_fingerprint(cfg.resource.backend, cfg.resource.device, cfg.resource.threads)
    print(f"device: {fingerprint.describe()}")
    models = [onnx_bytes(space.build(w), tuple(cfg.input_size)) for w in shapes]
    load_before, started = load(), time.perf_counter()
    samples = time_interleaved(models, cfg.resource.threads, args.rounds, args.calls, args.warmup, args.seed)
    seconds, load_after = time.perf_counter() - started, load()
    measured = [statistics.median(s) for s in samples]
    results = {}
    print(f"{len(shapes) - 1} pruned shapes ({args.draw} draw) and the reference, {args.rounds} rounds x "
          f"{args.calls} calls each, {seconds:.0f} s; load average {load_before:.2f} before, {load_after:.2f} after")
    print(f"reference measured {measured[0]:.3f} ms; pruned shapes {min(measured[1:]):.2f}-{max(measured[1:]):.2f} ms")
    print(f"{'table':60s} {'MAPE':>6s} {'<=10%':>6s} {'rho':>6s} {'bias':>7s} {'saving err':>10s}")
    for path in args.tables:
        table = LatencyTable.read(path)
        predicted = [table.predict(template.signatures_for(w)) for w in shapes]
        s = scores(predicted, measured)
        results[path] = {**s, "predicted_ms": predicted, "table_device": table.meta.fingerprint,
                         "table_built": table.meta.date}
        print(f"{path[-60:]:60s} {s['mape']:6.1%} {s['within_10']:6.0%} {s['spearman']:6.3f} {s['bias']:+7.1%} "
              f"{s['saving_mae_points']:8.2f} pt")
    out = {"config": args.config, "draw": args.draw, "levels": list(args.levels), "run": args.run,
           "seed": args.seed, "rounds": args.rounds, "calls": args.calls,
           "device": fingerprint.to_json(), "load_before": load_before, "load_after": load_after,
           "seconds": round(seconds, 1), "shapes": [list(w) for w in shapes], "measured_ms": measured,
           "tables": results, "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    write_json_atomic(args.out, out)
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5.5, 5))
        for path, r in results.items():
            ax.scatter(measured, r["predicted_ms"], s=14, label=f"{os.path.basename(path)}: MAPE {r['mape']:.1%}")
        lo, hi = min(measured) * 0.9, max(measured) * 1.1
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_xlabel("measured here, ms (median)")
        ax.set_ylabel("predicted by the table, ms")
        ax.set_title(fingerprint.describe(), fontsize=7)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
