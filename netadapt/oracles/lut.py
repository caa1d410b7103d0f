"""The `lut` oracle: a network's latency predicted from a lookup table (netadapt.latency.table) for the target."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Protocol

from torch import nn

from netadapt.errors import ConfigError
from netadapt.latency.build_lut import model_template
from netadapt.latency.fingerprint import device_fingerprint
from netadapt.latency.onnx_graph import trace_signatures
from netadapt.latency.settings import TableSetup, TimingSection
from netadapt.latency.shapes import ShapeSpace, WidthsTemplate, space_template
from netadapt.latency.signatures import LayerSignature
from netadapt.latency.table import LatencyTable
from netadapt.latency.table_cache import AUTO, foreign_table_note, same_device, table_for_this_machine
from netadapt.plugins.oracles import register_oracle

__all__ = ["LutOracle", "WidthsPrice", "load_table_for"]


@dataclass
class LutOracle:
    """Latency predicted from a table (`name="lut"`, unit ms). Fast path: `predict_widths` / `predict_signatures`."""

    table: LatencyTable
    input_size: tuple[int, int]
    template: WidthsTemplate | None = None
    name: str = "lut"
    unit: str = "ms"
    make_template: Callable[[], WidthsTemplate | None] | None = field(default=None, repr=False, compare=False)
    # One line when the table was measured on another device than the one this machine's timing runs on.
    device_note: str | None = None
    # Where the table came from, in words, for `resource.table: auto` (built here in N s, or cached).
    origin: str = ""
    same_device: bool | None = None  # None: the table prices another kind of target (an estimate, a TX2)
    this_machine: str = ""  # the device this machine's own timing runs on (resource.backend, device, threads)
    _space_template: tuple | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def target(self) -> str:
        """The device and runtime the table prices (its metadata), e.g. "tx2-gpu: tvm (estimated)"."""
        return self.table.meta.target()

    def device_report(self) -> dict[str, Any]:
        """The table's device against this machine's: the table, both devices, whether they are the same (None
        for a table of another kind of target), the one-line note when they are not, and where it came from."""
        return {"table": self.table.source,
                "measured_on": self.table.meta.fingerprint.get("description") or self.table.meta.target(),
                "this_machine": self.this_machine, "same_device": self.same_device, "note": self.device_note,
                "origin": self.origin or None}

    def widths_template(self) -> WidthsTemplate | None:
        """The config's template (`model.widths` slots), made on first use: pricing one model needs none."""
        if self.template is None and self.make_template is not None:
            self.template, self.make_template = self.make_template(), None
        return self.template

    def resource(self, model: nn.Module) -> float:
        return self.table.predict(trace_signatures(model, self.input_size))

    def breakdown(self, model: nn.Module) -> dict[str, float]:
        return self.table.breakdown(trace_signatures(model, self.input_size))

    def predict_signatures(self, signatures: Iterable[LayerSignature]) -> float:
        return self.table.predict(signatures)

    def pricer_for(self, model: nn.Module, space: Callable[[], ShapeSpace] | None = None
                   ) -> Callable[[nn.Module], float] | None:
        """A tracing-free price for `model` and every network pruned from it, or None.

        Valid when a template reproduces `model`'s signatures exactly: pruning then changes only channel counts,
        which the template maps from the pruned network's widths. First the config's template (`model.widths`);
        else, given `space` (a function returning the model's channel-group shape space, made once by the
        caller), that space's template. Checked here, once per call (one export of `model`).
        """
        widths = getattr(model, "widths", None)
        template = self.widths_template() if widths is not None else None
        if template is None and space is None:
            return None
        actual = trace_signatures(model, self.input_size)
        if template is not None and template.signatures_for(tuple(widths)) == actual:
            return WidthsPrice(self)
        if space is None:
            return None
        shapes = space()
        if self._space_template is None or self._space_template[0] is not shapes:
            self._space_template = (shapes, space_template(shapes, self.input_size))
        template = self._space_template[1]
        if template is None or template.signatures_for(shapes.widths_of(model)) != actual:
            return None
        return lambda pruned: self.table.predict(template.signatures_for(shapes.widths_of(pruned)))

    def predict_widths(self, widths: tuple[int, ...] | list[int]) -> float:
        """Latency of the configured model rebuilt with `widths`: no model, no tracing (microseconds)."""
        if self.widths_template() is None:
            raise ConfigError("lut oracle: no widths template for this model (its builder takes no widths); "
                              "use predict_signatures or resource(model)")
        return self.table.predict(self.template.signatures_for(widths))


@dataclass(frozen=True)
class WidthsPrice:
    """The table's price of a network from its `widths` alone, where the config's template reproduces the
    network's signatures: callable on a pruned network, and `of_widths` prices widths with no network at all (the
    width search's probes, netadapt.pruning.search)."""

    oracle: LutOracle

    def __call__(self, pruned: nn.Module) -> float:
        return self.of_widths(pruned.widths)

    def of_widths(self, widths: tuple[int, ...]) -> float:
        return self.oracle.predict_widths(tuple(widths))


class LutResource(TimingSection, Protocol):
    """The `resource:` keys the lut oracle reads: the table, and the timing keys of this machine's own timing."""

    @property
    def table(self) -> str | None: ...


class LutSetup(TableSetup, Protocol):
    """What the lut oracle reads of a run config: the model and input size, the grid and `resource:`."""

    @property
    def resource(self) -> LutResource: ...


def load_table_for(setup: LutSetup) -> LatencyTable:
    """The table `resource.table` names, checked against the config's input size.

    The table's own metadata names the target it prices; `resource.backend/device/threads` configure timing on
    this machine and are not compared with it (a TX2 table is used from a workstation).
    """
    if not setup.resource.table:
        raise ConfigError("resource.table: required with resource.oracle=lut (a latency_tables/NAME.csv, or auto "
                          "for a table of this machine, built on first use); build one with netadapt build-lut "
                          "CONFIG")
    table = LatencyTable.read(setup.resource.table)
    table.check_for_run(tuple(setup.input_size))
    return table


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


@register_oracle("lut")
def _lut(setup: LutSetup) -> LutOracle:
    origin = ""
    if setup.resource.table == AUTO:
        found = table_for_this_machine(setup, progress=_stderr)
        table, origin = found.table, found.describe()
        _stderr(origin)
        table.check_for_run(tuple(setup.input_size))
    else:
        table = load_table_for(setup)
    res = setup.resource
    note = foreign_table_note(table, res.backend, res.device, res.threads)
    same = same_device(table, res.backend, res.device, res.threads)
    here = device_fingerprint(res.backend, res.device, res.threads).describe()
    return LutOracle(table, tuple(setup.input_size), make_template=lambda: model_template(setup), device_note=note,
                     origin=origin, same_device=same, this_machine=here)
