"""The task registry: `@register_task(name, metrics=...)`, `create_task(cfg)`.

A Task is what NetAdapt fine-tunes and scores: its data splits, its loss, and `evaluate`, which returns a dict of
metrics of which `cfg.task.metric` is maximised. Third-party tasks come in through the `netadapt.tasks`
entry-point group.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol, runtime_checkable

import torch
from torch import nn
from torch.utils.data import Dataset

from netadapt.plugins.registry import Registry

__all__ = ["Task", "TaskSpec", "register_task", "get_task_spec", "list_tasks", "create_task"]

ENTRY_POINT_GROUP = "netadapt.tasks"


@runtime_checkable
class Task(Protocol):
    """What the engine needs of a task: its data, its loss, its metrics, and which metric to maximise.

    - `metric`: the name (a key of `evaluate`'s result) NetAdapt selects proposals on.
    - `higher_is_better` (optional attribute): {metric: bool}; a metric missing from it counts as higher-better.
    - `dataset(split)`: a torch Dataset of (input [3,H,W], target) pairs for "train", "val" (proposals are scored
      on it) and "test" (only the final report).
    - `loss(output, target)`: the training loss of a batch.
    - `evaluate(model, split, device)`: metrics of `model` over a whole split, as {name: float}.
    - `example_image(tensor, kind)` (optional): an image array and imshow settings for `netadapt plot --what
      examples`; `kind` is "target" or "output".

        >>> class MyTask:
        ...     metric = "acc"
        ...     def dataset(self, split): return my_datasets[split]
        ...     def loss(self, output, target): return torch.nn.functional.cross_entropy(output, target)
        ...     def evaluate(self, model, split, device="cpu", batch_size=8): return {"acc": accuracy(model, split)}
        >>> isinstance(MyTask(), netadapt.Task)
        True
    """

    metric: str

    def dataset(self, split: str) -> Dataset:
        """The (input, target) pairs of `split`: train, val or test."""
        ...

    def loss(self, output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """The loss of one batch, to minimise."""
        ...

    def evaluate(self, model: nn.Module, split: str, device: torch.device | str = "cpu",
                 batch_size: int = 8) -> dict[str, float]:
        """Metrics of `model` over all of `split`; must include `metric`."""
        ...


@dataclass(frozen=True)
class TaskSpec:
    name: str
    factory: Callable[[Any], Task]
    metrics: tuple[str, ...]


TASKS: Registry[TaskSpec] = Registry("task", "task.name", ENTRY_POINT_GROUP)


def register_task(name: str, *, metrics: tuple[str, ...]):
    """Decorator registering `factory(run_config) -> Task` under `name`, with the metric names it reports."""

    def decorator(factory: Callable[[Any], Task]) -> Callable[[Any], Task]:
        TASKS.add(name, TaskSpec(name=name, factory=factory, metrics=tuple(metrics)), replace=True)
        return factory

    return decorator


def list_tasks() -> list[str]:
    return TASKS.names()


def get_task_spec(name: str) -> TaskSpec:
    return TASKS.get(name)


def create_task(cfg: Any) -> Task:
    """The task a run config names in `task.name`, or the one `task.factory` builds (running the user's code)."""
    if getattr(cfg.task, "factory", None) is None:
        return get_task_spec(cfg.task.name).factory(cfg)
    from netadapt.errors import ConfigError
    from netadapt.plugins.factory import import_factory

    task = import_factory(cfg.task.factory, "task.factory")(cfg)
    missing = [m for m in ("dataset", "loss", "evaluate") if not callable(getattr(task, m, None))]
    if missing:
        raise ConfigError(f"task.factory: {cfg.task.factory} returned {type(task).__name__}, which lacks the Task "
                          f"method(s) {', '.join(missing)} (see netadapt.Task)")
    return task
