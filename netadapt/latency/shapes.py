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

import numpy as np
from torch import nn

from netadapt.errors import ConfigError
from netadapt.latency.onnx_graph import trace_signatures
from netadapt.latency.settings import ModelSetup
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


@dataclass(frozen=True)
class _WidthsModel:
    """A registered model at some widths: the `model:` keys the registry's `build_model` reads."""

    name: str
    options: Any
    widths: tuple[int, ...] | None
    factory: None = None


@dataclass(frozen=True)
class _BuildAt:
    """What `build_model` reads of a run config: the model, the input size and the seed of its fresh weights."""

    model: _WidthsModel
    input_size: tuple[int, int]
    seed: int


def config_space(setup: ModelSetup) -> ShapeSpace | None:
    """The space of a model whose builder takes `model.widths`, or None (a factory, or widths it cannot take)."""
    if setup.model.factory is not None:
        return None
    section = setup.model

    def at(w: tuple[int, ...] | None) -> _BuildAt:
        return _BuildAt(_WidthsModel(section.name, section.options, w), tuple(setup.input_size), setup.seed)

    reference = build_model(at(section.widths))
    widths = getattr(reference, "widths", None)
    if widths is None:
        return None

    def build(w: tuple[int, ...]) -> nn.Module:
        return build_model(at(tuple(w)))

    try:
        build(tuple(widths))
    except ConfigError:  # e.g. FastDepth with a ResNet encoder: its widths are not a config key
        return None
    spec = get_model_spec(section.name)
    couple = spec.couple(section.options) if spec.couple is not None else _same
    return ShapeSpace(tuple(widths), build, _model_widths, couple, "model.widths",
                      f"widths={list(widths)}")


def space_template(space: ShapeSpace, input_size: tuple[int, int]) -> WidthsTemplate | None:
    """The space's signatures tied to its slots (three probe exports, see `widths_template`), or None where that
    is not clear."""
    return widths_template(space.build, space.widths, input_size, space.couple,
                           below=space.slots == "channel groups")


@dataclass(frozen=True)
class WidthsTemplate:
    """A model's signatures with each channel count tied to width slots, for tracing-free prediction.

    `slots[i] = (in_slots, out_slots)`: the width slots whose sum a count is (one slot; two after a channel
    concatenation), or () when the count is fixed (then the traced value stands).
    """

    signatures: tuple[LayerSignature, ...]
    slots: tuple[tuple[tuple[int, ...], tuple[int, ...]], ...]

    def signatures_for(self, widths: tuple[int, ...] | list[int]) -> list[LayerSignature]:
        """The signatures of the same model built with `widths` (no tracing, no model)."""
        out = []
        for sig, (si, so) in zip(self.signatures, self.slots):
            cin = sum(widths[k] for k in si) if si else sig.in_channels
            cout = sum(widths[k] for k in so) if so else sig.out_channels
            groups = cin if sig.groups > 1 and sig.groups == sig.in_channels else sig.groups
            out.append(dataclasses.replace(sig, in_channels=cin, out_channels=cout, groups=groups))
        return out


def probe_widths(widths: tuple[int, ...], avoid: set[int], below: bool = False, seed: int = 0
                 ) -> list[int] | None:
    """Distinct channel counts, one per width slot, none in `avoid` (the counts the model has anyway).

    Small, so a probe network is cheap to export; distinct and apart from every fixed count, so a probe's count
    names its slot. Seed 0 hands them out in increasing order, other seeds at random (so that two probes'
    sums of two slots are unlikely to coincide). With `below`, each is under its slot's width (a network pruned
    to it; the narrowest slots choose first); None when a slot has none left.
    """
    rng = np.random.default_rng(seed)
    n = len(widths)
    order = sorted(range(n), key=lambda i: widths[i]) if below else list(range(n))
    limit = 5 + 4 * n + len(avoid)
    out: dict[int, int] = {}
    used = set(avoid)
    for i in order:
        pool = [v for v in range(5, widths[i] if below else limit) if v not in used]
        if not pool:
            return None
        out[i] = pool[0] if seed == 0 else int(rng.choice(pool))
        used.add(out[i])
    return [out[i] for i in range(n)]


def _slot_of(count: tuple[int, int, int], probes: tuple[list[int], list[int]]) -> tuple[int, ...] | None:
    """The slots a count comes from, seen as (actual, first probe, second probe); None where it is unclear."""
    actual, c1, c2 = count
    if c1 == actual and c2 == actual:
        return ()
    first, second = probes
    canonical: dict[tuple[int, int], int] = {}  # coupled slots carry the same counts: the first stands for all
    for i, pair in enumerate(zip(first, second)):
        canonical.setdefault(pair, i)
    slots = sorted(canonical.values())
    single = [i for i in slots if (first[i], second[i]) == (c1, c2)]
    if single:
        return (single[0],)
    pairs = [(i, j) for n, i in enumerate(slots) for j in slots[n + 1:]
             if first[i] + first[j] == c1 and second[i] + second[j] == c2]
    return pairs[0] if len(pairs) == 1 else None


def widths_template(build: Callable[[tuple[int, ...]], nn.Module], widths: tuple[int, ...],
                    input_size: tuple[int, int], couple: Callable[[list[int]], list[int]] = _same,
                    below: bool = False) -> WidthsTemplate | None:
    """Record which width slots each channel count of the model comes from, or None where that is not clear.

    The model is exported at its `widths` and at two small probe widths (distinct counts, handed out in two
    ways, coupled by `couple`, e.g. equal across a skip-add; under the widths with `below`, for a space of
    pruned networks); a count is the slot whose probe counts it has in both, or the sum of two slots (after a
    concatenation). A third probe checks the result: where the template does not reproduce it
    exactly, there is no template (a table then prices each network from its own export).
    """
    actual = trace_signatures(build(tuple(widths)), input_size)
    avoid = {c for sig in actual for c in (sig.in_channels, sig.out_channels)}
    probes = [probe_widths(widths, avoid, below, seed) for seed in (0, 1, 2)]
    if any(p is None for p in probes):
        return None
    probes = [couple(p) for p in probes]
    first, second = (trace_signatures(build(tuple(p)), input_size) for p in probes[:2])
    if not len(actual) == len(first) == len(second):
        return None
    slots = []
    for a, b, c in zip(actual, first, second):
        spec = [_slot_of(counts, (probes[0], probes[1])) for counts in
                ((a.in_channels, b.in_channels, c.in_channels), (a.out_channels, b.out_channels, c.out_channels))]
        if None in spec:
            return None
        slots.append(tuple(spec))
    template = WidthsTemplate(tuple(actual), tuple(slots))
    try:
        if template.signatures_for(probes[2]) != trace_signatures(build(tuple(probes[2])), input_size):
            return None
    except (IndexError, ValueError):
        return None
    return template
