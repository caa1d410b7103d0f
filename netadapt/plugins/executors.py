"""Executors run a batch of independent proposal evaluations: `sequential` (default) and `ray`, others by name.

An executor calls `fn(job, shared)` for every job and yields `(job, result or exception)` as each finishes, in
any order. `shared` is what every job needs (the parent network and the run config): an executor that sends jobs
to other processes sends it once, not once per job. `fn` must be a module-level function, and jobs and `shared`
picklable, for an executor whose `remote` is true; such jobs get no task object and build it from the config.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Iterator, Protocol

from netadapt.plugins.registry import Registry

__all__ = ["Executor", "register_executor", "list_executors", "create_executor"]


class Executor(Protocol):
    """Runs `fn(job, shared)` for each job, yielding `(job, result or exception)` as each finishes.

    `remote`: whether jobs run in other processes. An exception of a job is yielded, not raised; a
    KeyboardInterrupt is raised, and closing the iterator early stops the jobs still running.
    """

    remote: bool

    def map(self, fn: Callable[[Any, Any], Any], jobs: Iterable[Any], shared: Any) -> Iterator[tuple[Any, Any]]: ...


EXECUTORS: Registry[Callable[[Any], Executor]] = Registry("executor", "executor.name", "netadapt.executors")


def register_executor(name: str, factory: Callable[[Any], Executor]) -> None:
    """Register `factory(run_config) -> Executor` under `name` (for `executor.name`)."""
    EXECUTORS.add(name, factory)


def list_executors() -> list[str]:
    """Names of every registered executor, built-in and from entry points."""
    return EXECUTORS.names()


def create_executor(cfg: Any) -> Executor:
    """The executor `executor.name` names (sequential when the config has no executor section)."""
    name = getattr(getattr(cfg, "executor", None), "name", "sequential")
    return EXECUTORS.get(name)(cfg)
