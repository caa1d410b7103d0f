"""What each of the search's levers saves and costs, against the plain search, on one config.

Runs `netadapt run CONFIG` once per variant below (each in WORK/NAME, resumed if a variant was stopped), then
times every variant's final network and the reference end to end in ONNX Runtime, interleaved in one sitting, and
writes one JSON row per variant: the search's time (the iterations' wall time from history.csv, which a resume does
not distort), how many proposals were fine-tuned and screened out, the test metric after the long-term fine-tune,
and the measured speedup; each against the plain search as a ratio and a difference.

- plain: every proposal fine-tuned on the ground truth alone (`top_k: null`, `short_term.distill: 0`);
- distillation: every proposal fine-tuned, distilling from its parent;
- screening: only the best `top_k` after BatchNorm re-estimation fine-tuned, ground truth alone;
- screening+distillation: the config as written (the mid config's levers);
- recovery-aware: screening+distillation with the recovery-aware ranking and one exploration slot (the flagship's).

With `--finetune-seeds N`, each variant's final network (before its long-term fine-tune) is also given the same
long-term fine-tune with N-1 further seeds, so that a difference between variants can be set against the spread
of the fine-tune alone (the search itself is one run per variant).

Every variant runs without the config's uniform baselines (`netadapt.uniform_baseline=[]`): they do not depend on
the levers, and would add the same minutes to each.

    python benchmarks/studies/bench_levers.py experiments/fastdepth-mid.yaml --work runs/levers --finetune-seeds 3 \
        --out benchmarks/results/levers.json
"""

from __future__ import annotations

import argparse
import copy
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from netadapt.app.plots import load_run_models
from netadapt.io import write_json_atomic
from netadapt.latency.quiet import wait_until_quiet
from netadapt.oracles.latency import LatencyOracle
from netadapt.plugins.tasks import create_task
from netadapt.pruning.comparison import Candidate, fine_tuned, netadapt_network
from netadapt.runs.rundir import read_rows

VARIANTS: dict[str, tuple[str, ...]] = {
    "plain": ("netadapt.top_k=null", "netadapt.short_term.distill=0"),
    "distillation": ("netadapt.top_k=null",),
    "screening": ("netadapt.short_term.distill=0",),
    "screening+distillation": (),
    "recovery-aware": ("netadapt.screen_recovery=true", "netadapt.explore=1"),
}


# Every variant: no uniform baselines inside the run (they do not depend on the search's levers).
COMMON = ("netadapt.uniform_baseline=[]",)


def run_variant(config: str, name: str, folder: Path) -> float | None:
    """Run (or resume) one variant; the subprocess's wall seconds, None if it was only resumed or already done."""
    if (folder / "summary.json").is_file():
        return None
    command = ["netadapt", "run", config, "--out", str(folder)]
    for override in (*COMMON, *VARIANTS[name]):
        command += ["--set", override]
    resumed = folder.is_dir()
    if resumed:
        command.append("--resume")
    print(f"{name}: {' '.join(command)}", flush=True)
    start = time.monotonic()
    done = subprocess.run(command, check=False)
    if done.returncode not in (0, 3):  # 3: finished with the budget not met, still a result
        sys.exit(f"{name}: netadapt run exited {done.returncode}; rerun this benchmark to resume it")
    return None if resumed else time.monotonic() - start


def variant_row(name: str, folder: Path, wall_s: float | None, metric: str) -> dict:
    summary = json.loads((folder / "summary.json").read_text())
    history = read_rows(folder / "history.csv")
    proposals = read_rows(folder / "proposals.csv")
    return {"variant": name, "overrides": [*COMMON, *VARIANTS[name]], "iterations": len(history),
            "search_s": sum(float(h["seconds"]) for h in history), "run_wall_s": wall_s,
            "fine_tuned": sum(p["status"] == "done" for p in proposals),
            "screened_out": sum(p["status"] == "screened_out" for p in proposals),
            "resource_after": summary["resource_after"], "budget_met": summary["budget_met"],
            f"test_{metric}_before": summary["test_before"][metric],
            f"test_{metric}": summary["test_after"][metric],
            "widths": [int(w) for w in history[-1]["widths"].split()] if history else None}


