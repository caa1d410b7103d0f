"""Would a step spread over every group have won a run's iterations? One uniform-step candidate per iteration.

    python benchmarks/studies/bench_spread_step.py RUN_DIR --last 8 --table TABLE.csv --out spread.json

A finished run's iterations 0..`--last` are made again: each kept group cut to the width history.csv records (by
L2 norm) and short-term fine-tuned with that proposal's seed. (`netadapt.pruning.replay` also requires the run's
very channels; on another thread count the weights differ in their last digits and an L2 ranking can turn, so
this follows the run's widths, and records the run's own score beside the replayed one.)

At each iteration one more candidate is built from the same parent, the one `netadapt.spread` would propose
(`netadapt.pruning.spread`): every group scaled by one factor, the largest whose network the run's table
(`--table`, the one it searched on) prices at or below the iteration's target, within the run's floors and
`max_cut`. It is cut from the parent by L2 norm, scored by the run's screen (BatchNorm re-estimated, no
training), short-term fine-tuned as a proposal is (the short-term recipe, distilled from the parent) and compared
with the kept proposal's replay. The JSON has, per iteration, the candidate's widths and cuts, table latency,
screen score and rank among the run's screen scores, its val metric after the fine-tune, and the kept
proposal's.

What it answers: whether a proposal that spreads one iteration's reduction over every group would have been
chosen, at which iterations, and by how much. Not what it would make of the final network: the run's path is
followed, whatever the candidate scores.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import torch
from torch import nn

from netadapt.io import write_json_atomic
from netadapt.oracles import create_oracle
from netadapt.plugins.tasks import create_task
from netadapt.pruning.floors import WidthFloors
from netadapt.pruning.groups import channel_groups
from netadapt.pruning.iteration_proposals import OraclePricer
from netadapt.pruning.proposal import IterationContext, Proposal, ProposalJob, evaluate_proposal, proposal_seed
from netadapt.pruning.screening import screen
from netadapt.pruning.spread import SPREAD, spread_widths
from netadapt.runs.checkpoint import create_model
from netadapt.runs.config import load_config
from netadapt.runs.rundir import read_rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--last", type=int, required=True, help="the last iteration to replay and compare at")
    parser.add_argument("--table", required=True, help="the latency table the run searched on (CSV)")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    run_dir = Path(args.run_dir)
    cfg = load_config(run_dir / "config.yaml")
    cfg = dataclasses.replace(cfg, resource=dataclasses.replace(cfg.resource, table=args.table))
    task, metric, na = create_task(cfg), cfg.task.metric, cfg.netadapt
    example = torch.zeros(1, 3, *cfg.input_size)
    reference = create_model(cfg).eval()
    oracle = create_oracle(cfg)
    history, proposals = read_rows(run_dir / "history.csv"), read_rows(run_dir / "proposals.csv")
    initial = float(oracle.resource(reference))
    recorded = json.loads((run_dir / "summary.json").read_text())["resource_before"]
    if abs(initial - recorded) > 1e-6 * recorded:
        raise SystemExit(f"--table {args.table} prices the reference at {initial:.4f} {oracle.unit}, the run at "
                         f"{recorded:.4f}: not the table the run searched on")
    floors = WidthFloors.of(na, reference, example)
    higher = getattr(task, "higher_is_better", {}).get(metric, True)
    pricer = OraclePricer(oracle, example)

    def price_of(model: nn.Module):
        return pricer(model) or (lambda m: float(oracle.resource(m)))

    rows, parent, parent_resource = [], reference, initial
    for i in range(args.last + 1):
        record = history[i]
        start = time.perf_counter()
        target = float(record["target"])
        kept_model, kept_val = replay_step(parent, record, cfg, task, example)
        groups = channel_groups(parent, example, exclude=na.exclude)
        found = spread_widths(parent, groups, example, price_of(parent), target, na.granularity, floors)
        tried = [r for r in proposals if int(r["iteration"]) == i and r.get("screen_score") not in (None, "")]
        row = {"iteration": i, "target": target, "parent_resource": parent_resource,
               "kept": {"group": record["group"], "width": int(record["width"]),
                        "resource": float(record["resource"]), f"val_{metric}": kept_val,
                        f"val_{metric}_recorded": float(record[f"val_{metric}"])},
               "screen_scores": sorted((float(r["screen_score"]) for r in tried), reverse=True)}
        if found is None:
            row["spread"] = None
        else:
            widths, cost = found
            spread = Proposal(i, SPREAD, len(groups), 0, cost, tuple(widths.items()))
            screened = screen(parent, groups, [spread], task, na, cfg.seed, "cpu", higher, example)[spread][0]
            job = ProposalJob(spread, None, proposal_seed(cfg.seed, i, spread.group_index))
            val = float(evaluate_proposal(job, IterationContext(parent=parent, config=cfg, task=task)).metrics[metric])
            row["spread"] = {"widths": widths, "cut": {g.name: g.width - widths[g.name] for g in groups},
                             "resource": cost,
                             "screen_score": screened,
                             "screen_rank": 1 + sum(s > screened for s in row["screen_scores"]),
                             f"val_{metric}": val,
                             "lead_over_kept": val - row["kept"][f"val_{metric}"]}
        row["seconds"] = time.perf_counter() - start
        rows.append(row)
        s = row["spread"]
        print(f"iteration {i}: kept {record['group']} -> {record['width']} val {metric} "
              f"{row['kept'][f'val_{metric}']:.4f}; spread "
              + ("none fits" if s is None else
                 f"({s['resource']:.3f} <= {target:.3f}) screen rank {s['screen_rank']}, "
                 f"val {metric} {s[f'val_{metric}']:.4f} ({s['lead_over_kept'] * 100:+.2f} points)"))
        parent, parent_resource = kept_model, float(record["resource"])
    write_json_atomic(Path(args.out), {"benchmark": "spread_step", "run_dir": str(run_dir), "table": args.table,
                                       "metric": metric, "top_k": na.top_k, "max_cut": na.max_cut,
                                       "date": time.strftime("%Y-%m-%d"), "iterations": rows})


def replay_step(parent: nn.Module, record: dict, cfg, task, example: torch.Tensor) -> tuple[nn.Module, float]:
    """The iteration `record` (a history.csv row) kept, made again from `parent`: its group cut to its width by L2
    norm and short-term fine-tuned with its proposal's seed; the network and its val metric."""
    groups = channel_groups(parent, example, exclude=cfg.netadapt.exclude)
    index = next((k for k, g in enumerate(groups) if g.name == record["group"]), None)
    if index is None:
        raise SystemExit(f"iteration {record['iteration']}: the run cut group {record['group']!r}, which the "
                         f"replayed network does not have (groups: {', '.join(g.name for g in groups)})")
    i, width = int(record["iteration"]), int(record["width"])
    job = ProposalJob(Proposal(i, groups[index].name, index, width, float(record["resource"])), groups[index],
                      proposal_seed(cfg.seed, i, index))
    outcome = evaluate_proposal(job, IterationContext(parent=parent, config=cfg, task=task))
    return outcome.model.eval(), float(outcome.metrics[cfg.task.metric])


if __name__ == "__main__":
    main()
