"""What every task's `evaluate` shares: the split's batches, in order, with the model in eval mode meanwhile."""

from __future__ import annotations

from typing import Any, Iterator

from torch import nn
from torch.utils.data import DataLoader, Dataset

__all__ = ["eval_batches"]


def eval_batches(model: nn.Module, dataset: Dataset, batch_size: int, workers: int = 0) -> Iterator[Any]:
    """Yield the batches of `dataset` in order with `model` in eval mode; its mode is restored when the loop ends
    (or is left early)."""
    was_training = model.training
    model.eval()
    try:
        yield from DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers)
    finally:
        model.train(was_training)
