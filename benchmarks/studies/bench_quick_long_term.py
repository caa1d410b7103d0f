"""NetAdapt's lead over uniform scaling at other long-term fine-tune budgets, from bracketed runs.

    python benchmarks/studies/bench_quick_long_term.py BRACKET.json --runs RUN_DIR ... --steps 100 \
        --out lead-100.json

`bench_ship_bracket.py` placed two uniform networks on either side of a finished run's final network, by measured
latency (the ratios of their times to the final's, medians over its sittings), each fine-tuned for as many steps as
the final had in all. Latency does not depend on training, so those ratios hold for the same shapes at any budget.
For each long-term budget N in `--steps`, this gives the run's last iteration's network (checkpoints/) the run's
long-term recipe for N steps, gives both uniform networks (cut from the reference at the bracket's factors) that
recipe for the path's short-term steps plus N, with the run's seed and teacher, scores all three on the test split
and reads the uniform curve at the final's latency as the bracket does. No timing: the machine may be busy.

`--runs` names the run directories (matched to the bracket's rows by their last component, so a bracket recorded
elsewhere applies; where several brackets hold a run, the first that brackets it, else the first). Prints, per
run and budget, NetAdapt's and uniform's test metric at equal measured latency and the difference, then the mean
per budget.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: the bracket's reading

import torch  # noqa: E402
from bench_ship_bracket import at_latency  # noqa: E402

from netadapt.app.export import checkpoint_model  # noqa: E402
from netadapt.io import write_json_atomic  # noqa: E402
from netadapt.plugins.tasks import create_task  # noqa: E402
from netadapt.pruning.finetune import finetune, resolve_device  # noqa: E402
from netadapt.pruning.uniform import uniformly_pruned  # noqa: E402
from netadapt.runs.config import load_config  # noqa: E402


def last_iteration(run: Path) -> Path:
    """The network the run's long-term fine-tune started from: its last kept iteration's checkpoint."""
    found = sorted((run / "checkpoints").glob("iter-*.pt"))
    if not found:
        raise SystemExit(f"{run}: no checkpoints/iter-*.pt (the run's checkpoints are needed)")
    return found[-1]


def lead_at(run: Path, row: dict, long_term_steps: int) -> dict:
    """NetAdapt's and uniform's test metric at equal measured latency after `long_term_steps` long-term steps."""
    cfg = load_config(run / "config.yaml")
    na, metric = cfg.netadapt, row["metric"]
    reference, size = checkpoint_model(cfg.model.checkpoint)
    example = torch.zeros(1, 3, *size)
    device = resolve_device(cfg.device)
    task = create_task(cfg)
    path_steps = row["steps"]["netadapt_path"]

    def fine_tuned(model, steps: int, desc: str) -> float:
        recipe = dataclasses.replace(na.long_term, steps=steps)
        if steps > 0:
            finetune(model, task, recipe, device=device, seed=cfg.seed + 1, workers=cfg.data.workers,
                     progress=True, teacher=reference.to(device), desc=desc)
        return task.evaluate(model, "test", device=device)[metric]

    started = time.perf_counter()
    netadapt, _ = checkpoint_model(last_iteration(run))
    netadapt_test = fine_tuned(netadapt, long_term_steps, f"{run.name} NetAdapt")
    uniform = []
    for point, ratio in zip(row["uniform"], (row["uniform_over_final"], row["second_over_final"])):
        model = uniformly_pruned(reference, example, point["scale"], na.granularity, na.min_channels,
                                 exclude=na.exclude)
        uniform.append({"scale": point["scale"], "over_final": ratio,
                        "test": fine_tuned(model, path_steps + long_term_steps, f"uniform x{point['scale']:g}")})
    at_equal, bracketed = at_latency([(u["over_final"], u["test"]) for u in uniform], 1.0)
    return {"run": str(run), "metric": metric, "long_term_steps": long_term_steps,
            "steps": {"netadapt_path": path_steps, "netadapt_long_term": long_term_steps,
                      "uniform": path_steps + long_term_steps},
            "netadapt_test": netadapt_test, "uniform": uniform, "uniform_at_final_latency": at_equal,
            "bracketed": bracketed, "netadapt_minus_uniform": netadapt_test - at_equal,
            "seconds": round(time.perf_counter() - started, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("brackets", nargs="+", help="bench_ship_bracket.py JSONs")
    parser.add_argument("--runs", nargs="+", required=True, help="the bracketed run directories, with checkpoints")
    parser.add_argument("--steps", nargs="+", type=int, required=True, help="long-term fine-tune budgets")
    parser.add_argument("--out", required=True, help="write the figures as JSON here")
    args = parser.parse_args()
    rows: dict[str, dict] = {}
    for path in args.brackets:
        for row in json.loads(Path(path).read_text())["runs"]:
            name = Path(row["run"]).name
            if name not in rows or (row["bracketed"] and not rows[name]["bracketed"]):
                rows[name] = row
    runs = [Path(r) for r in args.runs]
    missing = [r.name for r in runs if r.name not in rows]
    if missing:
        raise SystemExit(f"no bracket row for {', '.join(missing)} in {', '.join(args.brackets)}")
    results = []
    for steps in args.steps:
        for run in runs:
            results.append(lead_at(run, rows[run.name], steps))
            write_json_atomic(args.out, {"brackets": args.brackets, "results": results})
    print(f"\n{'run':<24} {'long-term':>9} {'NetAdapt':>8} {'uniform':>8} {'diff':>7}")
    for r in results:
        note = "" if r["bracketed"] else "  (extrapolated)"
        print(f"{Path(r['run']).name:<24} {r['long_term_steps']:9d} {r['netadapt_test']:8.4f} "
              f"{r['uniform_at_final_latency']:8.4f} {r['netadapt_minus_uniform'] * 100:+6.2f}p{note}")
    for steps in args.steps:
        diffs = [r["netadapt_minus_uniform"] * 100 for r in results if r["long_term_steps"] == steps]
        spread = f" +- {statistics.stdev(diffs):.2f}" if len(diffs) > 1 else ""
        print(f"{steps} long-term steps: NetAdapt - uniform {statistics.fmean(diffs):+.2f}{spread} points "
              f"over {len(diffs)} runs")


if __name__ == "__main__":
    main()
