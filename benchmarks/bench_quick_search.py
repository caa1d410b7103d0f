"""Search variants at quick scale: each a `netadapt run` of one config with some keys overridden, over seeds, and how
its trajectory lies against uniform width scaling with the same short-term fine-tune.

    python benchmarks/bench_quick_search.py experiments/fastdepth-quick.yaml --seeds 0 \
        --variant shipped= --variant cap50="netadapt.max_cut=0.5" --out benchmarks/results/quick_search.json

Each variant runs once per seed into WORK/VARIANT-sSEED (an existing finished run is read, not run again; a stopped
one is resumed). Per run it prints the wall time, the iterations, the worst and the mean margin of the short-term
fine-tuned val metric over the run's own uniform baseline at the same resource (netadapt.app.trajectory; give the
runs uniform factors down to the budget with --set netadapt.uniform_baseline=[...]), the final network's test metric,
its measured speedup and, where netadapt.compare_uniform is on, which network to ship and by how much.
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

from netadapt.app.trajectory import trajectory_margins
from netadapt.io import write_json_atomic
from netadapt.latency.fingerprint import device_fingerprint
from netadapt.runs.rundir import read_rows


def run_variant(config: str, out: Path, overrides: list[str], seed: int) -> float | None:
    """Run (or resume) one variant; its wall time in seconds, None if it had finished before."""
    if (out / "summary.json").is_file():
        return None
    command = [sys.executable, "-m", "netadapt", "run", config, "--out", str(out), "--set", f"seed={seed}"]
    for item in overrides:
        command += ["--set", item]
    if out.exists():
        command.append("--resume")
    print("$", shlex.join(command), flush=True)
    start = time.perf_counter()
    proc = subprocess.run(command)
    if proc.returncode not in (0, 3):  # 3: the run ended above its budget, and says so
        raise SystemExit(f"{out}: netadapt run exited {proc.returncode}")
    return time.perf_counter() - start


def read_run(out: Path, seconds: float | None) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    history = read_rows(out / "history.csv")
    margins = trajectory_margins(summary, history)
    known = [m["margin"] for m in margins if m["margin"] is not None]
    metric = summary["metric"]
    row = {"run": str(out), "seconds": seconds, "iterations": summary["iterations"],
           "budget_met": summary["budget_met"], "worst_margin": min(known) if known else None,
           "mean_margin": statistics.fmean(known) if known else None, "uncovered": len(margins) - len(known),
           "margins": margins, "test": summary["test_after"][metric],
           "speedup": summary["latency_before_ms"] / summary["latency_after_ms"],
           "widths": json.loads((out / "widths.json").read_text())["groups"]}
    if "ship" in summary:
        ship = summary["ship"]
        row["ship"] = {"better": ship["better"], "by": ship["by"], "uniform_test": ship["uniform"]["test"],
                       "uniform_scale": ship["uniform"]["scale"],
                       "uniform_speedup": summary["latency_before_ms"] / ship["uniform"]["latency_ms"]}
    return row


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:+.{digits}f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config")
    parser.add_argument("--variant", action="append", default=[], metavar='NAME="KEY=VALUE ..."',
                        help="a variant: its name and the config keys it overrides (repeatable)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="an override every variant gets (repeatable)")
    parser.add_argument("--work", default="runs/quick-search", help="where the runs go")
    parser.add_argument("--out", help="write every run's figures as JSON here")
    args = parser.parse_args()
    variants = {}
    for item in args.variant or ["shipped="]:
        name, _, keys = item.partition("=")
        variants[name] = shlex.split(keys)
    results = {}
    for name, overrides in variants.items():
        for seed in args.seeds:
            out = Path(args.work) / f"{name}-s{seed}"
            seconds = run_variant(args.config, out, args.set + overrides, seed)
            results.setdefault(name, []).append(read_run(out, seconds))
            if args.out:
                write_json_atomic(args.out, {"config": args.config, "common": args.set, "variants": variants,
                                             "device": device_fingerprint("onnxruntime", "cpu", 2).describe(),
                                             "results": results})
    print(f"\n{'variant':<16} {'seed':>4} {'secs':>6} {'iters':>5} {'worst':>7} {'mean':>7} {'test':>7} "
          f"{'speedup':>7}  ship")
    for name, rows in results.items():
        for seed, r in zip(args.seeds, rows):
            ship = r.get("ship")
            said = f"{ship['better']} by {ship['by']:.3f} (uniform {ship['uniform_test']:.3f})" if ship else ""
            secs = f"{r['seconds']:.0f}" if r["seconds"] is not None else "-"
            print(f"{name:<16} {seed:>4} {secs:>6} {r['iterations']:>5} {_fmt(r['worst_margin']):>7} "
                  f"{_fmt(r['mean_margin']):>7} {r['test']:>7.4f} {r['speedup']:>6.2f}x  {said}")


if __name__ == "__main__":
    main()
