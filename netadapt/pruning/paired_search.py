"""The width search on a measured oracle, and where it starts.

Each group's paired search starts at the width this machine's table says saves the step (`resource.table`), else at
the width the MAC count says does, scaled by the group's measured latency saving per unit of MAC saving at its last
chosen cut: later iterations start near the answer. Only the search's cost depends on the start, not its answer.
"""

from __future__ import annotations

import math
from typing import Callable

from torch import nn

from netadapt.latency.paired import PairedSampler
from netadapt.plugins.oracles import Oracle
from netadapt.pruning.floors import WidthFloors
from netadapt.pruning.groups import ChannelGroup, pruned_copy
from netadapt.pruning.search import WidthChoice, candidate_widths, search_width, search_width_paired

__all__ = ["PairedSearch"]


class PairedSearch:
    """Paired width searches for one run: `macs` counts MACs, `table` (or None) is this machine's latency table."""

    def __init__(self, macs: Oracle, table: Oracle | None, floors: WidthFloors, granularity: int,
                 learn: Callable[[nn.Module, ChannelGroup, int, float, float], None] | None = None):
        self.macs = macs
        self.table = table
        self.floors = floors
        self.granularity = granularity
        self.latency_per_mac: dict[str, float] = {}  # per group, learned from its last chosen cut
        self._learn = learn if learn is not None else self.learn  # what each chosen cut is reported to
        # The table's pricer of the network last priced: checking that a template reproduces a network costs an
        # export, and an iteration prices the same parent for every group it searches.
        self._priced: tuple[nn.Module, Callable[[nn.Module], float]] | None = None

    def start(self, model: nn.Module, group: ChannelGroup, required: float, macs: float) -> WidthChoice | None:
        """Where a paired search for a cut saving `required` of `model`'s latency starts: the width the table says
        saves it, else the MAC count (`macs`: `model`'s) scaled by the group's learned latency per MAC."""
        if self.table is not None:
            price = self.table_price(model)
            return search_width(model, group, price(model) * (1 - required), price, self.granularity,
                                self.floors.narrowest(group))
        mac_required = min(required / self.latency_per_mac.get(group.name, 1.0), 0.95)
        return search_width(model, group, macs * (1 - mac_required), self.macs.resource, self.granularity,
                            self.floors.narrowest(group))

    def search(self, model: nn.Module, group: ChannelGroup, required: float, sampler: PairedSampler,
               resource: float, macs: float, start: int | None) -> WidthChoice | None:
        """The widest cut of `group` that saves `required` of `model`'s latency (`resource`), measured paired by
        `sampler` from `start`; the cut chosen is reported to `learn` (by default `PairedSearch.learn`)."""
        choice = search_width_paired(model, group, required, sampler, resource, self.granularity,
                                     self.floors.narrowest(group), start)
        if choice is not None:
            self._learn(model, group, choice.width, macs, 1 - choice.resource / resource)
        return choice

    def learn(self, model: nn.Module, group: ChannelGroup, width: int, macs: float, saving: float) -> None:
        """Remember what a cut of `group` of `model` (of `macs` MACs) to `width` saved in measured latency
        (`saving`) per unit of MAC saving."""
        mac_saving = 1 - self.macs.resource(pruned_copy(model, group, width)) / macs
        if mac_saving > 0 and saving > 0:
            self.latency_per_mac[group.name] = saving / mac_saving

    def narrower(self, group: ChannelGroup, width: int) -> int | None:
        """The next width below `width` on `group`'s grid that an iteration may cut it to, or None."""
        below = candidate_widths(width, math.lcm(self.granularity, group.multiple_of), self.floors.narrowest(group))
        return below[0] if below else None

    def table_price(self, model: nn.Module) -> Callable[[nn.Module], float]:
        """The table's price of `model` and its pruned copies (its fast pricer where it has one); the last
        network's pricer is kept (the network itself is held, so it cannot be another one at the same address)."""
        if self._priced is not None and self._priced[0] is model:
            return self._priced[1]
        pricer = self.table.pricer_for(model)
        price = pricer if pricer is not None else self.table.resource
        self._priced = (model, price)
        return price

    def price(self, model: nn.Module) -> Callable[[nn.Module], float]:
        """An absolute price for `model` and its pruned copies where a measured oracle gives none: the table's,
        else MACs."""
        return self.table_price(model) if self.table is not None else self.macs.resource

    def table_saving(self, model: nn.Module, group: ChannelGroup, width: int) -> float:
        """The saving the table predicts for cutting `group` of `model` to `width`."""
        price = self.table_price(model)
        return 1.0 - price(pruned_copy(model, group, width)) / price(model)
