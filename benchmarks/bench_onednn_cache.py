"""Training-step time with and without oneDNN's primitive cache (which is what grows a long run's memory).

    python benchmarks/bench_onednn_cache.py default
    ONEDNN_PRIMITIVE_CACHE_CAPACITY=0 python benchmarks/bench_onednn_cache.py cache0

One FastDepth training step (quick config, 128x128, batch 8, 2 threads); prints the median of 30 steps after 10
warm-up steps. Run the two variants alternately, twice each, and compare.
"""

import sys
import time

import torch

from netadapt.config import load_config
from netadapt.models import create_model


def main() -> None:
    torch.set_num_threads(2)
    cfg = load_config("experiments/fastdepth-quick.yaml")
    model = create_model(cfg).train().to(memory_format=torch.channels_last)
    opt = torch.optim.SGD(model.parameters(), lr=1e-3, momentum=0.9)
    x = torch.rand(8, 3, 128, 128).to(memory_format=torch.channels_last)
    y = torch.rand(8, 1, 128, 128)
    times = []
    for _ in range(40):
        start = time.perf_counter()
        opt.zero_grad()
        loss = (model(x) - y).abs().mean()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - start)
    times = sorted(times[10:])
    label = sys.argv[1] if len(sys.argv) > 1 else "run"
    print(f"{label} {times[len(times) // 2] * 1000:.1f} ms/step")


if __name__ == "__main__":
    main()
