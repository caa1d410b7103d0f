"""The fine-tune loop shared by pretraining, NetAdapt's short-term and long-term fine-tunes.

SGD with momentum and weight decay on the task's loss (the paper's settings: lr 0.01, momentum 0.9, weight
decay 1e-4, batch 8), for a fixed number of mini-batches, seeded, on CPU or CUDA, with a progress bar.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Iterator

import torch
from torch import nn
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from netadapt.errors import ConfigError, RunError

__all__ = ["TrainResult", "TrainingDiverged", "resolve_device", "lr_factor", "finetune"]


class TrainingDiverged(RunError):
    """The loss became NaN or infinite."""


@dataclass(frozen=True)
class TrainResult:
    steps: int
    losses: tuple[float, ...]
    seconds: float
    images_per_s: float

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


def _batches(dataset, batch_size: int, seed: int, workers: int) -> Iterator:
    """Endless shuffled mini-batches; epoch e is shuffled with seed (seed, e), so runs repeat exactly."""
    epoch = 0
    while True:
        # Reseeding torch per epoch also gives augmenting data sets (NYU) new draws each epoch with workers=0.
        torch.manual_seed(seed * 100_003 + epoch)
        gen = torch.Generator().manual_seed(seed * 100_003 + epoch)
        loader = DataLoader(dataset, batch_size=batch_size, shuffle=True, drop_last=len(dataset) >= batch_size,
                            generator=gen, num_workers=workers)
        yield from loader
        epoch += 1


def finetune(model: nn.Module, task: Any, cfg: Any, *, device: torch.device | str = "cpu", seed: int = 0,
             workers: int = 0, progress: bool = True, desc: str = "train") -> TrainResult:
    """Train `model` in place for `cfg.steps` mini-batches of `task`'s train split."""
    device = torch.device(device)
    torch.manual_seed(seed)
    model.to(device).train()
    memory_format = torch.channels_last if cfg.channels_last else torch.contiguous_format
    if cfg.channels_last:
        model.to(memory_format=torch.channels_last)
    optimizer = torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=cfg.momentum,
                                weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, cfg))
    losses: list[float] = []
    images = 0
    start = time.perf_counter()
    timed_from, timed_images = None, 0
    batches = _batches(task.dataset("train"), cfg.batch_size, seed, workers)
    bar = tqdm(total=cfg.steps, desc=desc, disable=not progress, leave=False, dynamic_ncols=True)
    try:
        for step in range(cfg.steps):
            rgb, target = next(batches)
            rgb = rgb.to(device, memory_format=memory_format, non_blocking=True)
            target = target.to(device, non_blocking=True)
            loss = task.loss(model(rgb), target)
            value = float(loss.detach())
            if not math.isfinite(value):
                raise TrainingDiverged(f"{desc}: loss became {value} at step {step}; lower the learning rate")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.max_grad_norm is not None:
                nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
            optimizer.step()
            scheduler.step()
            losses.append(value)
            images += rgb.shape[0]
            if step == min(2, cfg.steps - 1):  # the first steps pay for allocation and caches
                timed_from, timed_images = time.perf_counter(), images
            if progress:
                elapsed = time.perf_counter() - start
                bar.set_postfix(loss=f"{value:.4f}", img_s=f"{images / max(elapsed, 1e-9):.1f}")
                bar.update(1)
    finally:
        bar.close()
    seconds = time.perf_counter() - start
    if timed_from is not None and images > timed_images:
        rate = (images - timed_images) / max(time.perf_counter() - timed_from, 1e-9)
    else:
        rate = images / max(seconds, 1e-9)
    if cfg.channels_last:
        model.to(memory_format=torch.contiguous_format)
    return TrainResult(steps=cfg.steps, losses=tuple(losses), seconds=seconds, images_per_s=rate)
