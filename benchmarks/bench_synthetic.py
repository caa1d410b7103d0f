"""Images per second per core of the synthetic scene renderer, single process, one thread.

Usage: python benchmarks/bench_synthetic.py [--size 224 224] [--n 200] [--repeats 3]
Writes benchmarks/results/synthetic.json.
"""

import os

# Pins every math library to one thread before numpy or torch load, so the figure is per core.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from netadapt.data.synthetic import RENDERER_VERSION, render_split_sample

RESULTS = Path(__file__).resolve().parent / "results" / "synthetic.json"


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, nargs=2, default=(224, 224), metavar=("HEIGHT", "WIDTH"))
    parser.add_argument("--n", type=int, default=200, help="samples rendered per repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=RESULTS)
    return parser.parse_args(argv)


def render_rates(n: int, height: int, width: int) -> tuple[float, float]:
    """Renders train samples 0..n-1 (scene sampling included): images per CPU-second and per wall second.

    CPU time counts only the time this process ran, so it is the per-core figure even when other jobs share
    the machine; wall time is what a user waits, and drops under such load.
    """
    cpu_start, wall_start = time.process_time(), time.perf_counter()
    for index in range(n):
        render_split_sample(0, "train", index, height, width)
    return n / (time.process_time() - cpu_start), n / (time.perf_counter() - wall_start)


def summary(rates: list[float]) -> dict:
    return {"median": statistics.median(rates), "min": min(rates), "max": max(rates)}


def write_json(path: Path, payload: dict) -> None:
    """Atomic write: a reader sees the old file or the new one, never half of one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
    os.chmod(tmp, 0o644)  # mkstemp makes it private; the result is an ordinary shared file
    with os.fdopen(fd, "w") as f:
        json.dump(payload, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)


def main(argv=None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(1)
    load_before = os.getloadavg()[0]
    height, width = args.size
    render_rates(min(20, args.n), height, width)  # warm-up: caches, allocator, lazy imports
    cpu_rates, wall_rates = zip(*(render_rates(args.n, height, width) for _ in range(args.repeats)))
    result = {
        "benchmark": "synthetic scene rendering, single process, one thread",
        "command": " ".join(["python", "benchmarks/bench_synthetic.py", *sys.argv[1:]]),
        "size": [height, width],
        "samples_per_repeat": args.n,
        "repeats": args.repeats,
        "images_per_cpu_second": summary(cpu_rates),
        "images_per_wall_second": summary(wall_rates),
        "ms_per_image_cpu_median": 1000.0 / statistics.median(cpu_rates),
        "renderer_version": RENDERER_VERSION,
        "machine": {
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "load_average_1min_before": round(load_before, 2),  # other jobs lower the wall-clock figure
            "python": platform.python_version(),
            "numpy": np.__version__,
            "torch": torch.__version__,
        },
    }
    write_json(args.out, result)
    print(f"synthetic rendering {height}x{width}, {args.n} images x {args.repeats} repeats, 1 thread")
    print(f"(1-minute load average before: {load_before:.2f} on {os.cpu_count()} cores)")
    print(f"{'images/s per core':<26}{'median':>9}{'min':>9}{'max':>9}")
    for label, rates in (("per CPU-second", cpu_rates), ("per wall second", wall_rates)):
        print(f"{label:<26}{statistics.median(rates):>9.1f}{min(rates):>9.1f}{max(rates):>9.1f}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
