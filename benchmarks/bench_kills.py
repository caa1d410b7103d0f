"""SIGKILL `netadapt run` at random moments, resume, and check it reaches the widths of an uninterrupted run.

    python benchmarks/bench_kills.py --chains 6 --kills 5 --seed 0

Each chain starts `netadapt run` on a toy config (a three-group encoder-decoder and a regression task, registered
by a small wrapper this script writes) and kills it `--kills` times in a row (each kill on the next `--resume`), at
moments drawn from: a random delay after the process started, half-way through writing an iteration checkpoint,
or during the long-term fine-tune (those last); then resumes it to the end and compares widths, history (minus
timings) and final test metrics with one uninterrupted run. A chain ends early when a process finishes before its
moment comes (the run is done: nothing left to kill). A kill survived if the next process resumed without an
error and its chain ended equal to the uninterrupted run. Prints a table; writes benchmarks/results/kills.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import re
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

from netadapt.app.cli import BUDGET_NOT_MET
from netadapt.runs.lock import LOCK_NAME
from netadapt.runs.rundir import RunDir

RESULTS = Path(__file__).resolve().parent / "results" / "kills.json"
MOMENTS = ["random", "random", "checkpoint-write", "long-term"]
FINISHED = (0, BUDGET_NOT_MET)  # the toy run stops at max_iterations above its budget by design: exit 3

WRAPPER = r'''
"""`netadapt` with a toy model and task registered, and the kill benchmark's hooks set by environment variables."""
import os, re, sys, time
from dataclasses import dataclass

import torch
from torch import nn

import netadapt.io
import netadapt.pruning.checkpointed
import netadapt.pruning.engine
from netadapt.models import register_model
from netadapt.tasks import register_task

LOG = os.environ.get("KILLBENCH_LOG")


def event(text):
    if LOG:
        with open(LOG, "a") as fh:
            fh.write(f"{os.getpid()} {time.time():.3f} {text}\n")


class Toy(nn.Module):
    """Two encoder convs, an additive skip, a decoder conv and a 1-channel head: three channel groups."""

    def __init__(self, width):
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


class Pattern(torch.utils.data.Dataset):
    def __init__(self, n, seed):
        gen = torch.Generator().manual_seed(seed)
        self.x = torch.rand(n, 3, 16, 16, generator=gen)
        self.y = self.x.mean(1, keepdim=True) * 2 + 0.5

    def __len__(self):
        return len(self.x)

    def __getitem__(self, i):
        return self.x[i], self.y[i]


class ToyTask:
    metric = "score"
    higher_is_better = {"score": True, "mae": False}

    def __init__(self):
        self.data = {"train": Pattern(64, 0), "val": Pattern(16, 1), "test": Pattern(16, 2)}

    def dataset(self, split):
        return self.data[split]

    def loss(self, output, target):
        return (output - target).abs().mean()

    @torch.no_grad()
    def evaluate(self, model, split, device="cpu", batch_size=8):
        was = model.training
        model.eval()
        mae = float((model(self.data[split].x) - self.data[split].y).abs().mean())
        model.train(was)
        return {"score": 1 - mae, "mae": mae}

    def example_image(self, tensor, kind):
        return tensor[0].numpy(), {"cmap": "viridis"}


@dataclass(frozen=True)
class ToyOptions:
    width: int = 16


@register_model("toy", options=ToyOptions)
def build(options, widths, input_size):
    torch.manual_seed(0)
    return Toy(options.width)


@register_task("toy", metrics=("score", "mae"))
def task(cfg):
    return ToyTask()


slow_write = os.environ.get("KILLBENCH_SLOW_WRITE")
write_all = netadapt.io._write_all


