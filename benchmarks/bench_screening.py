"""Screening: what fine-tuning only the top-k proposals (ranked after BatchNorm re-estimation) saves in time and
costs in accuracy, against the full search, from the same trained reference network.

    python benchmarks/bench_screening.py experiments/fastdepth-quick.yaml \
        --reference runs/fastdepth-quick/checkpoints/reference.pt --top-k 4

Runs NetAdapt twice into temporary run directories (full search, then `netadapt.top_k`), with the reference given
as model.checkpoint so that neither run pretrains, and prints wall time, fine-tunes run, and the final network's
resource and test metrics.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from netadapt.app.run import run_experiment
from netadapt.io import write_json_atomic
from netadapt.runs.config import load_config
from netadapt.runs.rundir import read_rows


def one_run(config: str, overrides: list[str], out: Path) -> dict:
    cfg = load_config(config, overrides)
    start = time.perf_counter()
    result = run_experiment(cfg, out, progress=False)
    seconds = time.perf_counter() - start
    proposals = read_rows(out / "proposals.csv")
    return {"seconds": seconds, "finetunes": sum(1 for p in proposals if p["status"] == "done"),
            "screened_out": sum(1 for p in proposals if p["status"] == "screened_out"),
            "iterations": result.summary["iterations"], "resource": result.summary["resource_after"],
            "widths": result.widths, "test": result.summary["test_after"], "metric": cfg.task.metric}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--reference", required=True, help="trained reference checkpoint (model.checkpoint)")
    parser.add_argument("--top-k", type=int, default=4)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--out", default="benchmarks/results/screening.json")
    args = parser.parse_args()
    common = [f"model.checkpoint={args.reference}", "pretrain.steps=0", *args.overrides]
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        rows["full search"] = one_run(args.config, common, Path(tmp) / "full")
        rows[f"top_k={args.top_k}"] = one_run(args.config, [*common, f"netadapt.top_k={args.top_k}"],
                                              Path(tmp) / "screened")
    metric = next(iter(rows.values()))["metric"]
    print(f"{args.config}: full search against screening (reference {args.reference})")
    print(f"{'search':<14}{'wall s':>8}{'fine-tunes':>12}{'screened':>10}{'iterations':>11}{'resource':>12}"
          f"{metric:>9}")
    for name, r in rows.items():
        print(f"{name:<14}{r['seconds']:>8.0f}{r['finetunes']:>12}{r['screened_out']:>10}{r['iterations']:>11}"
              f"{r['resource']:>12.4g}{r['test'][metric]:>9.3f}")
    write_json_atomic(args.out, {"benchmark": "screening", "config": args.config, "reference": args.reference,
                                 "top_k": args.top_k, "date": time.strftime("%Y-%m-%d"), "rows": rows})


if __name__ == "__main__":
    main()
