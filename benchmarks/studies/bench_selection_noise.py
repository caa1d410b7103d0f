"""Is an iteration's pick decided by its proposals or by the noise of the short-term fine-tune and the val split?

    python benchmarks/studies/bench_selection_noise.py RUN_DIR --iteration 19 [--seeds 4] [--val-samples 400]

Takes the proposals iteration K of a finished run fine-tuned (proposals.csv, status done), on its parent network
(iter-{K-1}.pt in RUN_DIR/checkpoints or --checkpoints DIR, e.g. rebuilt by benchmarks/studies/replay_iterations.py; the
reference for K = 0), and fine-tunes each again as the run did (`evaluate_proposal`): first with the run's own
seed, which must give the run's score back, then with --seeds other seeds, the same for every proposal (the same
training batches, so the proposals are compared on equal terms). Each is scored on the run's val split and on a
larger one of --val-samples scenes (the first scenes of which are the run's). Prints, per proposal, the scores,
their mean and spread over seeds, and how often each proposal would have been picked.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

import torch

from netadapt.app.plots import load_run_models
from netadapt.io import write_json_atomic
from netadapt.pruning.comparison import iteration_network
from netadapt.pruning.groups import channel_groups
from netadapt.pruning.proposal import IterationContext, Proposal, ProposalJob, evaluate_proposal, proposal_seed
from netadapt.runs.rundir import read_rows
from netadapt.tasks import create_task

COMMON_SEEDS = (101, 202, 303, 404, 505, 606, 707, 808)


def parent_network(checkpoints: Path, reference, iteration: int, example):
    """The network iteration `iteration` started from."""
    if iteration == 0:
        return reference
    return iteration_network(checkpoints, reference, iteration - 1, example).eval()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--iteration", type=int, required=True)
    parser.add_argument("--seeds", type=int, default=4, help=f"seeds besides the run's (at most {len(COMMON_SEEDS)})")
    parser.add_argument("--val-samples", type=int, default=400, help="scenes of the larger val split")
    parser.add_argument("--checkpoints", default=None,
                        help="folder of the parent's checkpoint (default: RUN_DIR/checkpoints)")
    parser.add_argument("--out", default=None, help="default: benchmarks/results/selection-noise-iterK.json")
    args = parser.parse_args()
    if not 0 <= args.seeds <= len(COMMON_SEEDS):
        raise SystemExit(f"--seeds: 0 to {len(COMMON_SEEDS)}")
    run = Path(args.run_dir)
    cfg, task, reference, _ = load_run_models(run)
    if args.val_samples <= cfg.data.val_samples:
        raise SystemExit(f"--val-samples: more than the run's {cfg.data.val_samples}")
    large = create_task(dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, val_samples=args.val_samples)))
    metric = task.metric
    example = torch.zeros(1, 3, *cfg.input_size)
    parent = parent_network(Path(args.checkpoints or run / "checkpoints"), reference, args.iteration, example)
    groups = channel_groups(parent, example, exclude=cfg.netadapt.exclude)
    index = {g.name: i for i, g in enumerate(groups)}
    done = [r for r in read_rows(run / "proposals.csv") if r["iteration"] == args.iteration and r["status"] == "done"]
    if not done:
        raise SystemExit(f"{run}/proposals.csv: no fine-tuned proposal in iteration {args.iteration}")
    kept = read_rows(run / "history.csv")[args.iteration]["group"]
    context = IterationContext(parent=parent, config=cfg, task=task)
    started = time.perf_counter()
    rows = []
    for r in done:
        i = index[r["group"]]
        proposal = Proposal(args.iteration, r["group"], i, int(r["width"]), float(r["resource"]))
        seeds = [proposal_seed(cfg.seed, args.iteration, i)] + list(COMMON_SEEDS[:args.seeds])
        small, big = [], []
        for seed in seeds:
            outcome = evaluate_proposal(ProposalJob(proposal, groups[i], seed), context)
            small.append(outcome.metrics[metric])
            big.append(large.evaluate(outcome.model, "val")[metric])
            print(f"{r['group']:>22}@{r['width']:<4} seed {seed:>10}: val {metric} {small[-1]:.4f} "
                  f"({cfg.data.val_samples} scenes), {big[-1]:.4f} ({args.val_samples})", flush=True)
        rows.append({"group": r["group"], "width": int(r["width"]), "kept_by_run": r["group"] == kept,
                     "run_score": float(r[f"val_{metric}"]), "run_seed_score": small[0],
                     "common_seeds": list(COMMON_SEEDS[:args.seeds]), "val": small[1:], "val_large": big[1:],
                     "run_seed_val_large": big[0]})
    picks = {key: [max(rows, key=lambda row: row[key][s])["group"] for s in range(args.seeds)]
             for key in ("val", "val_large")}
    print(f"\niteration {args.iteration}, kept by the run: {kept}")
    print(f"{'proposal':>28} {'run':>7} {'replayed':>8} {'mean':>7} {'sd':>6} {'mean L':>7} {'sd L':>6} "
          f"{'picked':>7} {'picked L':>8}")
    for row in rows:
        for key in ("val", "val_large"):
            row[f"{key}_mean"] = statistics.mean(row[key]) if row[key] else None
            row[f"{key}_sd"] = statistics.stdev(row[key]) if len(row[key]) > 1 else None
            row[f"{key}_picked"] = picks[key].count(row["group"])
        print(f"{row['group'] + '@' + str(row['width']):>28} {row['run_score']:>7.4f} {row['run_seed_score']:>8.4f} "
              f"{row['val_mean'] or 0:>7.4f} {row['val_sd'] or 0:>6.4f} {row['val_large_mean'] or 0:>7.4f} "
              f"{row['val_large_sd'] or 0:>6.4f} {row['val_picked']:>7} {row['val_large_picked']:>8}")
    out = Path(args.out or f"benchmarks/results/selection-noise-iter{args.iteration}.json")
    write_json_atomic(out, {"benchmark": "selection_noise", "run_dir": str(run), "iteration": args.iteration,
                            "metric": metric, "kept_by_run": kept, "val_samples": cfg.data.val_samples,
                            "val_samples_large": args.val_samples, "short_term_steps": cfg.netadapt.short_term.steps,
                            "threads": torch.get_num_threads(), "rows": rows, "picks": picks,
                            "seconds": round(time.perf_counter() - started, 1), "date": time.strftime("%Y-%m-%d")})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
