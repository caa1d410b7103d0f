"""The oracle registry: `@register_oracle(name)`, `create_oracle(cfg)`, `list_oracles()`.

An oracle measures one resource of a network (MACs, weights, latency) as a float in its `unit`; the engine
never needs to know which one it holds. Third-party oracles come in through the `netadapt.oracles`
entry-point group.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol, runtime_checkable

from torch import nn

from netadapt.plugins.registry import Registry

__all__ = ["Oracle", "register_oracle", "create_oracle", "list_oracles", "oracle_target"]

ENTRY_POINT_GROUP = "netadapt.oracles"


@runtime_checkable
class Oracle(Protocol):
    """Measures one resource of a model. `breakdown` gives per-layer values where the oracle has them.

    An oracle may also offer `pricer_for(model) -> Callable | None`: a faster function giving the same value as
    `resource` for `model` and every network pruned from it (the width search calls it on each probe), or None
    where it cannot promise that, and `target`: the device and runtime it prices, in words (a latency table's
    device, or this machine for measured latency); counting oracles have none.
    """

    name: str
    unit: str

    def resource(self, model: nn.Module) -> float: ...

    def breakdown(self, model: nn.Module) -> dict[str, float] | None: ...


ORACLES: Registry[Callable[[Any], Oracle]] = Registry("oracle", "resource.oracle", ENTRY_POINT_GROUP)


def register_oracle(name: str):
    """Decorator registering a factory `factory(run_config) -> Oracle` under `name`."""

    def decorator(factory: Callable[[Any], Oracle]) -> Callable[[Any], Oracle]:
        ORACLES.add(name, factory)
        return factory

    return decorator


def list_oracles() -> list[str]:
    return ORACLES.names()


def create_oracle(cfg: Any, name: str | None = None) -> Oracle:
    """The oracle a run config names in `resource.oracle` (or `name`, to override it).

        >>> oracle = netadapt.create_oracle(cfg)              # e.g. the lut oracle and its table
        >>> oracle.resource(model), oracle.unit
        (3.91..., 'ms')
        >>> netadapt.create_oracle(cfg, "macs").resource(model)   # MACs at the config's input size
    """
    if name is None and getattr(cfg.resource, "targets", ()):
        name = "targets"  # resource.targets: the set of them (netadapt.runs.targets)
    return ORACLES.get(name or cfg.resource.oracle)(cfg)


def oracle_target(oracle: Oracle) -> str | None:
    """The oracle's `target` (the device it prices, in words), or None for one that counts (MACs, weights)."""
    target = getattr(oracle, "target", None)
    return target if isinstance(target, str) and target else None
