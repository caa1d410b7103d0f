"""The built-in executors: `sequential` (one proposal after another in this process) and `ray` (netadapt[ray])."""

from __future__ import annotations

from typing import Any

from netadapt.plugins.executors import Executor, register_executor

__all__ = ["SequentialExecutor"]


class SequentialExecutor:
    """One job after another in this process; an exception is returned as the job's result, not raised."""

    remote = False

    def map(self, fn, jobs, shared):
        for job in jobs:
            try:
                yield job, fn(job, shared)
            except KeyboardInterrupt:
                raise
            except Exception as err:  # a failed proposal is recorded, and the iteration goes on
                yield job, err


def _ray_executor(cfg: Any) -> Executor:
    from netadapt.pruning.ray_executor import RayExecutor  # needs the optional extra netadapt[ray]; imported on use

    return RayExecutor(cfg.executor, device=cfg.device)


register_executor("sequential", lambda cfg: SequentialExecutor())
register_executor("ray", _ray_executor)
