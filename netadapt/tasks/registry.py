"""The task registry: `@register_task(name, metrics=...)`, `create_task(cfg)`.

A Task is what NetAdapt fine-tunes and scores: its data splits, its loss, and `evaluate`, which returns a dict of
metrics of which `cfg.task.metric` is maximised. Third-party tasks come in through the `netadapt.tasks`
entry-point group.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata
from typing import Any, Callable, Protocol, runtime_checkable

import torch
from torch import nn
from torch.utils.data import Dataset

from netadapt.errors import ConfigError

__all__ = ["Task", "TaskSpec", "register_task", "get_task_spec", "list_tasks", "create_task"]

ENTRY_POINT_GROUP = "netadapt.tasks"


@runtime_checkable
class Task(Protocol):
    """What the engine needs of a task. `higher_is_better[m]` says which way metric m improves."""

    metric: str

    def dataset(self, split: str) -> Dataset: ...

    def loss(self, output: torch.Tensor, target: torch.Tensor) -> torch.Tensor: ...

    def evaluate(self, model: nn.Module, split: str, device: torch.device | str = "cpu",
                 batch_size: int = 8) -> dict[str, float]: ...


@dataclass(frozen=True)
class TaskSpec:
    name: str
    factory: Callable[[Any], Task]
    metrics: tuple[str, ...]


_REGISTRY: dict[str, TaskSpec] = {}
_entry_points_loaded = False


def register_task(name: str, *, metrics: tuple[str, ...]):
    """Decorator registering `factory(run_config) -> Task` under `name`, with the metric names it reports."""

    def decorator(factory: Callable[[Any], Task]) -> Callable[[Any], Task]:
        _REGISTRY[name] = TaskSpec(name=name, factory=factory, metrics=tuple(metrics))
        return factory

    return decorator


def _load_entry_points() -> None:
    global _entry_points_loaded
    if not _entry_points_loaded:
        _entry_points_loaded = True
        for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
            ep.load()


def list_tasks() -> list[str]:
    _load_entry_points()
    return sorted(_REGISTRY)


def get_task_spec(name: str) -> TaskSpec:
    _load_entry_points()
    if name not in _REGISTRY:
        raise ConfigError(f"task.name: unknown task {name!r} (registered: {', '.join(list_tasks())})")
    return _REGISTRY[name]


def create_task(cfg: Any) -> Task:
    """The task a run config names in `task.name`."""
    return get_task_spec(cfg.task.name).factory(cfg)
