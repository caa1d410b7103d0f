"""Is it the shape or the path? A finished run's final widths, pruned one-shot by L2 norm from the reference, given
the head-to-head's common long-term fine-tune, scored on the test split.

Compared with the head-to-head's rows for the same seed: NetAdapt's own network (the same widths, reached by the
search's iterations and their short-term fine-tunes) and the uniform and global L2 networks at its latency (other
widths, one-shot from the reference). If the one-shot copy of NetAdapt's widths scores like NetAdapt's own network,
the search's path adds nothing and its widths decide; if it scores below the baselines, the widths are the weak
part.

    python benchmarks/studies/bench_shape_only.py benchmarks/results/flagship --steps 500 --seed 0
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import torch

from netadapt.io import write_json_atomic
from netadapt.plugins.tasks import create_task
from netadapt.pruning.comparison import Candidate, fine_tuned
from netadapt.pruning.groups import pruned_to_widths
from netadapt.runs.checkpoint import create_model
from netadapt.runs.config import load_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", help="a finished run (its config.yaml and widths.json)")
    parser.add_argument("--steps", type=int, default=500, help="long-term fine-tune steps (the head-to-head's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--test-samples", type=int, default=1000)
    parser.add_argument("--work", default="runs/shape-only", help="folder for the fine-tuned network (resume)")
    parser.add_argument("--out", default="benchmarks/results/shape_only.json")
    args = parser.parse_args()
    run_dir = Path(args.run_dir)
    cfg = load_config(run_dir / "config.yaml")
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, test_samples=args.test_samples))
    task = create_task(cfg)
    reference = create_model(cfg)
    example = torch.zeros(1, 3, *cfg.input_size)
    widths = json.loads((run_dir / "widths.json").read_text())["groups"]
    model = pruned_to_widths(reference, example, widths)
    recipe = dataclasses.replace(cfg.netadapt.long_term, steps=args.steps)
    start = time.perf_counter()
    Path(args.work).mkdir(parents=True, exist_ok=True)
    model = fine_tuned(Path(args.work), Candidate("NetAdapt shape one-shot", "shape", None, 1, model), args.seed,
                       cfg, task, reference, recipe).eval()
    metrics = task.evaluate(model, "test")
    print(f"NetAdapt's widths, one-shot L2 from the reference, {args.steps} steps, seed {args.seed}: "
          f"test {cfg.task.metric} {metrics[cfg.task.metric]:.4f}")
    write_json_atomic(args.out, {"benchmark": "shape_only", "run_dir": str(run_dir), "steps": args.steps,
                                 "seed": args.seed, "test_samples": args.test_samples, "widths": widths,
                                 "test": metrics, "seconds": round(time.perf_counter() - start, 1),
                                 "date": time.strftime("%Y-%m-%d")})


if __name__ == "__main__":
    main()
