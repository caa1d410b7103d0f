"""Resident memory of a long NetAdapt run, sampled after every iteration, and the temp files it leaves.

Usage: python benchmarks/bench_memory.py [--iterations 250] [--width 64] [--step 0.004] [--oracle macs|latency]
A small encoder-decoder (three channel groups, defined here) is pruned one channel at a time (granularity 1,
steps of `--step` of the initial MACs), so a run has many iterations; resident memory (VmRSS, from
/proc/self/statm) and the number of live Python objects are read after each iteration's history row is written.
Each variant runs in its own process, one after the other, on one thread:
  netadapt           as installed: importing netadapt bounds oneDNN's primitive cache at 512 entries and has
                     glibc reuse freed heap blocks, and the engine hands freed heap pages back to the system after
                     every iteration
  glibc-defaults     as installed, but glibc's own malloc thresholds (NETADAPT_REUSE_HEAP=0)
  onednn-cache-1024  oneDNN's own default capacity (ONEDNN_PRIMITIVE_CACHE_CAPACITY=1024), heap trimmed
  no-trim            capacity 512, heap not trimmed (netadapt.pruning.engine.release_freed_memory only collects garbage)
  onednn-cache-0     ONEDNN_PRIMITIVE_CACHE_CAPACITY=0: no cache, every convolution builds its kernel
  no-onednn          torch.backends.mkldnn.enabled = False
It also counts the temp files each run left in its run directory and in its own TMPDIR. Prints a table and
writes benchmarks/results/memory.json (memory-latency.json with --oracle latency).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch import nn

from netadapt.io import write_json_atomic

RESULTS = Path(__file__).resolve().parent / "results"
VARIANTS = {"netadapt": {}, "glibc-defaults": {"NETADAPT_REUSE_HEAP": "0"},
            "onednn-cache-1024": {"ONEDNN_PRIMITIVE_CACHE_CAPACITY": "1024"}, "no-trim": {},
            "onednn-cache-0": {"ONEDNN_PRIMITIVE_CACHE_CAPACITY": "0"}, "no-onednn": {}}


def rss_mb() -> float:
    with open("/proc/self/statm", encoding="ascii") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class TinyEncoderDecoder(nn.Module):
    """Two encoder convs, an additive skip, a decoder conv and a 1-channel head: three channel groups."""

    def __init__(self, width: int):
        super().__init__()
        self.enc1 = nn.Sequential(nn.Conv2d(3, width, 3, padding=1, bias=False), nn.BatchNorm2d(width), nn.ReLU())
        self.enc2 = nn.Sequential(nn.Conv2d(width, 2 * width, 3, stride=2, padding=1, bias=False),
                                  nn.BatchNorm2d(2 * width), nn.ReLU())
        self.dec1 = nn.Sequential(nn.Conv2d(2 * width, width, 3, padding=1, bias=False), nn.BatchNorm2d(width),
                                  nn.ReLU(), nn.Upsample(scale_factor=2, mode="nearest"))
        self.head = nn.Conv2d(width, 1, 1)

    def forward(self, x):
        skip = self.enc1(x)
        return self.head(self.dec1(self.enc2(skip)) + skip)


class ToyTask:
    """Regression of the inputs' smoothed channel mean; `score` is 1 - MAE."""

    metric = "score"
    higher_is_better = {"score": True, "mae": False}

    def __init__(self):
        self.data = {}
        for split, (n, seed) in {"train": (64, 0), "val": (16, 1), "test": (16, 2)}.items():
            x = torch.rand(n, 3, 16, 16, generator=torch.Generator().manual_seed(seed))
            self.data[split] = torch.utils.data.TensorDataset(x, x.mean(1, keepdim=True) * 2 + 0.5)

    def dataset(self, split):
        return self.data[split]

    def loss(self, output, target):
        return (output - target).abs().mean()

    @torch.no_grad()
    def evaluate(self, model, split, device="cpu", batch_size=8):
        was = model.training
        model.eval()
        x, y = self.data[split].tensors
        mae = float((model(x.to(device)) - y.to(device)).abs().mean())
        model.train(was)
        return {"score": 1 - mae, "mae": mae}


