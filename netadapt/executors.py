"""Executors run a batch of independent proposal evaluations: `sequential` (default) here, others by name."""

from __future__ import annotations

from typing import Any, Callable, Iterable, Iterator, Protocol

__all__ = ["Executor", "SequentialExecutor", "register_executor", "create_executor"]


class Executor(Protocol):
    """Runs `fn(job)` for each job, yielding `(job, result or exception)` as each finishes."""

    def map(self, fn: Callable[[Any], Any], jobs: Iterable[Any]) -> Iterator[tuple[Any, Any]]: ...


class SequentialExecutor:
    """One job after another in this process; an exception is returned as the job's result, not raised."""

    def map(self, fn, jobs):
        for job in jobs:
            try:
                yield job, fn(job)
            except KeyboardInterrupt:
                raise
            except Exception as err:  # a failed proposal is recorded, and the iteration goes on
                yield job, err


_REGISTRY: dict[str, Callable[[Any], Executor]] = {"sequential": lambda cfg: SequentialExecutor()}


def register_executor(name: str, factory: Callable[[Any], Executor]) -> None:
    _REGISTRY[name] = factory


def create_executor(cfg: Any) -> Executor:
    from netadapt.errors import ConfigError

    name = getattr(getattr(cfg, "executor", None), "name", "sequential")
    if name not in _REGISTRY:
        raise ConfigError(f"executor.name: unknown executor {name!r} (available: {', '.join(sorted(_REGISTRY))})")
    return _REGISTRY[name](cfg)
