"""glibc's allocator as netadapt sets it, against its defaults: the quick config's long-term fine-tune, timed.

    python benchmarks/bench_allocator.py experiments/fastdepth-quick.yaml --steps 40 --rounds 3

`import netadapt` has glibc serve blocks up to 1 GiB from its heap and keep freed ones for reuse
(netadapt.runs.memory.reuse_freed_blocks); NETADAPT_REUSE_HEAP=0 leaves glibc's defaults. Each round runs the
config's long-term recipe (distilled from the reference) for `--steps` steps on the reference scaled uniformly
by `--scale`, after 3 untimed steps, once in a fresh process of each kind, alternating; it prints each run's wall
time, minor page faults, system time, peak resident memory and final loss (the same in both: only the time may
differ), and the ratio of the medians. Writes --out.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

from netadapt.io import write_json_atomic
from netadapt.latency.fingerprint import device_fingerprint
from netadapt.runs.config import load_config

CHILD = r"""
import copy, dataclasses, json, resource, sys, time
import torch
from netadapt.plugins.tasks import create_task
from netadapt.pruning.finetune import finetune
from netadapt.pruning.uniform import uniformly_pruned
from netadapt.runs.checkpoint import create_model
from netadapt.runs.config import load_config
from netadapt.runs.memory import reuse_freed_blocks

config, steps, scale = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
cfg = load_config(config)
torch.set_num_threads(cfg.resource.threads)
task = create_task(cfg)
reference = create_model(cfg).eval()
student = uniformly_pruned(reference, torch.zeros(1, 3, *cfg.input_size), scale, cfg.netadapt.granularity,
                           cfg.netadapt.min_channels)
recipe = dataclasses.replace(cfg.netadapt.long_term, steps=steps)
finetune(copy.deepcopy(student), task, dataclasses.replace(recipe, steps=3), seed=0, progress=False,
         teacher=reference)
before = resource.getrusage(resource.RUSAGE_SELF)
start = time.perf_counter()
result = finetune(copy.deepcopy(student), task, recipe, seed=0, progress=False, teacher=reference)
seconds = time.perf_counter() - start
after = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"seconds": seconds, "minor_faults": after.ru_minflt - before.ru_minflt,
                  "system_s": after.ru_stime - before.ru_stime, "max_rss_mb": after.ru_maxrss / 1024,
                  "final_loss": result.final_loss, "reused": reuse_freed_blocks()}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config")
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--scale", type=float, default=0.7)
    parser.add_argument("--out", default="benchmarks/results/allocator.json")
    args = parser.parse_args()
    cfg = load_config(args.config)
    device = device_fingerprint(cfg.resource.backend, cfg.resource.device, cfg.resource.threads)
    print(f"device: {device.describe()} ({device.key})")
    kinds = {"reuse (netadapt)": "1", "glibc defaults": "0"}
    runs: dict[str, list[dict]] = {k: [] for k in kinds}
    for round_ in range(args.rounds):
        for kind, flag in kinds.items():
            env = {**os.environ, "NETADAPT_REUSE_HEAP": flag}
            out = subprocess.run([sys.executable, "-c", CHILD, args.config, str(args.steps), str(args.scale)],
                                 env=env, check=True, capture_output=True, text=True).stdout
            run = json.loads(out.strip().splitlines()[-1])
            runs[kind].append(run)
            print(f"round {round_ + 1}, {kind:<16}: {args.steps} steps in {run['seconds']:.1f} s, "
                  f"{run['minor_faults']:,} minor faults, {run['system_s']:.1f} s system, "
                  f"peak {run['max_rss_mb']:.0f} MB, final loss {run['final_loss']:.5f}")
    medians = {k: statistics.median(r["seconds"] for r in v) for k, v in runs.items()}
    ratio = medians["glibc defaults"] / medians["reuse (netadapt)"]
    print(f"median: reuse {medians['reuse (netadapt)']:.1f} s, glibc defaults {medians['glibc defaults']:.1f} s: "
          f"{ratio:.2f}x faster with reuse")
    write_json_atomic(args.out, {"benchmark": "allocator", "config": args.config, "steps": args.steps,
                                 "scale": args.scale, "device": device.to_json(), "runs": runs,
                                 "median_seconds": medians, "speedup": ratio,
                                 "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")})


if __name__ == "__main__":
    main()
