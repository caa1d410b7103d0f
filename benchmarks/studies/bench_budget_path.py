"""Where a lut run's budget lands in measured latency: a run's search path, priced by the table and timed end to end.

    python benchmarks/studies/bench_budget_path.py benchmarks/results/flagship-recovery --budget 0.5 \
        --out benchmarks/results/budget_path.json

A run on the `lut` oracle stops when the table's price of its network falls to the budget, a fraction of the
table's price of the reference. The target a user cares about is measured. This rebuilds the reference and the
networks of every iteration (their widths from `history.csv`, cut by L2 norm from the run's reference: the
weights do not change a network's latency) and prices each with the run's table as it is now. It times end to end
in ONNX Runtime, interleaved, in several sittings on a quiet machine, the reference and the iterations asked
(`--iterations`; by default the first at or below the budget, the one before it, and the last). For each
network: the table's fraction of the reference, the measured fraction (median over sittings of the per-sitting
ratio), and their ratio, which is the table's error on the reduction; then the first iteration of the path at or
below the budget and its measured speedup: where a run with this table would stop, if it took the same path.

Prints a table; writes the JSON given by --out.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

from netadapt.app.plots import load_run_models
from netadapt.io import write_json_atomic
from netadapt.latency.quiet import wait_until_quiet
from netadapt.oracles import create_oracle
from netadapt.oracles.latency import LatencyOracle
from netadapt.pruning.groups import channel_groups, pruned_to_widths
from netadapt.runs.rundir import read_rows


def path_widths(run_dir: Path, reference, example) -> dict[int, dict[str, int]]:
    """Each iteration's group widths, from the run's history.csv, by group name."""
    names = [g.name for g in channel_groups(reference, example)]
    out = {}
    for row in read_rows(run_dir / "history.csv"):
        i, widths = int(row["iteration"]), [int(w) for w in row["widths"].split()]
        if len(widths) != len(names):
            raise SystemExit(f"bench_budget_path: iteration {i} has {len(widths)} widths, the reference "
                             f"{len(names)} groups: is {run_dir} a run of this config?")
        out[i] = dict(zip(names, widths))
    return out


def default_iterations(path: dict[int, float], initial: float, budget: float) -> list[int]:
    """The first iteration at or below the budget on the table, the one before it, and the last."""
    last = max(path)
    first = next((i for i in sorted(path) if path[i] <= budget * initial), last)
    return [i for i in (first - 1, first, last) if i in path]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--iterations", type=int, nargs="+", default=None,
                        help="iterations to time; default the first at or below the budget, the one before, the last")
    parser.add_argument("--budget", type=float, default=None, help="fraction of the reference; default the run's")
    parser.add_argument("--sittings", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=200, help="timed calls per network, over all rounds")
    parser.add_argument("--max-wait", type=float, default=1800.0, help="seconds to wait for a quiet machine")
    parser.add_argument("--out", default="benchmarks/results/budget_path.json")
    args = parser.parse_args()
    run_dir = Path(args.run_dir)
    cfg, _, reference, _ = load_run_models(run_dir)
    budget = args.budget if args.budget is not None else float(cfg.resource.budget)
    size = tuple(cfg.input_size)
    example = torch.zeros(1, 3, *size)
    table = create_oracle(cfg, "lut")
    widths = path_widths(run_dir, reference, example)
    networks = {i: pruned_to_widths(reference, example, w).eval() for i, w in widths.items()}
    path = {i: table.resource(m) for i, m in networks.items()}
    initial = table.resource(reference)
    for i, ms in path.items():
        print(f"iteration {i:3d}: table {ms:.3f} ms, {ms / initial:.3f} of the reference")
    iterations = sorted(set(args.iterations or default_iterations(path, initial, budget)))
    missing = [i for i in iterations if i not in path]
    if missing:
        raise SystemExit(f"bench_budget_path: no iteration {missing} in {run_dir / 'history.csv'} "
                         f"(it has 0-{max(path)})")
    models = [reference.eval()] + [networks[i] for i in iterations]
    priced = [initial] + [path[i] for i in iterations]
    waited = wait_until_quiet(max_wait=args.max_wait)
    sittings = []
    for s in range(args.sittings):
        timer = LatencyOracle(size, threads=cfg.resource.threads, repeats=args.repeats, rounds=args.rounds)
        sittings.append([t.median_ms for t in timer.measure_many(models)])
        print(f"sitting {s + 1}/{args.sittings}: reference {sittings[-1][0]:.3f} ms, " + ", ".join(
            f"iteration {i} {sittings[-1][0] / ms:.3f}x" for i, ms in zip(iterations, sittings[-1][1:])), flush=True)
    rows = []
    for k, name in enumerate(["reference"] + [f"iteration {i}" for i in iterations]):
        measured_fraction = statistics.median(s[k] / s[0] for s in sittings)
        table_fraction = priced[k] / priced[0]
        rows.append({"name": name, "iteration": None if k == 0 else iterations[k - 1],
                     "widths": None if k == 0 else widths[iterations[k - 1]],
                     "table_ms": priced[k], "table_fraction": table_fraction,
                     "measured_ms": statistics.median(s[k] for s in sittings),
                     "measured_ms_sittings": [s[k] for s in sittings],
                     "measured_fraction": measured_fraction, "speedup": 1.0 / measured_fraction,
                     "table_over_measured_fraction": table_fraction / measured_fraction})
    print(f"{'network':<14} {'table ms':>9} {'table frac':>10} {'measured ms':>11} {'meas frac':>9} "
          f"{'speedup':>8} {'table/meas':>10}")
    for r in rows:
        print(f"{r['name']:<14} {r['table_ms']:9.3f} {r['table_fraction']:10.3f} {r['measured_ms']:11.3f} "
              f"{r['measured_fraction']:9.3f} {r['speedup']:7.2f}x {r['table_over_measured_fraction']:10.3f}")
    stop = next((r for r in rows[1:] if r["table_fraction"] <= budget), None)
    if stop is None:
        line = f"no iteration asked reaches a table budget of {budget:g} of the reference"
    else:
        line = (f"a table budget of {budget:g} of the reference is first met at {stop['name']} "
                f"(table {stop['table_fraction']:.3f}): measured {stop['speedup']:.2f}x faster than the reference")
    print(line)
    write_json_atomic(Path(args.out), {"run_dir": str(run_dir), "table": cfg.resource.table, "budget": budget,
                                       "sittings": args.sittings, "rounds": args.rounds, "repeats": args.repeats,
                                       "waited_for_quiet_s": waited, "date": time.strftime("%Y-%m-%d"),
                                       "rows": rows, "stop": line})


if __name__ == "__main__":
    main()
