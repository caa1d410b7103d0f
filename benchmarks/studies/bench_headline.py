"""The headline comparison: a finished NetAdapt run against uniform width scaling, one-shot global L2 pruning and
the published pruned FastDepth shape, each brought to the NetAdapt result's resource where it can be and given the
same total fine-tune budget; measured ONNX Runtime latency, MACs and test metrics of all, side by side.

    python benchmarks/studies/bench_headline.py runs/fastdepth-quick

The fine-tune budget of each baseline is what the NetAdapt result received along its own path: one short-term
fine-tune per iteration plus the long-term fine-tune. Latencies are measured interleaved in one process, ONNX
Runtime only, with the run's thread count.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import torch

from netadapt.app.plots import load_run_models
from netadapt.complexity import count_complexity
from netadapt.io import write_json_atomic
from netadapt.latency.quiet import wait_until_quiet
from netadapt.oracles import create_oracle
from netadapt.oracles.latency import LatencyOracle
from netadapt.pruning.baselines import global_l2_pruned, largest_fitting
from netadapt.pruning.finetune import finetune
from netadapt.pruning.groups import channel_groups, pruned_to_widths
from netadapt.pruning.uniform import uniformly_pruned
from netadapt.runs.config import load_config
from netadapt.runs.rundir import read_rows

PAPER_PRUNED = "experiments/fastdepth-paper-pruned.yaml"


def paper_widths(model, example, cfg) -> dict[str, int] | None:
    """The published pruned FastDepth widths as group widths, if the run prunes the same FastDepth shape."""
    if not Path(PAPER_PRUNED).is_file() or getattr(model, "width_layers", None) is None:
        return None
    widths = load_config(PAPER_PRUNED).model.widths
    labels = [label for label, _ in model.width_layers()]
    if len(labels) != len(widths):
        return None
    by_label = dict(zip(labels, widths))
    return {g.name: by_label[g.name.split("+")[0]] for g in channel_groups(model, example)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--repeats", type=int, default=100, help="timed ONNX Runtime calls per model, over all rounds")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    run_dir = Path(args.run_dir)
    cfg, task, reference, final = load_run_models(run_dir)
    na = cfg.netadapt
    example = torch.zeros(1, 3, *cfg.input_size)
    oracle = create_oracle(cfg)
    target = oracle.resource(final)
    iterations = len(read_rows(run_dir / "history.csv"))
    budget = dataclasses.replace(na.long_term, steps=iterations * na.short_term.steps + na.long_term.steps)

    candidates = {"reference (unpruned)": reference, "NetAdapt": final}
    scale, uniform = largest_fitting(
        lambda s: uniformly_pruned(reference, example, s, na.granularity, na.min_channels), oracle.resource,
        target, 0.05, 1.0)
    candidates[f"uniform width x{scale:.2f}"] = uniform
    share, global_l2 = largest_fitting(
        lambda k: global_l2_pruned(reference, example, k, na.granularity, na.min_channels),
        oracle.resource, target, 0.05, 1.0)
    candidates[f"global L2, keep {share:.0%}"] = global_l2
    paper = paper_widths(reference, example, cfg)
    if paper is not None:
        candidates["published pruned shape"] = pruned_to_widths(reference, example, paper)

    rows = []
    for name, model in candidates.items():
        seconds = 0.0
        if name not in ("reference (unpruned)", "NetAdapt"):
            start = time.perf_counter()
            finetune(model, task, budget, seed=cfg.seed + 7, progress=True, desc=name[:20])
            seconds = time.perf_counter() - start
        metrics = task.evaluate(model.eval(), "test")
        rows.append({"name": name, "resource": oracle.resource(model),
                     "macs": count_complexity(model, tuple(cfg.input_size)).macs, "finetune_s": seconds,
                     **{f"test_{k}": v for k, v in metrics.items()}})

    wait_until_quiet()
    timer = LatencyOracle(tuple(cfg.input_size), threads=cfg.resource.threads, repeats=args.repeats,
                          rounds=args.rounds)
    timings = timer.measure_many([m.eval() for m in candidates.values()])
    for row, timing in zip(rows, timings):
        row.update(latency_ms=timing.median_ms, latency_p10_ms=timing.p10_ms, latency_p90_ms=timing.p90_ms)
    base = rows[0]["latency_ms"]
    metric = f"test_{cfg.task.metric}"
    print(f"{cfg.name}: NetAdapt ({iterations} iterations, {oracle.name} oracle) against baselines at its resource "
          f"{target:.4g} {oracle.unit}; baselines fine-tuned {budget.steps} steps each; ONNX Runtime CPU, "
          f"{cfg.resource.threads} threads, input {list(cfg.input_size)}")
    print(f"{'network':<28}{'latency ms':>11}{'speedup':>9}{'MACs':>10}{cfg.task.metric:>9}{'rmse':>8}")
    for row in rows:
        print(f"{row['name']:<28}{row['latency_ms']:>11.2f}{base / row['latency_ms']:>8.2f}x"
              f"{row['macs'] / 1e6:>9.1f}M{row[metric]:>9.3f}{row.get('test_rmse', float('nan')):>8.3f}")
    out = args.out or f"benchmarks/results/headline-{cfg.name}.json"
    write_json_atomic(out, {"benchmark": "headline", "run_dir": str(run_dir), "config": cfg.name,
                            "oracle": oracle.name, "target": target, "finetune_steps": budget.steps,
                            "date": time.strftime("%Y-%m-%d"), "rows": rows})


if __name__ == "__main__":
    main()
