"""Counting oracles: conv/linear MACs (`macs`) and conv/linear weights (`params`), the paper's convention."""

from __future__ import annotations

from dataclasses import dataclass

from torch import nn

from netadapt.complexity import count_complexity
from netadapt.oracles.registry import register_oracle

__all__ = ["MacsOracle", "ParamsOracle"]


@dataclass(frozen=True)
class MacsOracle:
    input_size: tuple[int, int]
    name: str = "macs"
    unit: str = "MACs"

    def resource(self, model: nn.Module) -> float:
        return float(count_complexity(model, self.input_size).macs)

    def breakdown(self, model: nn.Module) -> dict[str, float]:
        return {layer.name: float(layer.macs) for layer in count_complexity(model, self.input_size).layers}


@dataclass(frozen=True)
class ParamsOracle:
    input_size: tuple[int, int]
    name: str = "params"
    unit: str = "weights"

    def resource(self, model: nn.Module) -> float:
        return float(count_complexity(model, self.input_size).weights)

    def breakdown(self, model: nn.Module) -> dict[str, float]:
        return {layer.name: float(layer.weights) for layer in count_complexity(model, self.input_size).layers}


@register_oracle("macs")
def _macs(cfg) -> MacsOracle:
    return MacsOracle(tuple(cfg.input_size))


@register_oracle("params")
def _params(cfg) -> ParamsOracle:
    return ParamsOracle(tuple(cfg.input_size))
