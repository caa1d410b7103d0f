"""The `lut` oracle: a network's latency predicted from a lookup table (netadapt.latency.table) for the target."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterable

from torch import nn

from netadapt.errors import ConfigError
from netadapt.latency.build_lut import model_template
from netadapt.latency.signatures import LayerSignature, WidthsTemplate, trace_signatures
from netadapt.latency.table import LatencyTable
from netadapt.plugins.oracles import register_oracle

__all__ = ["LutOracle", "load_table_for"]


@dataclass
class LutOracle:
    """Latency predicted from a table (`name="lut"`, unit ms). Fast path: `predict_widths` / `predict_signatures`."""

    table: LatencyTable
    input_size: tuple[int, int]
    template: WidthsTemplate | None = None
    name: str = "lut"
    unit: str = "ms"

    def resource(self, model: nn.Module) -> float:
        return self.table.predict(trace_signatures(model, self.input_size))

    def breakdown(self, model: nn.Module) -> dict[str, float]:
        return self.table.breakdown(trace_signatures(model, self.input_size))

    def predict_signatures(self, signatures: Iterable[LayerSignature]) -> float:
        return self.table.predict(signatures)

    def pricer_for(self, model: nn.Module) -> Callable[[nn.Module], float] | None:
        """A tracing-free price for `model` and every network pruned from it, or None.

        Valid when the widths template reproduces `model`'s traced signatures exactly: pruning then changes only
        channel counts, which the template maps from the pruned network's `widths`. Checked here, once.
        """
        widths = getattr(model, "widths", None)
        if self.template is None or widths is None:
            return None
        if self.template.signatures_for(tuple(widths)) != trace_signatures(model, self.input_size):
            return None
        return lambda pruned: self.predict_widths(tuple(pruned.widths))

    def predict_widths(self, widths: tuple[int, ...] | list[int]) -> float:
        """Latency of the configured model rebuilt with `widths`: no model, no tracing (microseconds)."""
        if self.template is None:
            raise ConfigError("lut oracle: no widths template for this model (its builder takes no widths); "
                              "use predict_signatures or resource(model)")
        return self.table.predict(self.template.signatures_for(widths))


def load_table_for(cfg: Any) -> LatencyTable:
    """The table `resource.table` names, checked against the config's backend, device, threads, input size."""
    if not cfg.resource.table:
        raise ConfigError("resource.table: required with resource.oracle=lut (a latency_tables/NAME.csv); build "
                          "one with netadapt build-lut CONFIG")
    table = LatencyTable.read(cfg.resource.table)
    table.check(backend=cfg.resource.backend, device=cfg.resource.device, threads=cfg.resource.threads,
                input_size=tuple(cfg.input_size))
    return table


@register_oracle("lut")
def _lut(cfg) -> LutOracle:
    table = load_table_for(cfg)
    return LutOracle(table, tuple(cfg.input_size), template=model_template(cfg))
