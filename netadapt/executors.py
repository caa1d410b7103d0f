"""Executors run a batch of independent proposal evaluations: `sequential` (default) here, others by name."""

from __future__ import annotations

from typing import Any, Callable, Iterable, Iterator, Protocol

from netadapt.registry import Registry

__all__ = ["Executor", "SequentialExecutor", "register_executor", "list_executors", "create_executor"]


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


EXECUTORS: Registry[Callable[[Any], Executor]] = Registry("executor", "executor.name", "netadapt.executors")
EXECUTORS.add("sequential", lambda cfg: SequentialExecutor())


def register_executor(name: str, factory: Callable[[Any], Executor]) -> None:
    EXECUTORS.add(name, factory)


def list_executors() -> list[str]:
    """Names of every registered executor, built-in and from entry points."""
    return EXECUTORS.names()


def create_executor(cfg: Any) -> Executor:
    """The executor `executor.name` names (sequential when the config has no executor section)."""
    name = getattr(getattr(cfg, "executor", None), "name", "sequential")
    return EXECUTORS.get(name)(cfg)
