"""Several targets at once (`resource.targets`): a TX2 table, this CPU's table, a MAC cap, each with its budget.

The engine steers by one number: how far the network is from its budgets, the largest of each target's resource
over its budget (`x budget`; 1.0 means the worst target is exactly at its budget). The run stops when that is at
most 1, when every budget is met. Each iteration's step is a reduction of that number, so a proposal must bring
the target furthest from its budget down by the step (and any target that was as far down too); a proposal that
raises any target above where it was is not a proposal (`no_worse`). Budgets are resolved against the reference
network (`bind`): a fraction of its resource on that target, or an amount in the target's unit.
"""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass
from typing import Any, Callable

from torch import nn

from netadapt.errors import ConfigError
from netadapt.plugins.oracles import ORACLES, oracle_target, register_oracle
from netadapt.runs.budget import parse_budget

__all__ = ["Target", "TargetSet"]


@dataclass(frozen=True)
class Target:
    name: str
    oracle: Any
    budget: Any  # netadapt.runs.budget.Budget


class TargetSet:
    """The oracle of a multi-target run: `resource(model)` = max over targets of resource / budget."""

    name = "targets"
    unit = "x budget"
    fixed_budget = 1.0  # the engine's budget in this unit: every target at or under its own

    def __init__(self, targets: list[Target]):
        if not targets:
            raise ConfigError("resource.targets: empty; give at least one target, or use resource.oracle")
        self.targets = list(targets)
        self.initial: dict[str, float] | None = None
        self.budgets: dict[str, float] | None = None

    @property
    def target(self) -> str:
        return "; ".join(f"{t.name}: {oracle_target(t.oracle) or t.oracle.name}" for t in self.targets)

    def bind(self, reference: nn.Module) -> None:
        """Resolve every budget against the reference network."""
        self.initial = {t.name: float(t.oracle.resource(reference)) for t in self.targets}
        self.budgets = {}
        for t in self.targets:
            try:
                self.budgets[t.name] = t.budget.resolve(self.initial[t.name], t.oracle.unit)
            except ConfigError as err:
                raise ConfigError(str(err).replace("resource.budget", f"budget of target {t.name!r}")) from None

    def _bound(self) -> dict[str, float]:
        if self.budgets is None:
            raise ConfigError("resource.targets: the budgets are not resolved yet (bind the reference network "
                              "first)")
        return self.budgets

    def values(self, model: nn.Module) -> dict[str, float]:
        """Each target's resource of `model`, in its own unit."""
        return {t.name: float(t.oracle.resource(model)) for t in self.targets}

    def ratio(self, values: dict[str, float]) -> float:
        budgets = self._bound()
        return max(values[name] / budgets[name] for name in budgets)

    def resource(self, model: nn.Module) -> float:
        return self.ratio(self.values(model))

    def no_worse(self, candidate: nn.Module, parent: nn.Module) -> bool:
        """Whether `candidate` is at most `parent` on every target."""
        before, after = self.values(parent), self.values(candidate)
        return all(after[n] <= before[n] * (1 + 1e-9) for n in before)

    def pricer_for(self, model: nn.Module, space: Callable | None = None) -> Callable[[nn.Module], float] | None:
        """Each target's fast price where it has one (a table's template), its plain resource otherwise."""
        prices = []
        for t in self.targets:
            pricer_for = getattr(t.oracle, "pricer_for", None)
            price = None
            if pricer_for is not None:
                takes_space = "space" in inspect.signature(pricer_for).parameters
                price = pricer_for(model, space=space) if takes_space else pricer_for(model)
            prices.append((t.name, price or t.oracle.resource))
        budgets = self._bound()
        return lambda m: max(float(price(m)) / budgets[name] for name, price in prices)

    def summary(self, before: nn.Module, after: nn.Module) -> list[dict]:
        """Per target: name, unit, what it prices, before, after, budget and whether it is met."""
        budgets, first, last = self._bound(), self.values(before), self.values(after)
        return [{"name": t.name, "oracle": t.oracle.name, "unit": t.oracle.unit, "target": oracle_target(t.oracle),
                 "before": first[t.name], "after": last[t.name], "budget": budgets[t.name],
                 "met": last[t.name] <= budgets[t.name]} for t in self.targets]

    def breakdown(self, model: nn.Module) -> None:
        return None


def _target_config(cfg: Any, t: Any) -> Any:
    r = cfg.resource
    resource = dataclasses.replace(
        r, oracle=t.oracle, table=t.table if t.table is not None else r.table, budget=t.budget, targets=(),
        backend=t.backend or r.backend, device=t.device or r.device, threads=t.threads or r.threads)
    return dataclasses.replace(cfg, resource=resource)


@register_oracle("targets")
def _targets(cfg: Any) -> TargetSet:
    return TargetSet([Target(t.name, ORACLES.get(t.oracle)(_target_config(cfg, t)), parse_budget(t.budget))
                      for t in cfg.resource.targets])
