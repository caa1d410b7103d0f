"""An iteration's proposals: for each channel group, the largest grid width whose pruned copy of the current
network meets the iteration's target, priced by the oracle or, on a measured oracle, measured paired with the
current network. Where no group can make the step, the step is halved (up to MAX_HALVINGS times)."""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Callable

import torch
from torch import nn

from netadapt.latency.paired import PairedSampler
from netadapt.plugins.oracles import Oracle
from netadapt.pruning.floors import WidthFloors
from netadapt.pruning.groups import ChannelGroup, pruned_copy
from netadapt.pruning.paired_search import PairedSearch
from netadapt.pruning.proposal import Proposal
from netadapt.pruning.search import search_width
from netadapt.pruning.shapes import group_space
from netadapt.pruning.spread import SPREAD, spread_cut, spread_widths

__all__ = ["MAX_HALVINGS", "OraclePricer", "ProposalSearch"]

# When no group can make an iteration's step, the step is halved up to this many times (to 1/16) before the run
# stops: a sixteenth of the flagship's first step is 0.16% of the network, below the latency table's per-entry
# error and any measurement's resolution, so a smaller step would be steered by noise (docs/netadapt.md).
MAX_HALVINGS = 4


class OraclePricer:
    """The oracle's fast price for a network and its pruned copies, where it has one (a lut oracle's template).

    An oracle whose `pricer_for` takes `space` gets the channel-group shape space of the first network it is
    asked about (the reference), made once: how a table prices a model its config cannot rebuild. The last
    network's price is kept (the network itself is held, so no other one can come at its address): an iteration
    asks for its parent's up to three times, and each answer costs an export of the network.
    """

    def __init__(self, oracle: Oracle, example: torch.Tensor):
        self.oracle = oracle
        self.example = example
        self._space = None
        self._last: tuple[nn.Module, Callable[[nn.Module], float] | None] | None = None

    def __call__(self, model: nn.Module) -> Callable[[nn.Module], float] | None:
        if self._last is None or self._last[0] is not model:
            self._last = (model, self._price(model))
        return self._last[1]

    def _price(self, model: nn.Module) -> Callable[[nn.Module], float] | None:
        pricer_for = getattr(self.oracle, "pricer_for", None)
        if pricer_for is None:
            return None
        if "space" not in inspect.signature(pricer_for).parameters:
            return pricer_for(model)

        def space():
            if self._space is None:
                self._space = group_space(model, self.example)
            return self._space

        return pricer_for(model, space=space)


@dataclass(frozen=True)
class ProposalSearch:
    """What an iteration's proposals are searched with: the oracle and its fast pricer, the floors and grid, and
    on a measured oracle the paired search. `target_values` collects, with resource.targets, each proposal's value
    per target, by (iteration, group, width)."""

    oracle: Oracle
    pricer: OraclePricer
    floors: WidthFloors
    granularity: int
    paired: PairedSearch | None = None
    target_values: dict[tuple, dict[str, float]] = field(default_factory=dict)
    spread: bool = False  # netadapt.spread: one more proposal, the step spread over every group

    def propose(self, model: nn.Module, groups: list[ChannelGroup], iteration: int, target: float,
                resource: float, sampler: PairedSampler | None = None, lazy: bool = False) -> list[Proposal]:
        """For each group, the largest width whose copy of `model` (at `resource`) gets to `target`: priced by
        the oracle, or, on a measured oracle, measured paired with `model` by `sampler`. `lazy` (a measured oracle
        with screening): the width the paired search would start from, unmeasured; the screen ranks them and the
        ones it ranks first are measured (netadapt.pruning.confirmation.confirm_screened)."""
        price = None if sampler is not None else (self.pricer(model) or self._resource)
        macs = self.paired.macs.resource(model) if sampler is not None else None
        proposals = []
        for index, group in enumerate(groups):
            if sampler is not None:
                required = (resource - target) / resource
                hint = self.paired.start(model, group, required, macs)
                if lazy:
                    if hint is not None:
                        proposals.append(Proposal(iteration, group.name, index, hint.width, target))
                    continue
                choice = self.paired.search(model, group, required, sampler, resource, macs,
                                            hint.width if hint is not None else None)
            else:
                choice = search_width(model, group, target, price, self.granularity, self.floors.narrowest(group))
            if choice is None:
                continue
            if hasattr(self.oracle, "no_worse"):  # resource.targets: no target may go up
                pruned = pruned_copy(model, group, choice.width)
                if not self._no_worse(pruned, model, (iteration, group.name, choice.width)):
                    continue
            proposals.append(Proposal(iteration, group.name, index, choice.width, choice.resource))
        return proposals

    def _spread(self, model: nn.Module, groups: list[ChannelGroup], iteration: int, target: float,
                price: Callable[[nn.Module], float]) -> list[Proposal]:
        """netadapt.spread: the step taken from every group at once by one factor, if one meets `target`."""
        found = spread_widths(model, groups, self.pricer.example, price, target, self.granularity, self.floors)
        if found is None:
            return []
        widths, cost = found
        if hasattr(self.oracle, "no_worse"):
            pruned = spread_cut(model, self.pricer.example, widths, groups)[0]
            if not self._no_worse(pruned, model, (iteration, SPREAD, 0)):
                return []
        return [Proposal(iteration, SPREAD, len(groups), 0, cost, tuple(widths.items()))]

    def _no_worse(self, pruned: nn.Module, model: nn.Module, key: tuple) -> bool:
        """resource.targets: whether no target goes up from `model` to `pruned`; if so, its values are kept."""
        if not self.oracle.no_worse(pruned, model):
            return False
        self.target_values[key] = self.oracle.values(pruned)
        return True

    def propose_halving(self, model: nn.Module, groups: list[ChannelGroup], iteration: int, target: float,
                        resource: float, sampler: PairedSampler | None, lazy: bool,
                        log: Callable[[str], None]) -> tuple[list[Proposal], float]:
        """`propose`, the step halved while no group can make it; the proposals (none if even the last halving
        found none) and the target they meet."""
        proposals = self.propose(model, groups, iteration, target, resource, sampler, lazy)
        step = resource - target
        for halving in range(1, MAX_HALVINGS + 1):
            if proposals:
                break
            target = resource - step / 2 ** halving
            proposals = self.propose(model, groups, iteration, target, resource, sampler, lazy)
            if proposals:
                log(f"iteration {iteration}: no group can save {step:.4g} {self.oracle.unit}; step halved "
                    f"to {step / 2 ** halving:.4g} {self.oracle.unit}")
        if self.spread and sampler is None:  # at the step the groups could make: the two kinds compete alike
            proposals += self._spread(model, groups, iteration, target, self.pricer(model) or self._resource)
        return proposals, target

    def _resource(self, model: nn.Module) -> float:
        return float(self.oracle.resource(model))
