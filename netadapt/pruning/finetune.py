"""The fine-tune loop shared by pretraining, NetAdapt's short-term and long-term fine-tunes.

SGD with momentum and weight decay (the paper's settings: lr 0.01, momentum 0.9, weight decay 1e-4, batch 8) or
AdamW, on the task's loss plus an optional distillation term, for a fixed number of mini-batches, seeded, on CPU
or CUDA, with a progress bar; a fine-tune can stop at a step and continue from it exactly.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import torch
from torch import nn
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from netadapt.errors import ConfigError, RunError
from netadapt.pruning.teacher_outputs import TeacherOutputs

__all__ = ["TrainResult", "TrainState", "TrainingDiverged", "resolve_device", "lr_factor", "make_optimizer",
           "finetune"]


class TrainingDiverged(RunError):
    """The loss became NaN or infinite."""


@dataclass(frozen=True)
class TrainState:
    """Where a fine-tune stopped: the next step and the optimizer's and schedule's state, to continue it exactly."""

    step: int
    optimizer: dict
    scheduler: dict


@dataclass(frozen=True)
class TrainResult:
    steps: int
    losses: tuple[float, ...]
    seconds: float
    images_per_s: float
    state: TrainState | None = None

    @property
    def final_loss(self) -> float:
        tail = self.losses[-10:]
        return sum(tail) / len(tail) if tail else math.nan


def resolve_device(name: str) -> torch.device:
    """`auto` is CUDA when available, else CPU; asking for CUDA without one is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device: cuda was asked for but torch sees no CUDA device (use device=cpu or auto)")
    return torch.device(name)


def lr_factor(step: int, cfg: Any) -> float:
    """Multiplier of the base learning rate at `step`: linear warm-up, then constant, cosine or step decay."""
    if cfg.warmup_steps and step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    if cfg.schedule == "cosine":
        span = max(1, cfg.steps - cfg.warmup_steps)
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - cfg.warmup_steps) / span)))
    if cfg.schedule == "step":
        return cfg.step_gamma ** (step // cfg.step_every)
    return 1.0


def _batches(dataset, batch_size: int, seed: int, workers: int, start_step: int = 0) -> Iterator:
    """Endless shuffled mini-batches from mini-batch `start_step` on; epoch e is shuffled with seed (seed, e), so
    runs repeat exactly, and a run continued from a step sees the batches the uninterrupted run saw."""
    n = len(dataset)
    drop_last = n >= batch_size
    per_epoch = n // batch_size if drop_last else math.ceil(n / batch_size)
    epoch, skip = divmod(start_step, per_epoch)
    while True:
        # Reseeding torch per epoch also gives augmenting data sets (NYU) new draws each epoch with workers=0.
        torch.manual_seed(seed * 100_003 + epoch)
        gen = torch.Generator().manual_seed(seed * 100_003 + epoch)
        # The draw DataLoader(shuffle=True, generator=gen) makes before shuffling: the batches stay those it gave.
        torch.empty((), dtype=torch.int64).random_(generator=gen)
        order = torch.randperm(n, generator=gen).tolist()
        batches = [order[i:i + batch_size] for i in range(skip * batch_size, n, batch_size)]
        if drop_last and batches and len(batches[-1]) < batch_size:
            batches.pop()
        yield from DataLoader(dataset, batch_sampler=batches, num_workers=workers)
        epoch, skip = epoch + 1, 0


def make_optimizer(model: nn.Module, cfg: Any) -> torch.optim.Optimizer:
    """SGD with momentum (the paper's), or AdamW (`momentum` unused) with decoupled weight decay."""
    if cfg.optimizer == "adamw":
        return torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    return torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)


def distill_loss(task: Any, output: torch.Tensor, teacher_output: torch.Tensor) -> torch.Tensor:
    """How far the network's output is from the teacher's: the task's `distill_loss` if it has one, else L1."""
    own = getattr(task, "distill_loss", None)
    return own(output, teacher_output) if own is not None else (output - teacher_output).abs().mean()