def hooked_write_all(fh, data):
    global slow_write
    name = re.sub(r"^\.(.+)\.[A-Za-z0-9_]{8}\.tmp$", r"\1", os.path.basename(fh.name))
    if slow_write and re.search(slow_write, name):
        slow_write = None
        write_all(fh, data[: len(data) // 2])
        fh.flush()
        event(f"slow-write {name}")
        time.sleep(float(os.environ.get("KILLBENCH_SLOW_SECONDS", "3")))
        write_all(fh, data[len(data) // 2:])
    else:
        write_all(fh, data)
    event(f"wrote {name}")


finetune = netadapt.pruning.engine.finetune


def hooked_finetune(*args, **kwargs):
    desc = kwargs.get("desc", "")
    event(f"finetune {desc}")
    slow = None
    if os.environ.get("KILLBENCH_SLOW_FINETUNE") == desc:  # a few ms a step: a kill "during" it lands in it
        slow = args[0].register_forward_pre_hook(lambda module, inputs: time.sleep(0.005))
    try:
        return finetune(*args, **kwargs)
    finally:
        if slow is not None:
            slow.remove()
        event(f"finetuned {desc}")


netadapt.io._write_all = hooked_write_all
netadapt.pruning.engine.finetune = hooked_finetune
netadapt.pruning.checkpointed.finetune = hooked_finetune  # the long-term fine-tune's stages
from netadapt.app.cli import main  # noqa: E402

event("start")
sys.exit(main(sys.argv[1:]))
'''

TOY_CONFIG = """\
name: toy
seed: 0
device: cpu
input_size: [32, 32]
model: {name: toy}
task: {name: toy, metric: score}
resource: {oracle: macs, budget: 0.5, warmup: 0, repeats: 2}
pretrain: {steps: 4, batch_size: 8}
netadapt:
  granularity: 2
  min_channels: 2
  initial_reduction: 0.1
  decay: 0.9
  max_iterations: 3
  short_term: {steps: 2, batch_size: 8, lr: 0.01}
  long_term: {steps: 300, batch_size: 8}
"""


def temp_files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*.tmp"))


def outcome(out: Path) -> dict:
    """What an uninterrupted run and a killed-and-resumed one must share: widths, history (minus timings), test."""
    history = [{k: v for k, v in row.items() if k != "seconds"} for row in RunDir(out).history()]
    return {"widths": json.loads((out / "widths.json").read_text())["groups"], "history": history,
            "test_after": json.loads((out / "summary.json").read_text())["test_after"]}


class ToyRuns:
    """Runs `netadapt run` on the toy config in subprocesses, in `folder`; the event log tells what each did."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.wrapper = folder / "toy_netadapt.py"
        self.wrapper.write_text(WRAPPER)
        self.config = folder / "toy.yaml"
        self.config.write_text(TOY_CONFIG)
        self.log = folder / "events.log"
        self.count = 0

    def start(self, out: Path, *flags: str, **hooks: str) -> subprocess.Popen:
        self.count += 1
        env = {**os.environ, "KILLBENCH_LOG": str(self.log), "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore",
               **{f"KILLBENCH_{k.upper()}": str(v) for k, v in hooks.items()}}
        err = self.folder / f"proc-{self.count}.err"
        with open(self.folder / f"proc-{self.count}.out", "w") as stdout, open(err, "w") as stderr:
            proc = subprocess.Popen([sys.executable, str(self.wrapper), "run", str(self.config), "--out", str(out),
                                     *flags], env=env, stdout=stdout, stderr=stderr, cwd=self.folder)
        proc.err_path = err
        return proc

    def events(self, proc: subprocess.Popen) -> list[str]:
        if not self.log.is_file():
            return []
        mine = [line.split(" ", 2) for line in self.log.read_text().splitlines()]
        return [text for pid, _, text in mine if pid == str(proc.pid)]

    def wait_for(self, proc: subprocess.Popen, predicate, timeout: float = 120.0) -> bool:
        """Wait until an event of `proc` satisfies `predicate` (True) or the process ends first (False)."""
        end = time.time() + timeout
        while time.time() < end:
            if any(predicate(e) for e in self.events(proc)):
                return True
            if proc.poll() is not None:
                return any(predicate(e) for e in self.events(proc))
            time.sleep(0.02)
        raise RuntimeError(f"timed out waiting for an event of pid {proc.pid}: {self.events(proc)[-5:]}")

    def run(self, out: Path, *flags: str) -> tuple[int, str]:
        proc = self.start(out, *flags)
        return proc.wait(timeout=300), proc.err_path.read_text()

    def kill_chain(self, out: Path, plan: list[str], rng: random.Random, max_delay: float) -> list[dict]:
        """SIGKILL successive runs of `out` (the first new, then --resume) at the moments `plan` names. One record
        per attempt; the chain ends early if a process ends before its moment came."""
        kills = []
        for moment in plan:
            flags = ("--resume",) if (out / "config.yaml").exists() else ()
            if moment == "checkpoint-write":
                proc = self.start(out, *flags, slow_write=r"^iter-\d{4}\.pt$", slow_seconds=3)
                landed = self.wait_for(proc, lambda e: e.startswith("slow-write"))
            elif moment == "long-term":
                proc = self.start(out, *flags, slow_finetune="long-term")
                landed = self.wait_for(proc, lambda e: e == "finetune long-term")
                time.sleep(rng.uniform(0.05, 0.5))
            else:
                proc = self.start(out, *flags)
                landed = self.wait_for(proc, lambda e: e == "start")
                time.sleep(rng.uniform(0.1, max_delay))
            landed = landed and proc.poll() is None
            if landed:
                proc.kill()
            rc = proc.wait(timeout=300)
            events = self.events(proc)
            kills.append({"moment": moment, "landed": landed, "rc": rc, "last_event": events[-1] if events else "",
                          "temp_files": temp_files(out) if out.exists() else []})
            if not landed:
                break  # the run finished (or failed) before this moment came: nothing left to kill
        return kills


def run_chain(runs: ToyRuns, index: int, plan: list[str], rng: random.Random, max_delay: float, clean: dict) -> dict:
    out = runs.folder / f"chain-{index}"
    kills = runs.kill_chain(out, plan, rng, max_delay)
    if kills and not kills[-1]["landed"]:
        rc, err = kills.pop()["rc"], ""  # that process ran to the end before its moment came
    else:
        rc, err = runs.run(out, *(("--resume",) if (out / "config.yaml").exists() else ()))
    # after each kill, the next process ran on: killed again (-9) or finished, never an error
    resumed_ok = [k["rc"] in (*FINISHED, -9) for k in kills[1:]] + [rc in FINISHED]
    equal = rc in FINISHED and outcome(out) == clean
    clean_dir = rc in FINISHED and not temp_files(out) and not (out / LOCK_NAME).exists()
    for kill, ok in zip(kills, resumed_ok):
        kill["survived"] = bool(kill["landed"] and ok and equal)
    print(f"chain {index}: {len(kills)} kills ({', '.join(k['moment'] for k in kills)}); final rc {rc}; "
          f"equal to the uninterrupted run: {equal}", flush=True)
    return {"chain": index, "kills": kills, "final_rc": rc, "equal_to_uninterrupted": equal,
            "no_temp_files_or_lock_left": clean_dir, "final_stderr_tail": err[-300:] if rc not in FINISHED else ""}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chains", type=int, default=6)
    parser.add_argument("--kills", type=int, default=5, help="kills per chain")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-delay", type=float, default=2.5, help="seconds after start, for random moments")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-kills-") as folder:
        runs = ToyRuns(Path(folder))
        rc, err = runs.run(runs.folder / "clean")
        if rc not in FINISHED:
            raise SystemExit(f"the uninterrupted run failed (exit {rc}):\n{err}")
        clean = outcome(runs.folder / "clean")
        chains = []
        for index in range(args.chains):
            # long-term moments last: once the long-term fine-tune is reached, little of the run is left to kill
            plan = sorted((rng.choice(MOMENTS) for _ in range(args.kills)), key=lambda m: m == "long-term")
            chains.append(run_chain(runs, index, plan, rng, args.max_delay, clean))
    kills = [k for c in chains for k in c["kills"]]
    by_moment = {}
    for moment in sorted(set(MOMENTS)):
        mine = [k for k in kills if k["moment"] == moment]
        by_moment[moment] = {"sent": len(mine), "survived": sum(k["survived"] for k in mine)}
    phases = Counter(re.sub(r"\d{4}", "NNNN", k["last_event"]) or "(none)" for k in kills)
    total = {"sent": len(kills), "survived": sum(k["survived"] for k in kills),
             "chains_equal": sum(c["equal_to_uninterrupted"] for c in chains), "chains": len(chains)}
    print(f"\n{'moment':<18} {'kills sent':>10} {'survived':>9}")
    for moment, row in by_moment.items():
        print(f"{moment:<18} {row['sent']:>10} {row['survived']:>9}")
    print(f"{'all':<18} {total['sent']:>10} {total['survived']:>9}")
    print(f"kills survived / tried: {total['survived']}/{total['sent']}; chains equal to the uninterrupted run: "
          f"{total['chains_equal']}/{total['chains']}; last event before each kill: {dict(phases)}")
    result = {"command": "python benchmarks/bench_kills.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "date": time.strftime("%Y-%m-%d"), "python": platform.python_version(), "seed": args.seed,
              "seconds": round(time.perf_counter() - start), "total": total, "by_moment": by_moment,
              "last_event_before_kill": dict(phases), "chains": chains}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
