"""A distillation teacher's outputs kept across the fine-tunes that share it and their batches.

The end of a run gives two networks the long-term recipe with the reference as teacher and the same seed: the
final network, then the uniform network it is compared with (`netadapt.compare_uniform`). Both see the same
batches, so the teacher's forward on each of them (about a quarter of a distilled step on a CPU) need run only
once. `TeacherOutputs` keeps the teacher's output per batch, keyed by a digest of the batch's bytes (a batch the
teacher has not seen is never served another's output), up to `limit_bytes`; past it, new batches are computed
and not kept. The outputs are those the teacher computes; only the time changes.
"""

from __future__ import annotations

import hashlib

import torch
from torch import nn

__all__ = ["TEACHER_OUTPUTS_LIMIT_BYTES", "TeacherOutputs"]

TEACHER_OUTPUTS_LIMIT_BYTES = 768 * 2**20  # the quick run's 265 batches of 224x224 depth take 425 MB


class TeacherOutputs:
    """The outputs of one teacher network on the batches it has been run on (CPU tensors, at most `limit_bytes`)."""

    def __init__(self, teacher: nn.Module, limit_bytes: int = TEACHER_OUTPUTS_LIMIT_BYTES):
        self.teacher = teacher
        self.limit_bytes = limit_bytes
        self.bytes = 0
        self.hits = 0
        self.misses = 0
        self._outputs: dict[tuple, torch.Tensor] = {}

    def output(self, network: nn.Module, rgb: torch.Tensor) -> torch.Tensor:
        """`network(rgb)` under no_grad, `network` being a copy of this teacher on `rgb`'s device: kept where
        this batch was seen before, else computed (and kept while the bound allows)."""
        key = (str(rgb.device), rgb.is_contiguous(memory_format=torch.channels_last), tuple(rgb.shape),
               _digest(rgb))
        kept = self._outputs.get(key)
        if kept is not None:
            self.hits += 1
            return kept.to(rgb.device)
        self.misses += 1
        with torch.no_grad():
            out = network(rgb)
        size = out.numel() * out.element_size()
        if self.bytes + size <= self.limit_bytes:
            self._outputs[key] = out.detach().cpu()
            self.bytes += size
        return out


def _digest(tensor: torch.Tensor) -> bytes:
    """blake2b of a tensor's values in logical order (its memory format is part of the key beside it)."""
    values = tensor.detach().cpu().contiguous().numpy()
    return hashlib.blake2b(values.data, digest_size=16).digest()
