"""Proposal-evaluation throughput: the sequential executor against the Ray executor with 1 and 2 workers, one
torch thread per worker, on the same proposals (the first NetAdapt iteration of a config).

    python benchmarks/bench_ray.py experiments/fastdepth-quick.yaml --repeats 3

Each round runs every variant once, in turn (so drift in the machine's load hits all of them), after waiting (at
most --max-wait seconds) for the machine to be quiet; rounds go on until --repeats of them were quiet throughout
(other processes below --quiet-below of the CPUs in every pass), and the medians are over those. Each Ray variant
starts its own local instance with that many CPUs and first evaluates one proposal per worker untimed (worker
start-up, data rendering). Timed is one `executor.map` over all proposals, from submission to the last result.
Reported: proposals per minute, the speedup over sequential, the scaling efficiency of 2 workers (throughput /
(2 x the 1-worker throughput)), and the share of the CPUs other processes used during each timed pass. The network
is untrained: a fine-tune's cost does not depend on the weights.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from netadapt import create_model
from netadapt.io import write_json_atomic
from netadapt.latency.quiet import cpu_times, tree_ticks, wait_until_quiet
from netadapt.oracles import create_oracle
from netadapt.pruning.executors import SequentialExecutor
from netadapt.pruning.groups import channel_groups
from netadapt.pruning.proposal import IterationContext, Proposal, ProposalJob, evaluate_proposal
from netadapt.pruning.search import search_width
from netadapt.runs.config import ExecutorConfig, load_config
from netadapt.tasks import create_task


def first_iteration_jobs(cfg, model, limit: int | None) -> list[ProposalJob]:
    """The proposals of NetAdapt's first iteration (one per group that can meet the target), as jobs."""
    oracle = create_oracle(cfg)
    initial = float(oracle.resource(model))
    target = initial - cfg.netadapt.initial_reduction * initial
    groups = channel_groups(model, torch.randn(1, 3, *cfg.input_size))
    jobs = []
    for index, group in enumerate(groups):
        choice = search_width(model, group, target, lambda m: float(oracle.resource(m)), cfg.netadapt.granularity,
                              cfg.netadapt.min_channels)
        if choice is not None:
            proposal = Proposal(0, group.name, index, choice.width, choice.resource)
            jobs.append(ProposalJob(proposal, group, seed=(cfg.seed * 1_000_003 + index) % 2**31))
    return jobs[:limit] if limit else jobs


def timed_pass(executor, jobs, context) -> tuple[float, float]:
    """Seconds to evaluate every job, and the share of the CPUs other processes used meanwhile."""
    total0, idle0 = cpu_times()
    mine0 = tree_ticks(os.getpid())  # includes the Ray processes: a local instance is this process's child
    start = time.perf_counter()
    for job, outcome in executor.map(evaluate_proposal, jobs, context):
        if isinstance(outcome, BaseException):
            raise RuntimeError(f"proposal {job.proposal.group} failed: {outcome}")
    seconds = time.perf_counter() - start
    total1, idle1 = cpu_times()
    busy = (total1 - total0) - (idle1 - idle0) - (tree_ticks(os.getpid()) - mine0)
    return seconds, max(0.0, busy / max(1, total1 - total0))


def run_variant(name: str, cfg, model, jobs, task) -> tuple[float, float]:
    if name == "sequential":
        return timed_pass(SequentialExecutor(), jobs, IterationContext(parent=model, config=cfg, task=task))
    import ray

    from netadapt.pruning.ray_executor import RayExecutor

    workers = int(name.split()[1])
    ray.init(num_cpus=workers, logging_level="warning", include_dashboard=False)
    try:
        executor = RayExecutor(ExecutorConfig(name="ray", num_cpus=1))
        context = IterationContext(parent=model, config=cfg, task=None)
        timed_pass(executor, jobs[:workers], context)  # warm-up: start each worker, render its data
        return timed_pass(executor, jobs, context)
    finally:
        ray.shutdown()


