"""What one iteration's width search costs with a lookup table: every probe traced, against the widths pricer.

Searches every channel group of the configured network for the schedule's first target (2.5% below the
network's predicted latency) three ways, alternating for `--repeats` rounds: each probe a pruned copy priced by
tracing it (`LutOracle.resource`); each probe a pruned copy priced from its widths (`LutOracle.pricer_for`,
wrapped so that it cannot price widths alone); and the pricer itself, whose probes price the widths with no copy
(only the width found is cut, to check its price). Prints the medians, with this machine's device, and checks
that all three find the same widths.

    python benchmarks/bench_width_search.py experiments/fastdepth.yaml --repeats 3
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from netadapt import create_model, create_oracle
from netadapt.io import write_json_atomic
from netadapt.latency.fingerprint import device_fingerprint
from netadapt.pruning.groups import channel_groups
from netadapt.pruning.search import search_width
from netadapt.runs.config import load_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default="experiments/fastdepth.yaml")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="benchmarks/results/width_search.json")
    args = parser.parse_args()
    torch.set_num_threads(2)
    cfg = load_config(args.config, ["device=cpu", "model.checkpoint=null"])
    model = create_model(cfg)
    groups = channel_groups(model, torch.zeros(1, 3, *cfg.input_size))
    oracle = create_oracle(cfg, "lut")
    target = oracle.resource(model) * (1 - cfg.netadapt.initial_reduction)
    pricer = oracle.pricer_for(model)
    prices = {"traced": oracle.resource, "copies": lambda m: pricer(m), "pricer": pricer}
    seconds = {name: [] for name in prices}
    found = {}
    for _ in range(args.repeats):
        for name, price in prices.items():
            start = time.perf_counter()
            found[name] = [search_width(model, g, target, price, cfg.netadapt.granularity,
                                        cfg.netadapt.min_channels) for g in groups]
            seconds[name].append(time.perf_counter() - start)
    medians = {name: statistics.median(v) for name, v in seconds.items()}
    same = found["traced"] == found["copies"] == found["pricer"]
    probes = sum(c.evaluations for c in found["traced"] if c is not None)
    device = device_fingerprint(cfg.resource.backend, cfg.resource.device, cfg.resource.threads)
    print(f"device: {device.describe()} ({device.key})")
    print(f"{cfg.name}: width search over {len(groups)} groups, {probes} probes, input {list(cfg.input_size)}")
    print(f"{'pricing':<10}{'median s':>10}{'s/probe':>10}")
    for name, m in medians.items():
        print(f"{name:<10}{m:>10.2f}{m / probes * 1000:>9.1f}m")
    print(f"speedup {medians['traced'] / medians['pricer']:.2f}x over tracing, "
          f"{medians['copies'] / medians['pricer']:.2f}x over a copy per probe; same widths found: {same}")
    write_json_atomic(args.out, {"benchmark": "width_search", "config": cfg.name, "groups": len(groups),
                                 "probes": probes, "seconds": seconds, "medians": medians, "same_widths": same,
                                 "device": device.to_json(),
                                 "torch": torch.__version__, "date": time.strftime("%Y-%m-%d")})


if __name__ == "__main__":
    main()
