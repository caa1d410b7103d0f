"""NetAdapt against uniform scaling at equal measured latency: a finished run's uniform counterpart bracketed.

    python benchmarks/bench_ship_bracket.py runs/quick-search/cap33it15-s0 runs/quick-search/cap33it15-s1 \
        --sittings 5 --out benchmarks/results/ship_bracket.json

A run with `netadapt.compare_uniform` gives one uniform network as many fine-tune steps as its final network had (its
path's short-term steps and its long-term ones, as one long-term fine-tune), matched to the final's latency in one
sitting; on a shared machine the end-of-run sitting can put the pair several percent apart. Per run this bench times
the reference, the final network and the uniform counterpart (rebuilt from the reference at the run's factor) in one
sitting; gives a second uniform network, on the other side of the final's latency (`--step` off the factor), the
same fine-tune (the run's long-term recipe, seed and teacher, for the final's steps in all) and scores it on the test
split (the counterpart too, where the run gave it fewer steps: a run from before the steps were made equal); times
all four in `--sittings` more sittings (interleaved, each after waiting for a quiet machine); and reads the uniform
curve's test metric at the final network's latency by linear interpolation between the two uniform networks, each
placed at its median latency ratio to the final network over the sittings (a ratio within one sitting; medians of
each network's times taken separately mix sittings of different speeds), extrapolation, and said so, where the two
do not bracket it.
Prints per run NetAdapt's test metric, the uniform one at equal measured latency, the difference, and the
final's measured speedup; then the mean difference over the runs.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from torch import nn

from netadapt.app.export import checkpoint_model
from netadapt.io import write_json_atomic
from netadapt.latency.fingerprint import device_fingerprint
from netadapt.latency.quiet import wait_until_quiet
from netadapt.oracles.latency import LatencyOracle
from netadapt.plugins.tasks import create_task
from netadapt.pruning.finetune import finetune, resolve_device
from netadapt.pruning.groups import group_widths
from netadapt.pruning.ship import FineTuneSteps
from netadapt.pruning.uniform import uniformly_pruned
from netadapt.runs.config import load_config


def timed(timer: LatencyOracle, models: list, sittings: int) -> list[list[float]]:
    """Per sitting, each model's median ms, all interleaved; each sitting waits for a quiet machine first."""
    out = []
    for _ in range(sittings):
        wait_until_quiet(max_wait=300)
        out.append([t.median_ms for t in timer.measure_many(models)])
    return out


def at_latency(points: list[tuple[float, float]], latency: float) -> tuple[float, bool]:
    """The metric of the line through two (latency, metric) points at `latency`, and whether they bracket it."""
    (l0, m0), (l1, m1) = sorted(points)
    return m0 + (m1 - m0) * (latency - l0) / (l1 - l0), l0 <= latency <= l1


# A uniform factor a grid step lower narrows every group by a few percent, except where a narrow group rounds down
# a whole grid step (24 -> 16 channels at full resolution, near x0.63 of FastDepth): there the curve jumps.
CLIFF_CUT = 0.2


def cliff(first: nn.Module, second: nn.Module, example: torch.Tensor) -> str:
    """The groups `second` narrows by more than CLIFF_CUT of `first`'s width ("encoder.0 24 -> 16, ..."), or ""."""
    before, after = group_widths(first, example), group_widths(second, example)
    return ", ".join(f"{name} {before[name]} -> {after[name]}" for name in before
                     if after[name] < (1 - CLIFF_CUT) * before[name])