def seed_scores(name: str, folder: Path, cfg, reference, seeds: int) -> list[float]:
    """Test scores of the variant's final network after the long-term fine-tune: the run's own (seed 0), then
    `seeds - 1` more, each fine-tuned again from the last iteration's network (kept in FOLDER/seeds, resumed)."""
    metric = cfg.task.metric
    scores = [json.loads((folder / "summary.json").read_text())["test_after"][metric]]
    if seeds <= 1:
        return scores
    task = create_task(cfg)
    example = torch.zeros(1, 3, *cfg.input_size)
    last = len(read_rows(folder / "history.csv")) - 1
    candidate = Candidate(name, "netadapt", float(last), seeds, netadapt_network(folder, reference, last, example))
    (folder / "seeds").mkdir(exist_ok=True)
    for seed in range(1, seeds):
        model = fine_tuned(folder / "seeds", candidate, seed, cfg, task, reference, cfg.netadapt.long_term).eval()
        scores.append(task.evaluate(model, "test")[metric])
    return scores


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default="experiments/fastdepth-mid.yaml")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--work", default="runs/levers", help="one run directory per variant (resumed)")
    parser.add_argument("--rounds", type=int, default=10, help="timing rounds, all networks interleaved")
    parser.add_argument("--repeats", type=int, default=200, help="timed ONNX Runtime calls per network over all rounds")
    parser.add_argument("--finetune-seeds", type=int, default=1,
                        help="long-term fine-tunes per variant's final network, the run's own included")
    parser.add_argument("--max-wait", type=float, default=600.0, help="seconds to wait for a quiet machine")
    parser.add_argument("--out", default="benchmarks/results/levers.json")
    args = parser.parse_args()

    work = Path(args.work)
    walls = {name: run_variant(args.config, name, work / name) for name in args.variants}
    rows, models, reference, cfg = [], [], None, None
    for name in args.variants:
        cfg, _, reference, final = load_run_models(work / name)
        row = variant_row(name, work / name, walls[name], cfg.task.metric)
        scores = seed_scores(name, work / name, cfg, reference, args.finetune_seeds)
        row.update({f"test_{cfg.task.metric}_seeds": scores, f"test_{cfg.task.metric}_mean": float(np.mean(scores)),
                    f"test_{cfg.task.metric}_sd": float(np.std(scores, ddof=1)) if len(scores) > 1 else None})
        rows.append(row)
        models.append(final)
    metric = cfg.task.metric
    waited = wait_until_quiet(max_wait=args.max_wait)
    timer = LatencyOracle(tuple(cfg.input_size), threads=cfg.resource.threads, repeats=args.repeats,
                          rounds=args.rounds)
    timings = timer.measure_many([copy.deepcopy(m).cpu() for m in [reference, *models]])
    reference_ms = timings[0].median_ms
    for row, timing in zip(rows, timings[1:]):
        row.update(latency_ms=timing.median_ms, speedup=reference_ms / timing.median_ms)
    plain = next((r for r in rows if r["variant"] == "plain"), None)
    print(f"\n{'variant':<24}{'iters':>6}{'search min':>11}{'fine-tuned':>11}{'screened':>9}"
          f"{'speedup':>9}{metric:>9}{'time vs plain':>15}{'vs plain':>10}")
    for r in rows:
        if plain is not None:
            r["search_vs_plain"] = r["search_s"] / plain["search_s"]
            r[f"{metric}_vs_plain"] = r[f"test_{metric}_mean"] - plain[f"test_{metric}_mean"]
        versus = (f"{r['search_vs_plain']:>14.2f}x{r[f'{metric}_vs_plain']:>+10.4f}" if plain is not None else "")
        sd = r[f"test_{metric}_sd"]
        print(f"{r['variant']:<24}{r['iterations']:>6}{r['search_s'] / 60:>11.1f}{r['fine_tuned']:>11}"
              f"{r['screened_out']:>9}{r['speedup']:>8.2f}x{r[f'test_{metric}_mean']:>9.4f}"
              f"{'' if sd is None else f' ± {sd:.4f}'}{versus}")
    write_json_atomic(Path(args.out), {
        "benchmark": "levers", "config": args.config, "metric": metric, "reference_ms": reference_ms,
        "rounds": args.rounds, "repeats": args.repeats, "finetune_seeds": args.finetune_seeds,
        "waited_for_quiet_s": waited,
        "date": time.strftime("%Y-%m-%d"), "rows": rows})


if __name__ == "__main__":
    main()
