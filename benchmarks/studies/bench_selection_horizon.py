"""Does a longer short-term fine-tune pick another proposal? The ranking of an iteration's proposals by horizon.

    python benchmarks/studies/bench_selection_horizon.py RUN_DIR --iteration 19 [--horizons 20 100 400] [--seeds 2]

Takes the proposals iteration K of a finished run fine-tuned (proposals.csv, status done), on its parent network
(iter-{K-1}.pt in RUN_DIR/checkpoints or --checkpoints DIR, e.g. rebuilt by
benchmarks/studies/replay_iterations.py), and fine-tunes each as the run did (the short-term recipe, distilled
from the parent) but on to the longest of --horizons steps, scoring it on --val-samples val scenes at every
horizon. The learning rate is constant, so the
first horizon's score is the score of a fine-tune of that length. Every proposal gets the same seeds (the same
batches). Prints each proposal's mean score per horizon and how often each would have been picked there.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

import torch
from bench_selection_noise import COMMON_SEEDS, parent_network

from netadapt.app.plots import load_run_models
from netadapt.io import write_json_atomic
from netadapt.pruning.finetune import finetune
from netadapt.pruning.groups import channel_groups, pruned_copy
from netadapt.runs.rundir import read_rows
from netadapt.tasks import create_task


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--iteration", type=int, required=True)
    parser.add_argument("--horizons", type=int, nargs="+", default=[20, 100, 400])
    parser.add_argument("--seeds", type=int, default=2, help=f"shared seeds (1 to {len(COMMON_SEEDS)})")
    parser.add_argument("--val-samples", type=int, default=400, help="val scenes each horizon is scored on")
    parser.add_argument("--distill", type=float, default=None, help="default: the run's short_term.distill")
    parser.add_argument("--checkpoints", default=None,
                        help="folder of the parent's checkpoint (default: RUN_DIR/checkpoints)")
    parser.add_argument("--out", default=None, help="default: benchmarks/results/selection-horizon-iterK.json")
    args = parser.parse_args()
    horizons = sorted(set(args.horizons))
    if horizons[0] < 1 or not 1 <= args.seeds <= len(COMMON_SEEDS):
        raise SystemExit(f"--horizons: positive step counts; --seeds: 1 to {len(COMMON_SEEDS)}")
    run = Path(args.run_dir)
    cfg, _, reference, _ = load_run_models(run)
    short = cfg.netadapt.short_term
    if short.schedule != "constant" or short.warmup_steps:
        raise SystemExit(f"{run}: short_term.schedule is {short.schedule} (warm-up {short.warmup_steps}); the "
                         f"horizons share one fine-tune only with a constant learning rate and no warm-up")
    recipe = dataclasses.replace(short, steps=horizons[-1],
                                 distill=short.distill if args.distill is None else args.distill)
    task = create_task(dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, val_samples=args.val_samples)))
    metric = task.metric
    example = torch.zeros(1, 3, *cfg.input_size)
    parent = parent_network(Path(args.checkpoints or run / "checkpoints"), reference, args.iteration, example)
    groups = {g.name: g for g in channel_groups(parent, example, exclude=cfg.netadapt.exclude)}
    done = [r for r in read_rows(run / "proposals.csv") if r["iteration"] == args.iteration and r["status"] == "done"]
    if not done:
        raise SystemExit(f"{run}/proposals.csv: no fine-tuned proposal in iteration {args.iteration}")
    kept = read_rows(run / "history.csv")[args.iteration]["group"]
    seeds = list(COMMON_SEEDS[:args.seeds])
    started = time.perf_counter()
    rows = []
    for r in done:
        scores = {h: [] for h in horizons}
        for seed in seeds:
            model = pruned_copy(parent, groups[r["group"]], int(r["width"]))
            state = None
            for h in horizons:
                result = finetune(model, task, recipe, seed=seed, progress=False, resume=state, stop_at=h,
                                  teacher=parent)
                state = result.state
                scores[h].append(task.evaluate(model, "val")[metric])
                print(f"{r['group']:>22}@{r['width']:<4} seed {seed}: {h:>5} steps, val {metric} "
                      f"{scores[h][-1]:.4f} ({args.val_samples} scenes)", flush=True)
        rows.append({"group": r["group"], "width": int(r["width"]), "kept_by_run": r["group"] == kept,
                     "run_score": float(r[f"val_{metric}"]),
                     "scores": {str(h): s for h, s in scores.items()},
                     "mean": {str(h): statistics.mean(s) for h, s in scores.items()},
                     "sd": {str(h): statistics.stdev(s) if len(s) > 1 else None for h, s in scores.items()}})
    picks = {str(h): [max(rows, key=lambda row: row["scores"][str(h)][s])["group"] for s in range(len(seeds))]
             for h in horizons}
    print(f"\niteration {args.iteration}, kept by the run: {kept}; val {metric} on {args.val_samples} scenes, "
          f"mean over seeds {seeds} (times picked)")
    print(f"{'proposal':>28} {'run':>7} " + " ".join(f"{str(h) + ' steps':>15}" for h in horizons))
    for row in rows:
        cells = " ".join(f"{row['mean'][str(h)]:>9.4f} ({picks[str(h)].count(row['group'])}/{len(seeds)})"
                         for h in horizons)
        print(f"{row['group'] + '@' + str(row['width']):>28} {row['run_score']:>7.4f} {cells}")
    out = Path(args.out or f"benchmarks/results/selection-horizon-iter{args.iteration}.json")
    write_json_atomic(out, {"benchmark": "selection_horizon", "run_dir": str(run), "iteration": args.iteration,
                            "metric": metric, "kept_by_run": kept, "val_samples": args.val_samples,
                            "horizons": horizons, "seeds": seeds, "distill": recipe.distill,
                            "threads": torch.get_num_threads(), "rows": rows, "picks": picks,
                            "seconds": round(time.perf_counter() - started, 1), "date": time.strftime("%Y-%m-%d")})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
