"""Rebuild checkpoints of a finished run's iterations that it did not keep, by replaying the kept proposals.

    python benchmarks/studies/replay_iterations.py RUN_DIR --iterations 9 19 [--float16]

Replays iterations 0 to the last one asked for: each is its parent cut to the width history.csv records and
short-term fine-tuned with that proposal's seed, as the run did (`netadapt.pruning.replay`). Every step must keep
the channels widths.json records and score the val metric history.csv records (within --tolerance), or the
replay stops with the iteration that differs. Writes RUN_DIR/checkpoints/iter-NNNN.pt for the iterations asked
(the run's own format; `--float16` halves the file, as the shipped intermediate checkpoints are), which the
head-to-head's `--intermediate` reads. One short-term fine-tune per iteration: about half a minute each here.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import torch

from netadapt.app.plots import load_run_models
from netadapt.io import write_json_atomic
from netadapt.pruning.replay import replay_iterations
from netadapt.runs.checkpoint import save_checkpoint
from netadapt.runs.rundir import read_rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--iterations", type=int, nargs="+", required=True)
    parser.add_argument("--float16", action="store_true", help="store the weights as float16")
    parser.add_argument("--tolerance", type=float, default=1e-4, help="largest val metric gap to the run's")
    parser.add_argument("--out", default=None, help="default: RUN_DIR/checkpoints")
    args = parser.parse_args()
    run = Path(args.run_dir)
    out = Path(args.out) if args.out else run / "checkpoints"
    cfg, task, reference, _ = load_run_models(run)
    history = read_rows(run / "history.csv")
    prune_history = json.loads((run / "widths.json").read_text())["prune_history"]
    example = torch.zeros(1, 3, *cfg.input_size)
    metric = task.metric
    wanted = set(args.iterations)
    steps = []
    started = time.perf_counter()
    print(f"{'iteration':>9} {'group':>22} {'width':>5} {'val ' + metric + ' replayed':>18} {'run':>8} {'gap':>9}")
    for step in replay_iterations(reference, cfg, task, history, prune_history, example, max(wanted),
                                  tolerance=args.tolerance):
        gap = step.metrics[metric] - step.recorded
        print(f"{step.iteration:>9} {step.group:>22} {step.width:>5} {step.metrics[metric]:>18.6f} "
              f"{step.recorded:>8.6f} {gap:>+9.1e}", flush=True)
        steps.append({"iteration": step.iteration, "group": step.group, "width": step.width,
                      "replayed": step.metrics[metric], "recorded": step.recorded})
        if step.iteration in wanted:
            model = copy.deepcopy(step.model).half() if args.float16 else step.model
            path = out / f"iter-{step.iteration:04d}.pt"
            save_checkpoint(path, model, cfg.model,
                            extra={"prune_history": prune_history[:step.iteration + 1], "iteration": step.iteration,
                                   "replayed": True})
            print(f"wrote {path}", flush=True)
    write_json_atomic(out / "replay.json", {
        "benchmark": "replay_iterations", "run_dir": str(run), "metric": metric, "iterations": sorted(wanted),
        "float16": args.float16, "threads": torch.get_num_threads(), "tolerance": args.tolerance,
        "largest_gap": max(abs(s["replayed"] - s["recorded"]) for s in steps),
        "seconds": round(time.perf_counter() - started, 1), "date": time.strftime("%Y-%m-%d"), "steps": steps})


if __name__ == "__main__":
    main()
