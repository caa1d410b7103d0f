"""Engine overhead of a NetAdapt run: the share of each iteration's wall time spent outside proposal evaluation.

An iteration's time (history.csv `seconds`) is its proposals' screening (`screen_seconds`) and fine-tuning and
scoring (`seconds`, proposals.csv) plus the engine's own work: tracing the channel groups, the width search,
pruning copies, checkpoints, the run directory's files. The overhead is what remains after the proposals' time.

    python benchmarks/bench_engine_overhead.py runs/fastdepth --out benchmarks/results/engine_overhead.json
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from netadapt.io import write_json_atomic
from netadapt.runs.rundir import read_rows


def overhead_rows(run_dir: Path) -> list[dict]:
    history = read_rows(run_dir / "history.csv")
    proposals = read_rows(run_dir / "proposals.csv")
    if not history:
        sys.exit(f"{run_dir}: no finished iteration in history.csv")
    rows = []
    for entry in history:
        mine = [p for p in proposals if p["iteration"] == entry["iteration"]]
        screening = sum(float(p.get("screen_seconds") or 0.0) for p in mine)
        evaluation = sum(float(p["seconds"]) for p in mine)
        total = float(entry["seconds"])
        rest = total - screening - evaluation
        rows.append({"iteration": entry["iteration"], "proposals": len(mine),
                     "fine_tuned": sum(p["status"] == "done" for p in mine), "seconds": total,
                     "screening_s": round(screening, 2), "evaluation_s": round(evaluation, 2),
                     "overhead_s": round(rest, 2), "overhead_share": rest / total if total > 0 else 0.0})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--out", type=Path, help="write the rows and the summary as JSON here")
    args = parser.parse_args()
    rows = overhead_rows(args.run_dir)
    print("| iteration | proposals | fine-tuned | iteration [s] | screening [s] | fine-tune+score [s] | "
          "overhead [s] | overhead |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['iteration']} | {r['proposals']} | {r['fine_tuned']} | {r['seconds']:.1f} | "
              f"{r['screening_s']:.1f} | {r['evaluation_s']:.1f} | {r['overhead_s']:.1f} | "
              f"{r['overhead_share']:.1%} |")
    shares = [r["overhead_share"] for r in rows]
    total = sum(r["seconds"] for r in rows)
    summary = {"iterations": len(rows), "median_share": statistics.median(shares), "max_share": max(shares),
               "overall_share": sum(r["overhead_s"] for r in rows) / total if total else 0.0,
               "search_seconds": total}
    print(f"\noverhead: median {summary['median_share']:.1%}, max {summary['max_share']:.1%}, "
          f"overall {summary['overall_share']:.1%} of {total / 60:.1f} min of iterations")
    if args.out:
        write_json_atomic(args.out, {"run_dir": str(args.run_dir), "summary": summary, "rows": rows})


if __name__ == "__main__":
    main()
