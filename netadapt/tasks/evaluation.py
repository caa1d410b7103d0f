"""What every task's `evaluate` shares: the split's batches, in order, with the model in eval mode (and its weights
in channels-last memory order, faster convolutions on a CPU) meanwhile."""

from __future__ import annotations

from typing import Any, Iterator

import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

__all__ = ["eval_batches"]


def eval_batches(model: nn.Module, dataset: Dataset, batch_size: int, workers: int = 0) -> Iterator[Any]:
    """Yield the batches of `dataset` in order with `model` in eval mode and channels-last; its mode and memory
    order are restored when the loop ends (or is left early)."""
    was_training = model.training
    model.eval()
    model.to(memory_format=torch.channels_last)
    try:
        yield from DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers)
    finally:
        model.to(memory_format=torch.contiguous_format)
        model.train(was_training)
