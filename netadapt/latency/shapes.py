"""The shape space a latency table covers: the configured network and every pruned shape of it, by width slot.

A `ShapeSpace` is the reference's widths (one per slot), a function building the network at any widths, one
reading a (pruned) network's widths back, and the coupling that makes a widths list valid. For a model whose
builder takes widths (FastDepth with the MobileNet encoder, the U-Net) it comes from the config
(`config_space`); for any other prunable model the slots are its channel groups and the pruning layer provides
it (netadapt.pruning.shapes.group_space). Build-lut enumerates signatures over it, fits the calibration on
networks drawn from it, and the lut oracle prices pruned networks through its template without exporting them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable

from torch import nn

from netadapt.errors import ConfigError
from netadapt.latency.onnx_graph import trace_signatures
from netadapt.latency.signatures import LayerSignature
from netadapt.plugins.models import build_model, get_model_spec

__all__ = ["ShapeSpace", "config_space", "space_template", "WidthsTemplate", "widths_template", "probe_widths"]


def _same(widths: list[int]) -> list[int]:
    return list(widths)


@dataclass(frozen=True)
class ShapeSpace:
    """The networks a table prices, by width slot."""

    widths: tuple[int, ...]
    build: Callable[[tuple[int, ...]], nn.Module] = dataclasses.field(repr=False)
    widths_of: Callable[[nn.Module], tuple[int, ...]] = dataclasses.field(repr=False)
    couple: Callable[[list[int]], list[int]] = dataclasses.field(default=_same, repr=False)
    slots: str = "model.widths"  # what a slot is, in words: "model.widths" or "channel groups"
    description: str = ""


def _model_widths(model: nn.Module) -> tuple[int, ...]:
    return tuple(model.widths)


def config_space(cfg: Any) -> ShapeSpace | None:
    """The space of a model whose builder takes `model.widths`, or None (a factory, or widths it cannot take)."""
    if cfg.model.factory is not None:
        return None
    base = dataclasses.replace(cfg.model, checkpoint=None)
    reference = build_model(dataclasses.replace(cfg, model=base))
    widths = getattr(reference, "widths", None)
    if widths is None:
        return None

    def build(w: tuple[int, ...]) -> nn.Module:
        return build_model(dataclasses.replace(cfg, model=dataclasses.replace(base, widths=tuple(w))))

    try:
        build(tuple(widths))
    except ConfigError:  # e.g. FastDepth with a ResNet encoder: its widths are not a config key
        return None
    spec = get_model_spec(cfg.model.name)
    couple = spec.couple(cfg.model.options) if spec.couple is not None else _same
    return ShapeSpace(tuple(widths), build, _model_widths, couple, "model.widths",
                      f"widths={list(widths)}")


def space_template(space: ShapeSpace, input_size: tuple[int, int]) -> WidthsTemplate | None:
    """The space's signatures tied to its slots (two probe exports, checked), or None where that is not clear."""
    return widths_template(space.build, space.widths, input_size, space.couple,
                           below=space.slots == "channel groups")


@dataclass(frozen=True)
class WidthsTemplate:
    """A model's signatures with each channel count tied to a `widths` index, for tracing-free prediction.

    `slots[i] = (in_slot, out_slot)`: an index into widths, or -1 when the count is fixed (then the traced
    value stands).
    """

    signatures: tuple[LayerSignature, ...]
    slots: tuple[tuple[int, int], ...]

    def signatures_for(self, widths: tuple[int, ...] | list[int]) -> list[LayerSignature]:
        """The signatures of the same model built with `widths` (no tracing, no model)."""
        out = []
        for sig, (si, so) in zip(self.signatures, self.slots):
            cin = widths[si] if si >= 0 else sig.in_channels
            cout = widths[so] if so >= 0 else sig.out_channels
            groups = cin if sig.groups > 1 and sig.groups == sig.in_channels else sig.groups
            out.append(dataclasses.replace(sig, in_channels=cin, out_channels=cout, groups=groups))
        return out


def probe_widths(widths: tuple[int, ...], avoid: set[int], below: bool = False, reverse: bool = False
                 ) -> list[int] | None:
    """Distinct channel counts, one per width slot, none in `avoid` (the counts the model has anyway).

    Small, so a probe network is cheap to export; distinct and apart from every fixed count, so a probe's count
    names exactly one slot. With `below`, each is under its slot's width (a network pruned to it); None when a
    slot has none left. `reverse` hands the counts out from the last slot: a second probe, to check the first.
    """
    out: dict[int, int] = {}
    used = set(avoid)
    order = range(len(widths) - 1, -1, -1) if reverse else range(len(widths))
    for i in order:
        value = 5
        while value in used:
            value += 1
        if below and value >= widths[i]:
            return None
        out[i] = value
        used.add(value)
    return [out[i] for i in range(len(widths))]


def _slots(signatures: list[LayerSignature], probe: list[int]) -> tuple[tuple[int, int], ...]:
    index: dict[int, int] = {}
    for i, value in enumerate(probe):
        index.setdefault(value, i)
    return tuple((index.get(s.in_channels, -1), index.get(s.out_channels, -1)) for s in signatures)


def widths_template(build: Callable[[tuple[int, ...]], nn.Module], widths: tuple[int, ...],
                    input_size: tuple[int, int], couple: Callable[[list[int]], list[int]] = lambda w: w,
                    below: bool = False) -> WidthsTemplate | None:
    """Record which width slot each channel count of the model comes from, or None where that is not clear.

    The model is exported at its `widths` and at small probe widths (distinct counts, coupled by `couple`, e.g.
    equal across a skip-add; under the widths with `below`, for a space of pruned networks); a probe's count
    equal to probe[i] is slot i. A second, disjoint probe checks the mapping: where the template does not
    reproduce it exactly, there is no template (a table then prices each network from its own export).
    """
    actual = trace_signatures(build(tuple(widths)), input_size)
    avoid = {c for sig in actual for c in (sig.in_channels, sig.out_channels)}
    first = probe_widths(widths, avoid, below)
    second = probe_widths(widths, avoid, below, reverse=True)
    if first is None or second is None:
        return None
    first, second = couple(first), couple(second)
    template = WidthsTemplate(tuple(actual), _slots(trace_signatures(build(tuple(first)), input_size), first))
    try:
        if template.signatures_for(second) != trace_signatures(build(tuple(second)), input_size):
            return None
    except (IndexError, ValueError):
        return None
    return template
