"""The model registry: `@register_model(name, options=...)`, `build_model(cfg)`, `list_models()`.

A registered model is a builder `build(options, widths, input_size) -> nn.Module` plus a frozen dataclass of
its own config keys (`options`), which the config loader validates under `model:`. Third-party models come in
through the `netadapt.models` entry-point group.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable

from netadapt.plugins.registry import Registry

__all__ = ["ModelSpec", "register_model", "get_model_spec", "list_models", "build_model"]

ENTRY_POINT_GROUP = "netadapt.models"


@dataclass(frozen=True)
class ModelSpec:
    """What the registry knows of a model: how to build it and which config keys it takes."""

    name: str
    build: Callable[..., Any]
    options: type
    check: Callable[[Any, tuple[int, ...] | None, tuple[int, int]], None] | None = None
    # options -> function making a widths list valid (equal widths across adds); for models built from widths
    couple: Callable[[Any], Callable[[list[int]], list[int]]] | None = None


MODELS: Registry[ModelSpec] = Registry("model", "model.name", ENTRY_POINT_GROUP)


def register_model(name: str, *, options: type, check: Callable | None = None, couple: Callable | None = None):
    """Decorator registering `build(options, widths, input_size)` under `name`.

    `check(options, widths, input_size)` raises ConfigError for a bad combination; `couple(options)` returns a
    function that makes a widths list valid for the model (build-lut draws random pruned shapes through it).
    """
    if not dataclasses.is_dataclass(options):
        raise TypeError("register_model: options must be a dataclass type")

    def decorator(build: Callable) -> Callable:
        MODELS.add(name, ModelSpec(name=name, build=build, options=options, check=check, couple=couple))
        return build

    return decorator


def list_models() -> list[str]:
    """Names of every registered model, built-in and from entry points."""
    return MODELS.names()


def get_model_spec(name: str) -> ModelSpec:
    return MODELS.get(name)


def build_model(cfg: Any):
    """Build the model a run config (or its `model` section) describes, with fresh weights.

    Fresh weights are drawn from torch's generator seeded with the run's `seed` (0 for a bare model section), so
    one config gives one network in every process; the caller's generator state is left as it was. Loading
    `model.checkpoint` is `netadapt.create_model`'s part (netadapt.runs.checkpoint): models know no checkpoints.
    """
    import torch

    model_cfg = getattr(cfg, "model", cfg)
    input_size = tuple(getattr(cfg, "input_size", (224, 224)))
    with torch.random.fork_rng(devices=[]):
        torch.default_generator.manual_seed(getattr(cfg, "seed", 0))  # the CPU generator, restored on exit
        if model_cfg.factory is not None:
            return _build_from_factory(cfg, model_cfg)
        spec = get_model_spec(model_cfg.name)
        if spec.check is not None:
            spec.check(model_cfg.options, model_cfg.widths, input_size)
        return spec.build(model_cfg.options, model_cfg.widths, input_size)


def _build_from_factory(cfg: Any, model_cfg: Any):
    """`model.factory`: import the user's function and call it with the run config (this runs the user's code)."""
    from torch import nn

    from netadapt.errors import ModelError
    from netadapt.plugins.factory import import_factory

    if cfg is model_cfg:
        raise ModelError(f"model.factory: {model_cfg.factory} is called with the whole run config; pass the run "
                         f"config, not its model section")
    model = import_factory(model_cfg.factory, "model.factory")(cfg)
    if not isinstance(model, nn.Module):
        raise ModelError(f"model.factory: {model_cfg.factory} returned {type(model).__name__}, not a torch nn.Module")
    return model
