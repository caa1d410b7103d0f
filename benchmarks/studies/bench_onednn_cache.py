"""What the size of oneDNN's primitive cache costs a proposal's fine-tune: time and kernels rebuilt, side by side.

    python benchmarks/studies/bench_onednn_cache.py [--capacities 1024 512 256 0] [--rounds 5]

oneDNN (torch's CPU convolutions) caches one compiled kernel, a "primitive", per convolution shape and pass; it
reads the cache's capacity from ONEDNN_PRIMITIVE_CACHE_CAPACITY once, when it builds its first primitive, so each
capacity runs in its own process. A child does what a proposal does, on the quick FastDepth config (128x128,
2 threads): cycles of 10 training steps at batch 8 then 2 evaluation batches of 16, and reports the median cycle
time after a warm-up cycle. The capacities run one after the other, `--rounds` times, starting one later each
round, so drift on a shared machine and the order fall on all of them alike; the table gives each capacity's
median over rounds and its ratio to the first. Two more children per capacity, with
ONEDNN_VERBOSE=profile_create (warm-up alone, then warm-up and 3 cycles), count the primitives oneDNN had to build
after the warm-up cycle: 0 means the cache held the whole working set.
Writes benchmarks/results/onednn_cache.json.

    python benchmarks/studies/bench_onednn_cache.py --working-sets

counts instead the primitives one proposal of each shipped model builds (a 3-step short-term fine-tune with the
config's batch size, then its evaluation on val), which is what the cache must hold for no kernel to be rebuilt
within a proposal; writes benchmarks/results/onednn_working_sets.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

from netadapt.io import write_json_atomic

RESULTS = Path(__file__).resolve().parents[1] / "results"
CONFIG = Path(__file__).resolve().parents[2] / "experiments" / "fastdepth-quick.yaml"


def child(cycles: int) -> None:
    """One process, one capacity: time `cycles` proposal-like cycles after a warm-up cycle."""
    import torch

    from netadapt import create_model
    from netadapt.runs.config import load_config

    torch.set_num_threads(2)
    cfg = load_config(CONFIG)
    model = create_model(cfg).to(memory_format=torch.channels_last)
    opt = torch.optim.SGD(model.parameters(), lr=1e-3, momentum=0.9)
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(8, 3, *cfg.input_size, generator=gen).to(memory_format=torch.channels_last)
    y = torch.rand(8, 1, *cfg.input_size, generator=gen)
    val = torch.rand(16, 3, *cfg.input_size, generator=gen)

    def cycle() -> float:
        start = time.perf_counter()
        model.train()
        for _ in range(10):
            opt.zero_grad(set_to_none=True)
            (model(x) - y).abs().mean().backward()
            opt.step()
        model.eval()
        with torch.no_grad():
            for _ in range(2):
                model(val)
        return time.perf_counter() - start

    cycle()
    times = [cycle() for _ in range(cycles)]
    print(json.dumps({"median_s": statistics.median(times) if times else None}))


def onednn_env(**variables: str) -> dict[str, str]:
    """This process's environment with none of oneDNN's variables but the given ones (ONEDNN_<NAME>=value)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ONEDNN_")}
    env.update({f"ONEDNN_{name}": value for name, value in variables.items()})
    return env


def run_child(capacity: str, cycles: int, verbose: bool = False) -> subprocess.CompletedProcess:
    env = onednn_env(PRIMITIVE_CACHE_CAPACITY=capacity, **({"VERBOSE": "profile_create"} if verbose else {}))
    return subprocess.run([sys.executable, __file__, "--child", "--cycles", str(cycles)], env=env,
                          capture_output=True, text=True, check=True)


def rebuilt_after_warmup(capacity: str) -> tuple[int, int]:
    """(primitives built in the warm-up cycle, primitives built in the 3 cycles after it), from two runs: warm-up
    alone, and warm-up plus 3 cycles (so the count does not depend on how oneDNN's output interleaves with ours)."""

    def built(cycles: int) -> int:
        proc = run_child(capacity, cycles, verbose=True)
        return (proc.stdout + proc.stderr).count("create:cache_miss")

    warmup = built(0)
    return warmup, built(3) - warmup


