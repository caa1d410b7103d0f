"""Weight and MAC counting per layer, with the FastDepth paper's convention.

Weights are conv/linear weights only (no BatchNorm, no bias); MACs are conv/linear multiply-accumulates at
batch 1 and the configured input size. A transposed conv is counted at its output resolution, as its
zero-inserted dense equivalent (unpool + conv), which is why the paper gives DeConv5 the same 12.9 G as UpConv.
`torch.utils.flop_counter` counts a transposed conv at its input resolution instead, so this module counts
with forward hooks; for ordinary convs and linears the two agree exactly (tests check it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

__all__ = ["LayerCost", "Complexity", "count_complexity"]

COUNTED_TYPES = (nn.Conv1d, nn.Conv2d, nn.Conv3d, nn.ConvTranspose1d, nn.ConvTranspose2d, nn.ConvTranspose3d,
                 nn.Linear)


@dataclass(frozen=True)
class LayerCost:
    """One conv/linear layer: its shape and its cost under the paper's convention."""

    name: str
    type: str
    in_channels: int
    out_channels: int
    weights: int
    macs: int


@dataclass(frozen=True)
class Complexity:
    """Per-layer costs, in forward order, with totals by top-level part (encoder, decoder)."""

    layers: tuple[LayerCost, ...]

    @property
    def weights(self) -> int:
        return sum(layer.weights for layer in self.layers)

    @property
    def macs(self) -> int:
        return sum(layer.macs for layer in self.layers)

    def part(self, prefix: str) -> dict[str, int]:
        """Totals over the layers whose name starts with `prefix.` (e.g. "encoder")."""
        chosen = [layer for layer in self.layers if layer.name.startswith(prefix + ".")]
        return {"weights": sum(x.weights for x in chosen), "macs": sum(x.macs for x in chosen)}

    def to_json(self) -> dict:
        out = {"total": {"weights": self.weights, "macs": self.macs}}
        for prefix in ("encoder", "decoder"):
            if any(layer.name.startswith(prefix + ".") for layer in self.layers):
                out[prefix] = self.part(prefix)
        out["layers"] = [layer.__dict__.copy() for layer in self.layers]
        return out


def _layer_macs(module: nn.Module, output: torch.Tensor) -> int:
    if isinstance(module, nn.Linear):
        return output.numel() // output.shape[0] * module.in_features
    per_output = module.in_channels // module.groups * math.prod(module.kernel_size)
    return output[0].numel() * per_output


def count_complexity(model: nn.Module, input_size: tuple[int, ...], in_channels: int = 3) -> Complexity:
    """Run one batch-1 forward pass on zeros of [1, in_channels, *input_size] (an image, a volume or a
    sequence) and record every conv/linear layer's weights and MACs."""
    records: list[LayerCost] = []
    names = {module: name for name, module in model.named_modules()}

    def hook(module, _inputs, output):
        records.append(LayerCost(
            name=names[module],
            type=type(module).__name__,
            in_channels=module.in_features if isinstance(module, nn.Linear) else module.in_channels,
            out_channels=module.out_features if isinstance(module, nn.Linear) else module.out_channels,
            weights=module.weight.numel(),
            macs=_layer_macs(module, output),
        ))

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, COUNTED_TYPES)]
    was_training = model.training
    try:
        model.eval()
        param = next(model.parameters(), None)
        device = param.device if param is not None else torch.device("cpu")
        with torch.no_grad():
            model(torch.zeros(1, in_channels, *input_size, device=device))
    finally:
        for h in handles:
            h.remove()
        model.train(was_training)
    return Complexity(tuple(records))

