"""The oracle registry: `@register_oracle(name)`, `create_oracle(cfg)`, `list_oracles()`.

An oracle measures one resource of a network (MACs, weights, latency) as a float in its `unit`; the engine
never needs to know which one it holds. Third-party oracles come in through the `netadapt.oracles`
entry-point group.
"""

from __future__ import annotations

from importlib import metadata
from typing import Any, Callable, Protocol, runtime_checkable

from torch import nn

from netadapt.errors import ConfigError

__all__ = ["Oracle", "register_oracle", "create_oracle", "list_oracles"]

ENTRY_POINT_GROUP = "netadapt.oracles"


@runtime_checkable
class Oracle(Protocol):
    """Measures one resource of a model. `breakdown` gives per-layer values where the oracle has them."""

    name: str
    unit: str

    def resource(self, model: nn.Module) -> float: ...

    def breakdown(self, model: nn.Module) -> dict[str, float] | None: ...


_REGISTRY: dict[str, Callable[[Any], Oracle]] = {}
_entry_points_loaded = False


def register_oracle(name: str):
    """Decorator registering a factory `factory(run_config) -> Oracle` under `name`."""

    def decorator(factory: Callable[[Any], Oracle]) -> Callable[[Any], Oracle]:
        if name in _REGISTRY and _REGISTRY[name] is not factory:
            raise ValueError(f"oracle {name!r} is already registered")
        _REGISTRY[name] = factory
        return factory

    return decorator


def _load_entry_points() -> None:
    global _entry_points_loaded
    if not _entry_points_loaded:
        _entry_points_loaded = True
        for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
            ep.load()


def list_oracles() -> list[str]:
    _load_entry_points()
    return sorted(_REGISTRY)


def create_oracle(cfg: Any, name: str | None = None) -> Oracle:
    """The oracle a run config names in `resource.oracle` (or `name`, to override it)."""
    name = name or cfg.resource.oracle
    if name not in list_oracles():
        raise ConfigError(f"resource.oracle: unknown oracle {name!r} (registered: {', '.join(list_oracles())})")
    return _REGISTRY[name](cfg)