def bracket(run: Path, sittings: int, step: float, toward: str = "auto") -> dict:
    cfg = load_config(run / "config.yaml")
    summary = json.loads((run / "summary.json").read_text())
    if "ship" not in summary:
        raise SystemExit(f"{run}: no uniform counterpart in summary.json (run it with netadapt.compare_uniform)")
    na, metric = cfg.netadapt, summary["metric"]
    reference, size = checkpoint_model(cfg.model.checkpoint)
    final, _ = checkpoint_model(run / "final.pt")
    example = torch.zeros(1, 3, *size)
    scale = summary["ship"]["uniform"]["scale"]
    uniform = uniformly_pruned(reference, example, scale, na.granularity, na.min_channels, exclude=na.exclude)
    timer = LatencyOracle(size, backend=cfg.resource.backend, device="cpu", threads=cfg.resource.threads,
                          warmup=20, repeats=200, rounds=10)
    first = timed(timer, [reference.eval(), final.eval(), uniform.eval()], 1)[0]
    slower = first[2] < first[1] if toward == "auto" else toward == "slower"  # auto: the other side of the final
    other = round(scale + step if slower else scale - step, 4)
    second = uniformly_pruned(reference, example, other, na.granularity, na.min_channels, exclude=na.exclude)
    if toward == "auto" and not slower and (jump := cliff(uniform, second, example)):
        other = round(scale + step, 4)
        print(f"{run}: uniform x{scale - step:g} would cut {jump}: the uniform curve jumps there, so its "
              f"line to x{scale:g} says nothing of the final's latency; taking the slower side, x{other:g}",
              flush=True)
        second = uniformly_pruned(reference, example, other, na.granularity, na.min_channels, exclude=na.exclude)
    steps = FineTuneSteps.of(na, summary["iterations"])
    recipe = steps.uniform_recipe(na.long_term)
    print(f"{run}: uniform x{scale:g} measured {first[2] / first[1]:.3f} of the final network; fine-tuning "
          f"uniform x{other:g} ({steps.total} steps: the final's {steps.path} short-term and {steps.long_term} "
          f"long-term)", flush=True)
    device = resolve_device(cfg.device)
    task = create_task(cfg)
    started = time.perf_counter()

    def fine_tuned(model, desc):
        finetune(model, task, recipe, device=device, seed=cfg.seed + 1, workers=cfg.data.workers,
                 progress=True, teacher=reference.to(device), desc=desc)
        return task.evaluate(model, "test", device=device)[metric]

    second_test = fine_tuned(second, f"uniform x{other:g}")
    uniform_test = summary["ship"]["uniform"]["test"]
    given = summary["ship"].get("steps", {}).get("uniform", na.long_term.steps)  # a run before equal steps: long-term
    if given != steps.total:
        print(f"{run}: the run's uniform x{scale:g} had {given} steps; fine-tuning it again for "
              f"{steps.total}", flush=True)
        uniform_test = fine_tuned(uniform, f"uniform x{scale:g}")
        uniform = uniform.cpu().eval()
    trained = time.perf_counter() - started
    ms = timed(timer, [reference.cpu().eval(), final, uniform, second.cpu().eval()], sittings)
    row = {"run": str(run), "metric": metric, "netadapt_test": summary["test_after"][metric], "steps": steps.to_json(),
           "uniform": [{"scale": scale, "test": uniform_test}, {"scale": other, "test": second_test}], "ms": ms,
           "fine_tune_seconds": round(trained, 1)}
    return reading(row)


def reading(row: dict) -> dict:
    """`row` (a run's tests and its sittings' times: reference, final, uniform, second) with what they say: the
    uniform curve's metric at the final network's latency, each uniform network placed at its median latency ratio
    to the final one within a sitting."""
    ms = row["ms"]
    med = [statistics.median(m[i] for m in ms) for i in range(4)]
    over_final = [statistics.median(m[i] / m[1] for m in ms) for i in (2, 3)]
    (first, second) = row["uniform"]
    at_equal, bracketed = at_latency([(over_final[0], first["test"]), (over_final[1], second["test"])], 1.0)
    return {**row, "median_ms": {"reference": med[0], "final": med[1], "uniform": med[2], "second": med[3]},
            "speedup": statistics.median(m[0] / m[1] for m in ms),
            "uniform_over_final": over_final[0], "second_over_final": over_final[1],
            "uniform_at_final_latency": at_equal, "bracketed": bracketed,
            "netadapt_minus_uniform": row["netadapt_test"] - at_equal}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="*", help="finished run directories with a uniform counterpart")
    parser.add_argument("--reread", help="read an earlier output's tests and sittings again (no fine-tune, no timing)")
    parser.add_argument("--sittings", type=int, default=5)
    parser.add_argument("--step", type=float, default=0.04, help="the second uniform factor's distance")
    parser.add_argument("--toward", choices=("auto", "slower", "faster"), default="auto",
                        help="the second uniform network's side: auto, the side of the final network that one "
                             "sitting finds; slower or faster, where the sittings of an earlier bracket found it")
    parser.add_argument("--out", help="write the figures as JSON here")
    args = parser.parse_args()
    fingerprint = device_fingerprint("onnxruntime", "cpu", 2)
    print(f"device: {fingerprint.describe()}")
    if args.reread:
        earlier = json.loads(Path(args.reread).read_text())
        rows = [reading(r) for r in earlier["runs"]]
        if args.out:
            write_json_atomic(args.out, {**earlier, "runs": rows, "reread": args.reread})
    else:
        if not args.runs:
            parser.error("name finished run directories, or --reread an earlier output")
        rows = []
        for run in args.runs:
            rows.append(bracket(Path(run), args.sittings, args.step, args.toward))
            if args.out:
                write_json_atomic(args.out, {"device": fingerprint.to_json(), "sittings": args.sittings,
                                             "step": args.step, "runs": rows})
    print(f"\n{'run':<40} {'NetAdapt':>8} {'uniform':>8} {'diff':>7} {'speedup':>7} {'uniform/final':>13}")
    for r in rows:
        note = "" if r["bracketed"] else "  (extrapolated)"
        print(f"{r['run'][-40:]:<40} {r['netadapt_test']:8.4f} {r['uniform_at_final_latency']:8.4f} "
              f"{r['netadapt_minus_uniform'] * 100:+6.2f}p {r['speedup']:6.2f}x {r['uniform_over_final']:13.3f}{note}")
    diffs = [r["netadapt_minus_uniform"] * 100 for r in rows]
    spread = f" (+- {statistics.stdev(diffs):.2f})" if len(diffs) > 1 else ""
    print(f"mean NetAdapt - uniform at equal measured latency: {statistics.fmean(diffs):+.2f} points{spread} "
          f"over {len(diffs)} runs")


if __name__ == "__main__":
    main()
