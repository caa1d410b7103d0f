"""Training throughput of FastDepth on this machine: images/s for a few cheap variants, side by side.

Each variant runs `--steps` SGD steps on one fixed batch (so data generation is not measured; see
bench_synthetic.py for that), after `--warmup` steps; variants are interleaved over `--repeats` rounds and the
median step time is reported, with each variant's ratio to the baseline.

    python benchmarks/bench_train_throughput.py --size 224 224 --batch 8 --steps 5 --repeats 3
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import torch

from netadapt import create_model
from netadapt.io import write_json_atomic
from netadapt.runs.config import config_from_dict
from netadapt.tasks.depth import masked_l1_loss


def make_step(variant: str, size, batch: int):
    torch.manual_seed(0)
    model = create_model(config_from_dict({"input_size": list(size)})).train()
    rgb = torch.rand(batch, 3, *size)
    depth = torch.rand(batch, 1, *size) * 5 + 0.5
    if "channels_last" in variant:
        model = model.to(memory_format=torch.channels_last)
        rgb = rgb.contiguous(memory_format=torch.channels_last)
    forward = torch.compile(model) if "compile" in variant else model
    opt = torch.optim.SGD(model.parameters(), lr=0.01, momentum=0.9, weight_decay=1e-4)
    threads = 1 if "1thread" in variant else torch.get_num_threads()

    def step() -> float:
        torch.set_num_threads(threads)
        start = time.perf_counter()
        loss = masked_l1_loss(forward(rgb), depth)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return time.perf_counter() - start

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, nargs=2, default=[224, 224])
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--variants", nargs="+", default=["baseline", "channels_last", "1thread", "compile"])
    parser.add_argument("--out", default="benchmarks/results/train_throughput.json")
    args = parser.parse_args()
    default_threads = torch.get_num_threads()
    steps = {}
    for v in args.variants:
        steps[v] = make_step(v, args.size, args.batch)
        for _ in range(args.warmup):  # includes torch.compile's first-call compilation
            steps[v]()
    times: dict[str, list[float]] = {v: [] for v in args.variants}
    for _ in range(args.repeats):
        for v in args.variants:
            times[v].extend(steps[v]() for _ in range(args.steps))
    torch.set_num_threads(default_threads)
    base = statistics.median(times[args.variants[0]])
    rows = []
    print(
        f"FastDepth training step, input {args.size[0]}x{args.size[1]}, batch {args.batch}, "
        f"{args.repeats}x{args.steps} steps per variant, torch {torch.__version__}, {default_threads} threads"
    )
    print(
        f"{'variant':<15}{'median s/step':>14}{'img/s':>9}{'min':>8}{'max':>8}{'vs ' + args.variants[0]:>14}"
    )
    for v in args.variants:
        med = statistics.median(times[v])
        row = {
            "variant": v,
            "median_s": med,
            "min_s": min(times[v]),
            "max_s": max(times[v]),
            "images_per_s": args.batch / med,
            "speedup": base / med,
        }
        rows.append(row)
        print(
            f"{v:<15}{med:>14.3f}{args.batch / med:>9.1f}{min(times[v]):>8.3f}{max(times[v]):>8.3f}"
            f"{base / med:>13.2f}x"
        )
    write_json_atomic(
        args.out,
        {
            "benchmark": "train_throughput",
            "size": args.size,
            "batch": args.batch,
            "torch": torch.__version__,
            "threads": default_threads,
            "machine": platform.processor() or platform.machine(),
            "date": time.strftime("%Y-%m-%d"),
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
