"""BatchNorm statistics re-estimated on a few train batches, weights untouched: how the screen scores a cut before
any weight moves, and (`netadapt.reestimate_bn`) how a fine-tuned proposal is scored after its few steps."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader

__all__ = ["reestimate_batchnorm", "train_batches", "scored_statistics"]


def reestimate_batchnorm(model: nn.Module, batches: list[torch.Tensor]) -> None:
    """Recompute BatchNorm running statistics on `batches` (cumulative average), weights untouched."""
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    saved = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None
    model.train()
    with torch.no_grad():
        for x in batches:
            model(x)
    for m, momentum in zip(norms, saved):
        m.momentum = momentum
    model.eval()


def train_batches(task: Any, batch_size: int, count: int, seed: int, device: torch.device | str = "cpu"
                  ) -> list[torch.Tensor]:
    """The inputs of the first `count` shuffled train batches drawn with `seed`: what BatchNorm is re-estimated on."""
    loader = DataLoader(task.dataset("train"), batch_size=batch_size, shuffle=True,
                        generator=torch.Generator().manual_seed(seed))
    batches = []
    for rgb, _ in loader:
        batches.append(rgb.to(device))
        if len(batches) >= count:
            break
    return batches


def scored_statistics(model: nn.Module, task: Any, cfg: Any, device: torch.device | str = "cpu") -> None:
    """With `netadapt.reestimate_bn`, `model`'s BatchNorm statistics re-estimated on the screen's batches
    (`netadapt.bn_batches` train batches of the short-term batch size, drawn with the run's seed) after a
    short-term fine-tune, whose few steps at BatchNorm momentum 0.1 leave statistics part the parent's and part
    those of single batches."""
    na = cfg.netadapt
    if na.reestimate_bn:
        reestimate_batchnorm(model, train_batches(task, na.short_term.batch_size, na.bn_batches, cfg.seed, device))