def summarize(rounds: list[dict], variants: list[str], proposals: int) -> list[dict]:
    """Per variant: median seconds per pass over `rounds`, proposals/min, speedup, scaling efficiency."""
    rows = []
    for name in variants:
        median = statistics.median(r[name]["seconds"] for r in rounds)
        rows.append({"variant": name, "workers": 0 if name == "sequential" else int(name.split()[1]),
                     "median_s": median, "proposals_per_min": 60 * proposals / median,
                     "others_cpu_share_median": statistics.median(r[name]["others"] for r in rounds)})
    base, one = rows[0]["proposals_per_min"], rows[1]["proposals_per_min"]
    for row in rows:
        row["speedup"] = row["proposals_per_min"] / base
        row["scaling_efficiency"] = row["proposals_per_min"] / (row["workers"] * one) if row["workers"] else None
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--proposals", type=int, default=None, help="evaluate only the first N proposals")
    parser.add_argument("--repeats", type=int, default=3, help="quiet rounds of every variant to collect")
    parser.add_argument("--max-rounds", type=int, default=8, help="give up after this many rounds")
    parser.add_argument("--quiet-below", type=float, default=0.10,
                        help="a round counts as quiet if other processes used less than this share of the CPUs "
                             "during each of its passes")
    parser.add_argument("--max-wait", type=float, default=600.0,
                        help="seconds to wait for a quiet machine before each round (0: do not wait)")
    parser.add_argument("--out", default="benchmarks/results/ray_throughput.json")
    args = parser.parse_args()

    torch.set_num_threads(1)  # the sequential variant: one thread, as each Ray worker
    cfg = load_config(args.config, ["device=cpu", *args.overrides])
    torch.manual_seed(cfg.seed)
    model = create_model(cfg)
    jobs = first_iteration_jobs(cfg, model, args.proposals)
    task = create_task(cfg)
    evaluate_proposal(jobs[0], IterationContext(parent=model, config=cfg, task=task))  # sequential warm-up
    variants = ["sequential", "ray 1", "ray 2"]
    rounds: list[dict] = []
    waited = 0.0
    while len(rounds) < args.max_rounds and sum(r["quiet"] for r in rounds) < args.repeats:
        waited += wait_until_quiet(max_wait=args.max_wait) if args.max_wait > 0 else 0.0
        result = {}
        for name in variants:
            s, busy = run_variant(name, cfg, model, jobs, task)
            result[name] = {"seconds": s, "others": busy}
            print(f"round {len(rounds) + 1}: {name:<10} {s:7.1f} s, other processes {busy:.0%} of the CPUs",
                  flush=True)
        result["quiet"] = all(result[v]["others"] < args.quiet_below for v in variants)
        rounds.append(result)

    quiet = [r for r in rounds if r["quiet"]]
    rows = summarize(quiet or rounds, variants, len(jobs))
    which = f"{len(quiet)} quiet rounds" if quiet else f"all {len(rounds)} rounds (none was quiet)"
    print(f"\n{args.config}: {len(jobs)} proposals of the first iteration; medians over {which} of "
          f"{len(rounds)}; {cfg.input_size[0]}x{cfg.input_size[1]}, {cfg.netadapt.short_term.steps}-step "
          f"fine-tunes, {cfg.data.val_samples} val scenes; one torch thread per worker")
    print(f"{'variant':<12}{'s / pass':>10}{'proposals/min':>15}{'speedup':>9}{'efficiency':>12}{'others CPU':>12}")
    for r in rows:
        eff = f"{r['scaling_efficiency']:.0%}" if r["scaling_efficiency"] is not None else "-"
        print(f"{r['variant']:<12}{r['median_s']:>10.1f}{r['proposals_per_min']:>15.1f}{r['speedup']:>8.2f}x"
              f"{eff:>12}{r['others_cpu_share_median']:>12.0%}")
    write_json_atomic(args.out, {
        "benchmark": "ray_throughput", "config": args.config, "overrides": args.overrides, "proposals": len(jobs),
        "groups": [j.proposal.group for j in jobs], "threads_per_worker": 1, "cpus": os.cpu_count(),
        "torch": torch.__version__, "ray": __import__("ray").__version__, "date": time.strftime("%Y-%m-%d"),
        "quiet_below": args.quiet_below, "waited_for_quiet_s": waited, "summary_over": which,
        "rows": rows, "rounds": rounds,
    })


if __name__ == "__main__":
    main()
