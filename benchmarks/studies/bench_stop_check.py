"""How far to trust a measured stop: the engine's paired stop check, repeated on a finished run's last networks.

    python benchmarks/studies/bench_stop_check.py runs/flagship-24k --iterations 31 32 --trials 8 --round-calls 10 50 \
        --out benchmarks/results/stop_check.json

A run with `resource.confirm: stop` stops when the table prices its network within the budget and this machine,
timing it paired with the reference, agrees (netadapt.latency.paired). This asks that question again, `--trials`
times per network and block length, each time with a fresh sampler under the run's rule (confidence, min and max
rounds) and `--round-calls` calls per block; then one long interleaved measurement of all the networks (ONNX
Runtime, `--repeats` calls each over `--rounds` rounds) gives the share the checks estimate. The networks are
rebuilt from the run's history.csv widths, cut by L2 norm from its reference (weights do not change a network's
latency).

Prints a table (per network and block length: the checks' shares, how many said "within", how many of those were
resolved) and writes the JSON given by --out.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
from bench_budget_path import path_widths

from netadapt.app.plots import load_run_models
from netadapt.io import write_json_atomic
from netadapt.latency.paired import PairedRule, PairedSampler
from netadapt.latency.quiet import wait_until_quiet
from netadapt.oracles.latency import LatencyOracle
from netadapt.pruning.groups import pruned_to_widths


def checks(oracle: LatencyOracle, reference, model, required: float, rule: PairedRule, trials: int) -> list[dict]:
    """`trials` stop checks of `model` against `reference`, each with fresh rounds."""
    out = []
    for _ in range(trials):
        sampler = PairedSampler(oracle.block_timer(reference), oracle.block_timer, rule)
        verdict = sampler.saving(lambda: model, key="candidate", required=required)
        out.append({"measured_share": 1 - verdict.mean, "bound": verdict.bound, "rounds": verdict.rounds,
                    "meets": bool(verdict.meets), "resolved": bool(verdict.resolved)})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--iterations", type=int, nargs="+", required=True)
    parser.add_argument("--trials", type=int, default=8, help="stop checks per network and block length")
    parser.add_argument("--round-calls", type=int, nargs="+", default=None,
                        help="calls per block; default the run's resource.round_calls")
    parser.add_argument("--rounds", type=int, default=15, help="rounds of the long interleaved measurement")
    parser.add_argument("--repeats", type=int, default=200, help="calls per network in that measurement")
    parser.add_argument("--max-wait", type=float, default=1800.0, help="seconds to wait for a quiet machine")
    parser.add_argument("--out", default="benchmarks/results/stop_check.json")
    args = parser.parse_args()
    run_dir = Path(args.run_dir)
    cfg, _, reference, _ = load_run_models(run_dir)
    r = cfg.resource
    example = torch.zeros(1, 3, *cfg.input_size)
    widths = path_widths(run_dir, reference, example)
    missing = [i for i in args.iterations if i not in widths]
    if missing:
        raise SystemExit(f"bench_stop_check: {run_dir} has no iteration {missing[0]} (it has 0-{max(widths)})")
    reference = reference.eval()
    models = {i: pruned_to_widths(reference, example, widths[i]).eval() for i in args.iterations}
    budget = float(r.budget)
    oracle = LatencyOracle(tuple(cfg.input_size), r.backend, r.device, r.threads, r.warmup, r.repeats)

    waited = wait_until_quiet(max_wait=args.max_wait)
    rows = []
    for calls in args.round_calls or [r.round_calls]:
        rule = PairedRule(r.confidence, r.min_rounds, r.max_rounds, calls)
        for i, model in models.items():
            start = time.perf_counter()
            done = checks(oracle, reference, model, 1 - budget, rule, args.trials)
            rows.append({"iteration": i, "round_calls": calls, "checks": done,
                         "seconds": time.perf_counter() - start})
            print(f"iteration {i}, {calls} calls per block: shares "
                  + " ".join(f"{c['measured_share']:.3f}{'*' if c['meets'] else ''}" for c in done), flush=True)

    long = LatencyOracle(tuple(cfg.input_size), r.backend, r.device, r.threads, r.warmup, args.repeats, args.rounds)
    timings = long.measure_many([reference] + list(models.values()))
    ref_ms = timings[0].median_ms
    share = {i: t.median_ms / ref_ms for i, t in zip(models, timings[1:])}

    print(f"\nbudget: {budget:.3f} of the reference; the long measurement: reference {ref_ms:.2f} ms, "
          + ", ".join(f"iteration {i} {share[i]:.3f}" for i in models))
    print(f"{'iteration':>9}{'calls':>7}{'long share':>11}{'checks: median':>16}{'min':>7}{'max':>7}"
          f"{'within':>8}{'resolved':>9}{'s/check':>8}")
    for row in rows:
        shares = [c["measured_share"] for c in row["checks"]]
        within = [c for c in row["checks"] if c["meets"]]
        row["long_share"] = share[row["iteration"]]
        print(f"{row['iteration']:>9}{row['round_calls']:>7}{share[row['iteration']]:>11.3f}"
              f"{statistics.median(shares):>16.3f}{min(shares):>7.3f}{max(shares):>7.3f}"
              f"{len(within):>5}/{len(shares):<2}{sum(c['resolved'] for c in within):>9}"
              f"{row['seconds'] / len(shares):>8.1f}")
    write_json_atomic(Path(args.out), {
        "benchmark": "stop_check", "run_dir": str(run_dir), "config": cfg.name, "budget": budget,
        "rule": {"confidence": r.confidence, "min_rounds": r.min_rounds, "max_rounds": r.max_rounds},
        "trials": args.trials, "waited_for_quiet_s": waited, "date": time.strftime("%Y-%m-%d"),
        "reference_ms": ref_ms, "long_measurement": {"rounds": args.rounds, "repeats": args.repeats},
        "rows": rows})


if __name__ == "__main__":
    main()
