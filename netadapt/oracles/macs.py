"""Counting oracles: conv/linear MACs (`macs`) and conv/linear weights (`params`), the paper's convention."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Protocol

from torch import nn

from netadapt.complexity import count_complexity
from netadapt.plugins.oracles import register_oracle

__all__ = ["CountingOracle", "MacsOracle", "ParamsOracle"]


@dataclass(frozen=True)
class CountingOracle:
    """Counts `quantity` over the conv/linear layers at `input_size` (H, W; or D, H, W for a volumetric model),
    batch 1, `in_channels` input channels."""

    input_size: tuple[int, ...]
    in_channels: int = 3
    quantity: ClassVar[str]
    name: ClassVar[str]
    unit: ClassVar[str]

    def resource(self, model: nn.Module) -> float:
        return float(getattr(count_complexity(model, tuple(self.input_size), self.in_channels), self.quantity))

    def breakdown(self, model: nn.Module) -> dict[str, float]:
        layers = count_complexity(model, tuple(self.input_size), self.in_channels).layers
        return {layer.name: float(getattr(layer, self.quantity)) for layer in layers}


@dataclass(frozen=True)
class MacsOracle(CountingOracle):
    quantity: ClassVar[str] = "macs"
    name: ClassVar[str] = "macs"
    unit: ClassVar[str] = "MACs"


@dataclass(frozen=True)
class ParamsOracle(CountingOracle):
    quantity: ClassVar[str] = "weights"
    name: ClassVar[str] = "params"
    unit: ClassVar[str] = "weights"


class SizedSetup(Protocol):
    """What the counting oracles read of a run config: the input size."""

    @property
    def input_size(self) -> tuple[int, ...]: ...


@register_oracle("macs")
def _macs(setup: SizedSetup) -> MacsOracle:
    return MacsOracle(tuple(setup.input_size))


@register_oracle("params")
def _params(setup: SizedSetup) -> ParamsOracle:
    return ParamsOracle(tuple(setup.input_size))
