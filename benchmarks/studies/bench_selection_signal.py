"""How much the short-term score that NetAdapt selects on says about a proposal's long-term quality.

    python benchmarks/studies/bench_selection_signal.py RUN_DIR [--seeds 3] [--long-steps 150]

From a finished run's reference network, rebuilds the first iteration's proposals (the groups and widths in
proposals.csv), then for each: the short-term fine-tune of the run's config repeated with several seeds (the
spread says how noisy the selection signal is), and one long-term fine-tune (what the choice is for). Prints
the val score after each short-term fine-tune, its spread across seeds, and the test score after the long one.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

import torch

from netadapt import create_model
from netadapt.io import write_json_atomic
from netadapt.pruning.finetune import finetune
from netadapt.pruning.groups import channel_groups, pruned_copy
from netadapt.runs.checkpoint import read_checkpoint
from netadapt.runs.config import load_config
from netadapt.runs.rundir import read_rows
from netadapt.tasks import create_task


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--long-steps", type=int, default=None, help="default: the run's long_term.steps")
    parser.add_argument("--out", default="benchmarks/results/selection_signal.json")
    args = parser.parse_args()
    run = Path(args.run_dir)
    cfg = load_config(run / "config.yaml")
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, checkpoint=None))
    torch.set_num_threads(cfg.resource.threads)
    task = create_task(cfg)
    reference = create_model(cfg)
    reference.load_state_dict(read_checkpoint(run / "checkpoints" / "reference.pt")["state_dict"])
    example = torch.zeros(1, 3, *cfg.input_size)
    groups = {g.name: g for g in channel_groups(reference, example)}
    first = [p for p in read_rows(run / "proposals.csv") if int(p["iteration"]) == 0 and p["status"] == "done"]
    long_cfg = cfg.netadapt.long_term
    if args.long_steps is not None:
        long_cfg = dataclasses.replace(long_cfg, steps=args.long_steps)
    metric = cfg.task.metric
    rows = []
    started = time.perf_counter()
    for p in first:
        scores = []
        for seed in range(args.seeds):
            model = pruned_copy(reference, groups[p["group"]], int(p["width"]))
            finetune(model, task, cfg.netadapt.short_term, seed=1000 + seed, progress=False)
            scores.append(task.evaluate(model, "val")[metric])
        model = pruned_copy(reference, groups[p["group"]], int(p["width"]))
        finetune(model, task, long_cfg, seed=0, progress=False)
        long_test = task.evaluate(model, "test")[metric]
        rows.append({"group": p["group"], "width": int(p["width"]), "run_score": p["score"], "short_val": scores,
                     "short_mean": statistics.mean(scores), "short_sd": statistics.pstdev(scores),
                     "long_test": long_test})
        print(f"{p['group']:>22}@{p['width']:<4} short-term val {metric}: "
              f"{' '.join(f'{s:.3f}' for s in scores)} (mean {statistics.mean(scores):.3f}, sd "
              f"{statistics.pstdev(scores):.3f}); after {long_cfg.steps} steps, test {long_test:.3f}", flush=True)
    by_short = sorted(rows, key=lambda r: -r["short_mean"])
    by_long = sorted(rows, key=lambda r: -r["long_test"])
    print(f"\nshort-term ranking: {[r['group'] for r in by_short]}")
    print(f"long-term ranking:  {[r['group'] for r in by_long]}")
    write_json_atomic(args.out, {"run_dir": str(run), "metric": metric, "seeds": args.seeds,
                                 "short_steps": cfg.netadapt.short_term.steps, "long_steps": long_cfg.steps,
                                 "val_samples": cfg.data.val_samples, "rows": rows,
                                 "seconds": round(time.perf_counter() - started, 1)})


if __name__ == "__main__":
    main()