WORKING_SETS = [  # (config, --set overrides)
    ("experiments/fastdepth-quick.yaml", []),
    ("experiments/fastdepth.yaml", []),
    ("experiments/fastdepth.yaml", ["model.encoder=resnet18", "model.skip=none", "model.depthwise=false"]),
    ("experiments/fastdepth.yaml", ["model.encoder=resnet50", "model.decoder=upproj", "model.skip=none",
                                    "model.depthwise=false"]),
    ("experiments/unet-seg-quick.yaml", []),
    ("experiments/unet-seg.yaml", []),
]
PROPOSAL = """
import dataclasses, sys, torch
from netadapt.runs.config import load_config
from netadapt import create_model
from netadapt.tasks import create_task
from netadapt.pruning.finetune import finetune
cfg = load_config(sys.argv[1], sys.argv[2:])
torch.set_num_threads(2)
task, model = create_task(cfg), create_model(cfg)
task.dataset("train"), task.dataset("val")
print("PROPOSAL START", flush=True)
finetune(model, task, dataclasses.replace(cfg.netadapt.short_term, steps=3), progress=False)
task.evaluate(model, "val")
"""


def working_sets(out: Path) -> None:
    rows = []
    for config, overrides in WORKING_SETS:
        env = onednn_env(VERBOSE="profile_create")  # the capacity is the one importing netadapt sets
        proc = subprocess.run([sys.executable, "-c", PROPOSAL, config, *overrides], env=env, capture_output=True,
                              text=True, check=True, cwd=CONFIG.parents[1])
        built = proc.stdout.split("PROPOSAL START", 1)[1].count("create:cache_miss")
        rows.append({"config": config, "set": overrides, "primitives_per_proposal": built})
        print(f"{built:>5} primitives  {config} {' '.join(overrides)}", flush=True)
    write_json_atomic(out, {"command": "python benchmarks/studies/bench_onednn_cache.py --working-sets",
                            "date": time.strftime("%Y-%m-%d"), "rows": rows})
    print(f"wrote {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capacities", nargs="+", default=["1024", "512", "256", "0"],
                        help="ONEDNN_PRIMITIVE_CACHE_CAPACITY values; 1024 is oneDNN's default")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--cycles", type=int, default=4, help="timed cycles per child")
    parser.add_argument("--working-sets", action="store_true", help="count the primitives one proposal builds")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=RESULTS / "onednn_cache.json")
    args = parser.parse_args()
    if args.child:
        child(args.cycles)
        return
    if args.working_sets:
        working_sets(RESULTS / "onednn_working_sets.json")
        return
    times: dict[str, list[float]] = {c: [] for c in args.capacities}
    n = len(args.capacities)
    for r in range(args.rounds):
        for capacity in args.capacities[r % n:] + args.capacities[:r % n]:  # each capacity takes each slot
            times[capacity].append(json.loads(run_child(capacity, args.cycles).stdout.splitlines()[-1])["median_s"])
        print(f"round {r + 1}/{args.rounds}: " + ", ".join(f"{c}: {times[c][-1]:.2f} s" for c in args.capacities),
              flush=True)
    base = statistics.median(times[args.capacities[0]])
    rows = []
    for capacity in args.capacities:
        warmup, after = rebuilt_after_warmup(capacity)
        median = statistics.median(times[capacity])
        rows.append({"capacity": capacity, "median_cycle_s": round(median, 4), "ratio": round(median / base, 3),
                     "cycle_s_per_round": [round(t, 4) for t in times[capacity]],
                     "primitives_built_warmup_cycle": warmup, "primitives_built_after_warmup": after})
    print(f"\nproposal-like cycle (10 train steps + 2 eval batches), FastDepth 128x128, median of {args.rounds} rounds")
    print(f"{'capacity':>9} {'cycle':>8} {'ratio':>6} {'built in warm-up':>17} {'built after':>12}")
    for row in rows:
        print(f"{row['capacity']:>9} {row['median_cycle_s']:>7.2f}s {row['ratio']:>6.2f} "
              f"{row['primitives_built_warmup_cycle']:>17} {row['primitives_built_after_warmup']:>12}")
    result = {"command": "python benchmarks/studies/bench_onednn_cache.py " + " ".join(sys.argv[1:]),
              "date": time.strftime("%Y-%m-%d"), "python": platform.python_version(),
              "machine": platform.processor() or platform.machine(), "rows": rows}
    write_json_atomic(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
