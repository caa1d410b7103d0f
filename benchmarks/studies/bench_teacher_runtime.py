"""Would the distillation teacher pay for itself in ONNX Runtime? The teacher's forward and a whole fine-tune, timed.

    python benchmarks/studies/bench_teacher_runtime.py experiments/fastdepth-quick.yaml --steps 40 --rounds 2

A fine-tune with `distill` > 0 runs its teacher (the reference, for the long-term fine-tune) on every batch in
torch, under no_grad. This study times that forward for one batch of the config's long-term recipe in torch and in
an ONNX Runtime session with the configured threads (median of 12 calls after 3 warm-up calls, alternating), checks
that the two outputs agree, and then runs the long-term recipe for `--steps` steps on a uniformly pruned copy of
the reference (`--scale`), once with torch's teacher and once with the session's, alternating for `--rounds`
rounds, and prints each fine-tune's wall time and final loss. Nothing here changes the package: the session stands
in for the teacher through the fine-tune's own `_teacher` hook.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import io
import statistics
import time
import warnings

import onnxruntime as ort
import torch
from torch import nn

import netadapt.pruning.finetune as finetune_module
from netadapt.latency.fingerprint import device_fingerprint
from netadapt.plugins.tasks import create_task
from netadapt.pruning.uniform import uniformly_pruned
from netadapt.runs.checkpoint import create_model
from netadapt.runs.config import load_config


class SessionTeacher(nn.Module):
    """The teacher exported to ONNX and run in an ONNX Runtime session (batch axis dynamic)."""

    def __init__(self, teacher: nn.Module, input_size: tuple[int, int], threads: int):
        super().__init__()
        buffer = io.BytesIO()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(copy.deepcopy(teacher).eval(), torch.zeros(1, 3, *input_size), buffer,
                              input_names=["x"], output_names=["y"], dynamic_axes={"x": {0: "b"}, "y": {0: "b"}},
                              dynamo=False)
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        self.session = ort.InferenceSession(buffer.getvalue(), options, providers=["CPUExecutionProvider"])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self.session.run(None, {"x": x.contiguous().numpy()})[0])


def median_ms(call, calls: int = 12, warmup: int = 3) -> float:
    for _ in range(warmup):
        call()
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        call()
        times.append((time.perf_counter() - start) * 1000)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config")
    parser.add_argument("--steps", type=int, default=40, help="long-term fine-tune steps per timed fine-tune")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--scale", type=float, default=0.7, help="the student: the reference scaled uniformly")
    args = parser.parse_args()

    cfg = load_config(args.config, ["device=cpu"])
    threads = cfg.resource.threads
    torch.set_num_threads(threads)
    device = device_fingerprint(cfg.resource.backend, cfg.resource.device, threads)
    print(f"device: {device.describe()} ({device.key})")
    task = create_task(cfg)
    reference = create_model(cfg).eval()
    recipe = dataclasses.replace(cfg.netadapt.long_term, steps=args.steps)
    session = SessionTeacher(reference, tuple(cfg.input_size), threads)

    batch = torch.rand(recipe.batch_size, 3, *cfg.input_size)
    in_torch = copy.deepcopy(reference).to(memory_format=torch.channels_last)
    last = batch.contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        gap = float((in_torch(last) - session(batch)).abs().max())
    torch_ms, session_ms = [], []
    for _ in range(2):  # alternating
        with torch.no_grad():
            torch_ms.append(median_ms(lambda: in_torch(last)))
        session_ms.append(median_ms(lambda: session(batch)))
    print(f"teacher forward, batch {recipe.batch_size}: torch {torch_ms[0]:.0f} and {torch_ms[1]:.0f} ms, ONNX Runtime "
          f"{session_ms[0]:.0f} and {session_ms[1]:.0f} ms; largest output difference {gap:.1e}")

    example = torch.zeros(1, 3, *cfg.input_size)
    student = uniformly_pruned(reference, example, args.scale, cfg.netadapt.granularity, cfg.netadapt.min_channels)
    own_teacher = finetune_module._teacher
    for round_ in range(args.rounds):
        for name in ("torch", "onnxruntime"):
            finetune_module._teacher = own_teacher if name == "torch" else (lambda *_: session)
            try:
                start = time.perf_counter()
                result = finetune_module.finetune(copy.deepcopy(student), task, recipe, seed=0, progress=False,
                                                  teacher=reference)
                seconds = time.perf_counter() - start
            finally:
                finetune_module._teacher = own_teacher
            print(f"round {round_ + 1}, teacher in {name:<11}: {args.steps} steps in {seconds:.1f} s "
                  f"({result.images_per_s:.1f} images/s), final loss {result.final_loss:.4f}")


if __name__ == "__main__":
    main()