def run_variant(args: argparse.Namespace) -> dict:
    """One NetAdapt run in this process; the samples and what it left behind."""
    import netadapt.pruning.engine
    from netadapt.oracles import create_oracle
    from netadapt.pruning.engine import NetAdapt
    from netadapt.runs.config import config_from_dict
    from netadapt.runs.rundir import RunDir

    torch.set_num_threads(1)  # one core: the figure is the process's own, not thread-pool noise
    if args.variant == "no-onednn":
        torch.backends.mkldnn.enabled = False
    if args.variant == "no-trim":
        netadapt.pruning.engine.release_freed_memory = gc.collect
    runs = Path(tempfile.mkdtemp(prefix="bench-memory-run-"))
    tmp = Path(tempfile.mkdtemp(prefix="bench-memory-tmp-"))  # this process's temp files go here from now on
    os.environ["TMPDIR"] = tempfile.tempdir = str(tmp)
    cfg = config_from_dict({
        "input_size": [32, 32], "device": "cpu", "pretrain": {"steps": 0},
        "resource": {"oracle": args.oracle, "budget": 0.05, "threads": 1, "warmup": 2, "repeats": 10},
        "netadapt": {"granularity": 1, "min_channels": 1, "initial_reduction": args.step, "decay": 1.0,
                     "max_iterations": args.iterations,
                     "short_term": {"steps": 4, "batch_size": 8, "lr": 0.01},
                     "long_term": {"steps": 4, "batch_size": 8}}})
    torch.manual_seed(0)
    engine = NetAdapt(TinyEncoderDecoder(args.width), ToyTask(), create_oracle(cfg), cfg, progress=False,
                      example_inputs=torch.randn(1, 3, 16, 16))
    samples: list[dict] = []
    start = time.perf_counter()
    original = RunDir.write_history

    def sampled_write_history(self, rows):  # called once per finished iteration
        original(self, rows)
        gc.collect()
        samples.append({"iteration": len(rows) - 1, "rss_mb": round(rss_mb(), 2), "objects": len(gc.get_objects()),
                        "seconds": round(time.perf_counter() - start, 1)})

    RunDir.write_history = sampled_write_history
    rss_start = rss_mb()
    result = engine.run(runs / "run")
    RunDir.write_history = original
    left_in_run = sorted(str(p.relative_to(runs)) for p in runs.rglob("*.tmp"))
    left_in_tmp = sorted(p.name for p in tmp.iterdir())
    shutil.rmtree(runs, ignore_errors=True)
    shutil.rmtree(tmp, ignore_errors=True)
    if len(samples) <= args.warmup:
        raise SystemExit(f"only {len(samples)} iterations ran; raise --iterations or --width")
    base = samples[args.warmup]
    after = [s["rss_mb"] for s in samples[args.warmup:]]
    return {"variant": args.variant, "torch": torch.__version__,
            "onednn_cache_capacity": os.environ.get("ONEDNN_PRIMITIVE_CACHE_CAPACITY"), "iterations": len(samples),
            "seconds": samples[-1]["seconds"], "final_widths": result.widths, "rss_before_run_mb": round(rss_start, 2),
            "rss_after_warmup_mb": base["rss_mb"], "rss_max_after_warmup_mb": max(after), "rss_last_mb": after[-1],
            "growth_after_warmup": round((max(after) - base["rss_mb"]) / base["rss_mb"], 4),
            "objects_after_warmup": base["objects"], "objects_last": samples[-1]["objects"],
            "temp_files_left_in_run_dir": left_in_run, "temp_entries_left_in_tmpdir": left_in_tmp,
            "samples": samples}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=250, help="at most; the run stops at its budget")
    parser.add_argument("--width", type=int, default=64, help="channels of the toy encoder's first conv")
    parser.add_argument("--step", type=float, default=0.004, help="reduction per iteration, share of initial MACs")
    parser.add_argument("--oracle", choices=["macs", "latency"], default="macs")
    parser.add_argument("--warmup", type=int, default=5, help="iterations before the baseline sample")
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    parser.add_argument("--variant", choices=list(VARIANTS), help=argparse.SUPPRESS)  # one run, in a child
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.variant:
        print(json.dumps(run_variant(args)))
        return
    argv = list(sys.argv[1:] if argv is None else argv)
    rows = []
    for name in args.variants:
        env = {k: v for k, v in os.environ.items() if k != "ONEDNN_PRIMITIVE_CACHE_CAPACITY"}
        env.update({"OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore", **VARIANTS[name]})
        proc = subprocess.run([sys.executable, __file__, *argv, "--variant", name], env=env, capture_output=True,
                              text=True, check=True)
        rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        r = rows[-1]
        print(f"{name}: {r['iterations']} iterations in {r['seconds']:.0f} s, rss {r['rss_after_warmup_mb']:.1f} MB "
              f"after warm-up -> max {r['rss_max_after_warmup_mb']:.1f} MB (+{r['growth_after_warmup']:.1%}), "
              f"live Python objects {r['objects_after_warmup']} -> {r['objects_last']}", flush=True)
    iterations = min(r["iterations"] for r in rows)
    step = max(1, iterations // 12)
    marks = sorted(set(range(0, iterations, step)) | {args.warmup, iterations - 1})
    print(f"\nresident memory (MB) after each iteration, warm-up = first {args.warmup} iterations")
    print(f"{'iteration':>9} " + " ".join(f"{r['variant']:>15}" for r in rows))
    for i in marks:
        print(f"{i:>9} " + " ".join(f"{r['samples'][i]['rss_mb']:>15.1f}" for r in rows))
    print(f"{'growth':>9} " + " ".join(f"{r['growth_after_warmup']:>+15.1%}" for r in rows))
    for r in rows:
        print(f"{r['variant']}: temp files left {len(r['temp_files_left_in_run_dir'])} in the run directory; "
              f"in TMPDIR: {r['temp_entries_left_in_tmpdir'] or 'none'}")
    out = args.out or RESULTS / ("memory.json" if args.oracle == "macs" else "memory-latency.json")
    result = {"command": "python benchmarks/bench_memory.py " + " ".join(argv), "date": time.strftime("%Y-%m-%d"),
              "python": platform.python_version(), "machine": platform.processor() or platform.machine(),
              "oracle": args.oracle, "warmup_iterations": args.warmup, "variants": rows}
    write_json_atomic(out, result)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