def finetune(model: nn.Module, task: Any, cfg: Any, *, device: torch.device | str = "cpu", seed: int = 0,
             workers: int = 0, progress: bool = True, desc: str = "train", resume: TrainState | None = None,
             stop_at: int | None = None, teacher: nn.Module | None = None,
             teacher_outputs: TeacherOutputs | None = None) -> TrainResult:
    """Train `model` in place for `cfg.steps` mini-batches of `task`'s train split.

    `resume` continues a fine-tune from the state an earlier call returned; `stop_at` ends this call before that
    step (the schedule still spans `cfg.steps`), and the result's `state` is where to continue. With
    `cfg.distill` > 0 the loss adds that weight times the distance to `teacher`'s output on the same batch (the
    parent network for a proposal, the reference for the long-term fine-tune). `teacher_outputs`, kept for
    `teacher`, serves the teacher's output on a batch it has seen (netadapt.pruning.teacher_outputs).
    """
    _check_teacher(cfg, teacher, teacher_outputs, desc)
    device = torch.device(device)
    start_step = resume.step if resume is not None else 0
    stop = cfg.steps if stop_at is None else min(stop_at, cfg.steps)
    torch.manual_seed(seed + start_step)
    model.to(device).train()
    memory_format = torch.channels_last if cfg.channels_last else torch.contiguous_format
    if cfg.channels_last:
        model.to(memory_format=torch.channels_last)
    teacher = _teacher(teacher, cfg, device, memory_format)
    teach = None if teacher is None else _teaching(teacher, teacher_outputs)
    optimizer = make_optimizer(model, cfg)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, cfg))
    if resume is not None:
        optimizer.load_state_dict(resume.optimizer)
        scheduler.load_state_dict(resume.scheduler)
    losses: list[float] = []
    images = 0
    start = time.perf_counter()
    timed_from, timed_images = None, 0
    batches = _batches(task.dataset("train"), cfg.batch_size, seed, workers, start_step)
    bar = tqdm(total=cfg.steps, initial=start_step, desc=desc, disable=not progress, leave=False,
               dynamic_ncols=True)
    try:
        for step in range(start_step, stop):
            rgb, target = next(batches)
            rgb = rgb.to(device, memory_format=memory_format, non_blocking=True)
            target = target.to(device, non_blocking=True)
            value = _train_step(model, task, cfg, rgb, target, teach, optimizer, scheduler, desc, step)
            losses.append(value)
            images += rgb.shape[0]
            if step == min(start_step + 2, stop - 1):  # the first steps pay for allocation and caches
                timed_from, timed_images = time.perf_counter(), images
            if progress:
                elapsed = time.perf_counter() - start
                bar.set_postfix(loss=f"{value:.4f}", img_s=f"{images / max(elapsed, 1e-9):.1f}")
                bar.update(1)
    finally:
        bar.close()
    seconds = time.perf_counter() - start
    rate = _images_per_s(images, seconds, timed_from, timed_images)
    if cfg.channels_last:
        model.to(memory_format=torch.contiguous_format)
    state = TrainState(step=stop, optimizer=optimizer.state_dict(), scheduler=scheduler.state_dict())
    return TrainResult(steps=stop - start_step, losses=tuple(losses), seconds=seconds, images_per_s=rate,
                       state=state)


def _check_teacher(cfg: Any, teacher: nn.Module | None, outputs: TeacherOutputs | None, desc: str) -> None:
    """A distilled fine-tune needs its teacher, and kept outputs must be that teacher's."""
    if getattr(cfg, "distill", 0.0) > 0 and teacher is None:
        raise ConfigError(f"{desc}: distill is {cfg.distill} but this fine-tune has no teacher network (the "
                          f"reference's own training has none); set distill: 0 there")
    if outputs is not None and outputs.teacher is not teacher:
        raise ValueError(f"{desc}: teacher_outputs were kept for another teacher network than this fine-tune's")


def _teacher(teacher: nn.Module | None, cfg: Any, device: torch.device,
             memory_format: torch.memory_format) -> nn.Module | None:
    """A copy of `teacher` to distill from where `cfg.distill` asks for it (the caller's stays as it is), else None."""
    if teacher is not None and getattr(cfg, "distill", 0.0) > 0:
        return copy.deepcopy(teacher).to(device, memory_format=memory_format).eval()
    return None


def _teaching(teacher: nn.Module, outputs: TeacherOutputs | None) -> Callable[[torch.Tensor], torch.Tensor]:
    """The teacher's output on a batch: computed under no_grad, or served by `outputs` where it keeps them."""
    if outputs is not None:
        return lambda rgb: outputs.output(teacher, rgb)

    def teach(rgb: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return teacher(rgb)
    return teach


def _train_step(model: nn.Module, task: Any, cfg: Any, rgb: torch.Tensor, target: torch.Tensor,
                teach: Callable[[torch.Tensor], torch.Tensor] | None, optimizer: torch.optim.Optimizer,
                scheduler: Any, desc: str, step: int) -> float:
    """Step `step` of fine-tune `desc` on a batch: the task's loss (plus distillation from the teacher's output,
    `teach`), one optimizer and schedule step; returns the loss, and raises TrainingDiverged when it is not
    finite."""
    output = model(rgb)
    loss = task.loss(output, target)
    if teach is not None:
        loss = loss + cfg.distill * distill_loss(task, output, teach(rgb))
    value = float(loss.detach())
    if not math.isfinite(value):
        raise TrainingDiverged(f"{desc}: loss became {value} at step {step}; lower the learning rate")
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if cfg.max_grad_norm is not None:
        nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
    optimizer.step()
    scheduler.step()
    return value


def _images_per_s(images: int, seconds: float, timed_from: float | None, timed_images: int) -> float:
    """Throughput from the step after the first few (which pay for allocation and caches) where there is one."""
    if timed_from is not None and images > timed_images:
        return (images - timed_images) / max(time.perf_counter() - timed_from, 1e-9)
    return images / max(seconds, 1e-9)
