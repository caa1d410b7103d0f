"""Does any width profile beat uniform scaling at NetAdapt's latency? Random profiles at equal table latency, each
cut one-shot by L2 norm from the reference and given the head-to-head's common long-term fine-tune.

Profile i multiplies every channel group's uniform keep ratio by its own log-normal factor exp(spread * z), z drawn
from a generator seeded with i, and scales all ratios together to the largest that fits NetAdapt's final
table-predicted latency. So the profiles are as fast as the head-to-head's deciding networks by the table, and
differ from uniform scaling only in where the channels are kept. If none of them, nor NetAdapt's nor global L2's
widths, scores a point above uniform scaling after the same fine-tune, a better search step cannot buy that point
at this latency.

The rows of an earlier head-to-head (`--against`, made with the same steps and test split) come first in the JSON,
scores as measured there; the random profiles follow (family "random"). Every fine-tuned network is written to
WORK as it finishes, so a stopped benchmark resumes; `bench_head_to_head.py --retime OUT` then times them all end to
end, interleaved.

    python benchmarks/studies/bench_random_profiles.py benchmarks/results/flagship-recovery --profiles 4 --steps 1500 \
        --against benchmarks/results/head-to-head-1500/head-to-head-deciding.json --work runs/random-profiles \
        --out benchmarks/results/head-to-head-1500/random-profiles.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from netadapt.app.plots import load_run_models
from netadapt.io import write_json_atomic
from netadapt.oracles import create_oracle
from netadapt.plugins.tasks import create_task
from netadapt.pruning.baselines import largest_fitting
from netadapt.pruning.comparison import FINAL_NAME, Candidate, fine_tuned, netadapt_name, netadapt_network
from netadapt.pruning.groups import channel_groups, pruned_to_widths
from netadapt.pruning.uniform import uniform_widths
from netadapt.runs.rundir import read_rows


def profile_widths(groups, factors: dict[str, float], scale: float, granularity: int,
                   min_channels: int) -> dict[str, int]:
    """Each group's width times scale x its factor, on the grid `uniformly_pruned` uses for that group."""
    out = {}
    for g in groups:
        out.update(uniform_widths({g.name: g.width}, scale * factors[g.name],
                                  math.lcm(granularity, g.multiple_of), min_channels))
    return out


def random_factors(names: list[str], index: int, spread: float) -> dict[str, float]:
    """Profile `index`'s log-normal factor per group, the same on every machine."""
    z = np.random.default_rng(index).standard_normal(len(names))
    return {name: math.exp(spread * float(v)) for name, v in zip(names, z)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", help="a finished run with its checkpoints/ (the target latency is its final's)")
    parser.add_argument("--decide-at", type=int, default=None, metavar="ITER",
                        help="the target latency is NetAdapt's network's after this iteration (as in --against)")
    parser.add_argument("--profiles", type=int, default=4)
    parser.add_argument("--spread", type=float, default=0.5, help="standard deviation of the log keep factors")
    parser.add_argument("--steps", type=int, default=1500, help="long-term fine-tune steps, as in --against")
    parser.add_argument("--seed", type=int, default=0, help="the fine-tune's seed")
    parser.add_argument("--test-samples", type=int, default=1000)
    parser.add_argument("--against", required=True, metavar="JSON", help="a head-to-head JSON to compare with")
    parser.add_argument("--work", default="runs/random-profiles", help="folder for the fine-tuned networks (resume)")
    parser.add_argument("--out", default="benchmarks/results/random-profiles.json")
    args = parser.parse_args()
    earlier = json.loads(Path(args.against).read_text())
    if earlier["steps"] != args.steps or earlier["test_samples"] != args.test_samples:
        raise SystemExit(f"--against {args.against}: made with {earlier['steps']} steps and "
                         f"{earlier['test_samples']} test scenes, not {args.steps} and {args.test_samples}")
    run_dir, work = Path(args.run_dir), Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    cfg, _, reference, _ = load_run_models(run_dir)
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, test_samples=args.test_samples))
    task, na, metric = create_task(cfg), cfg.netadapt, cfg.task.metric
    recipe = dataclasses.replace(na.long_term, steps=args.steps)
    table = create_oracle(cfg, "lut")
    example = torch.zeros(1, 3, *cfg.input_size)
    last = len(read_rows(run_dir / "history.csv")) - 1
    at = last if args.decide_at is None else args.decide_at
    decided_by = earlier.get("decided_by", FINAL_NAME)
    if decided_by != netadapt_name(at, last):
        raise SystemExit(f"--against {args.against}: decided by {decided_by}, not at --decide-at {args.decide_at}")
    target = table.resource(netadapt_network(run_dir, reference, at, example))
    groups = channel_groups(reference, example)

    rows = list(earlier["rows"])
    uniform = next(r for r in rows if r["family"] == "uniform")
    for i in range(args.profiles):
        factors = random_factors([g.name for g in groups], i, args.spread)
        def build(s, factors=factors):
            return pruned_to_widths(reference, example,
                                    profile_widths(groups, factors, s, na.granularity, na.min_channels))

        scale, model = largest_fitting(build, table.resource, target, 0.05, 1.0 / min(factors.values()))
        start = time.perf_counter()
        c = Candidate(f"random profile {i}", "random", float(i), 1, model)
        scores = task.evaluate(fine_tuned(work, c, args.seed, cfg, task, reference, recipe).eval(), "test")
        row = {"name": c.name, "family": "random", "knob": float(i), "seeds": 1, "scores_reused_from": None,
               "predicted_ms": table.resource(model), "scale": scale, "spread": args.spread,
               "widths": {g.name: g.width for g in channel_groups(model, example)},
               "seconds": round(time.perf_counter() - start, 1)}
        for k, v in scores.items():
            row.update({f"test_{k}": v, f"test_{k}_sd": 0.0, f"test_{k}_seeds": [v]})
        rows.append(row)
        print(f"{c.name}: table {row['predicted_ms']:.3f} ms (target {target:.3f}), test {metric} "
              f"{row[f'test_{metric}']:.4f}, {row[f'test_{metric}'] - uniform[f'test_{metric}']:+.4f} against "
              f"{uniform['name']}")
        write_json_atomic(args.out, {**earlier, "benchmark": "random_profiles", "against": args.against,
                                     "profiles": i + 1, "spread": args.spread, "seed": args.seed,
                                     "target_ms": target, "date": time.strftime("%Y-%m-%d"), "rows": rows})


if __name__ == "__main__":
    main()
