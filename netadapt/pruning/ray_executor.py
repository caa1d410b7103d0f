"""The `ray` executor: each proposal's fine-tune and evaluation runs as a Ray task (extra `netadapt[ray]`).

What every job shares (the parent network, the run config) goes into Ray's in-memory object store once per
iteration; each task is given a reference to it, and its pruned, fine-tuned network comes back the same way.
Nothing is written to disk. A task takes `executor.num_cpus` CPUs (also its torch thread count, so workers do not
oversubscribe cores) and `executor.num_gpus` GPUs. At most as many tasks are in flight as the cluster has room
for, so a task starts when it is submitted and `executor.timeout_s` counts its running time. A task whose worker
or node dies, or that runs past the timeout (it is then killed), is submitted again up to `executor.max_retries`
times and then reported as failed; a task that raises is reported at once, as the sequential executor does, since
it would raise again. Dead workers and nodes are detected by Ray itself, so the run never waits on them.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections import deque
from typing import Any, Callable, Iterable, Iterator

import torch

from netadapt.errors import ConfigError, RunError
from netadapt.runs.config import ExecutorConfig

__all__ = ["RayExecutor", "ProposalLost", "POLL_S"]

log = logging.getLogger(__name__)

POLL_S = 1.0  # how often the driver looks at the clock while it waits for tasks (timeouts, Ctrl-C)


class ProposalLost(RunError):
    """A job whose worker died, or that ran past `executor.timeout_s`, on every attempt."""


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ConfigError("executor.name=ray: Ray is not installed; pip install 'netadapt[ray]' (on the driver and "
                          "on every worker node), or use executor.name=sequential") from None
    return ray


def _run_job(fn: Callable[[Any, Any], Any], job: Any, shared: Any, threads: int, gpus: float) -> Any:
    """On the worker: `fn(job, shared)` with `threads` torch threads (Ray has resolved `shared` already)."""
    if not gpus:
        # Ray (2.61) leaves the GPUs visible to a task that asked for none; `device: auto` must not take one.
        os.environ["CUDA_VISIBLE_DEVICES"] = ""
    torch.set_num_threads(threads)
    return fn(job, shared)


class _Lost:
    """A task's worker or node died, or it timed out: worth another attempt."""

    def __init__(self, reason: str):
        self.reason = reason


class RayExecutor:
    """Proposals as Ray tasks; joins the Ray instance this process already has, or starts or joins one by
    `executor.address` on first use, and stops only an instance it started (`close`)."""

    remote = True

    def __init__(self, cfg: ExecutorConfig, device: str = "auto"):
        if device == "cuda" and cfg.num_gpus == 0:
            raise ConfigError("executor.num_gpus: 0, but device=cuda; a proposal task that reserves no GPU runs on "
                              "the CPU: set executor.num_gpus (1, or a fraction such as 0.5 to share one), or "
                              "device=cpu")
        _import_ray()  # fail now, with the install hint, rather than at the first iteration
        self.cfg = cfg
        self._started = False
        self._remote = None

    # ----- the Ray instance -------------------------------------------------------------------------------------
    def _connect(self):
        ray = _import_ray()
        if not ray.is_initialized():
            main_thread = threading.current_thread() is threading.main_thread()
            sigterm = signal.getsignal(signal.SIGTERM) if main_thread else None
            try:
                # address None: RAY_ADDRESS (as `ray job submit` sets it), else a new local instance
                ray.init(address=self.cfg.address, logging_level=logging.WARNING)
            except ConnectionError as err:
                raise ConfigError(f"executor.address={self.cfg.address}: no Ray cluster to join ({err}); start one "
                                  f"with `ray start --head`, or set executor.address to its HOST:PORT") from None
            finally:
                if callable(sigterm):  # ray.init replaces SIGTERM's handler with sys.exit: keep the caller's
                    signal.signal(signal.SIGTERM, sigterm)
            self._started = True
        if self._remote is None:
            self._remote = ray.remote(_run_job)
        return ray

    def close(self) -> None:
        """Stop the Ray instance if this executor started it; a later `map` starts a new one."""
        if self._started:
            _import_ray().shutdown()
            self._started = False
        self._remote = None

    def _slots(self, ray) -> int:
        """How many tasks fit on the cluster's live nodes at once (each node holds whole tasks only)."""
        slots = 0
        for node in ray.nodes():
            if not node.get("Alive"):
                continue
            have = node.get("Resources", {})
            fit = int(have.get("CPU", 0) // self.cfg.num_cpus)
            if self.cfg.num_gpus > 0:
                fit = min(fit, int(have.get("GPU", 0) // self.cfg.num_gpus))
            slots += fit
        return slots

    def _no_room(self, ray) -> str:
        largest = max((n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")),
                      key=lambda r: (r.get("CPU", 0), r.get("GPU", 0)), default={})
        return (f"no live node of the Ray cluster has executor.num_cpus={self.cfg.num_cpus} CPUs and "
                f"executor.num_gpus={self.cfg.num_gpus:g} GPUs free to give one proposal (largest node: "
                f"{largest.get('CPU', 0):g} CPUs, {largest.get('GPU', 0):g} GPUs)")

    # ----- running jobs -----------------------------------------------------------------------------------------
    def map(self, fn: Callable[[Any, Any], Any], jobs: Iterable[Any], shared: Any) -> Iterator[tuple[Any, Any]]:
        ray = self._connect()
        waiting = deque((job, 1) for job in jobs)  # (job, attempt), attempts counted from 1
        if not waiting:
            return
        if self._slots(ray) == 0:
            raise ConfigError(f"{self._no_room(ray)}; lower executor.num_cpus or executor.num_gpus, or add a node")
        task = self._remote.options(num_cpus=self.cfg.num_cpus, num_gpus=self.cfg.num_gpus, max_retries=0,
                                    retry_exceptions=False)
        shared_ref = ray.put(shared)
        running: dict[Any, tuple[Any, int, float]] = {}  # ref -> (job, attempt, submitted at)
        try:
            while waiting or running:
                if waiting:
                    slots = self._slots(ray)
                    if slots == 0 and not running:
                        raise RunError(f"{self._no_room(ray)} any more; resume the run (--resume) once the "
                                       f"cluster is back")
                    while waiting and len(running) < slots:
                        job, attempt = waiting.popleft()
                        ref = task.remote(fn, job, shared_ref, self.cfg.num_cpus, self.cfg.num_gpus)
                        running[ref] = (job, attempt, time.monotonic())
                ready, _ = ray.wait(list(running), num_returns=1, timeout=self._wait_s(running))
                for ref in ready:
                    job, attempt, _ = running.pop(ref)
                    outcome = self._collect(ray, ref)
                    if isinstance(outcome, _Lost):
                        outcome = self._retry_or_fail(waiting, job, attempt, outcome.reason)
                        if outcome is None:
                            continue
                    yield job, outcome
                for ref in self._overdue(running):
                    ray.cancel(ref, force=True)  # kills the worker process: a hung fine-tune holds its cores
                    job, attempt, _ = running.pop(ref)
                    outcome = self._retry_or_fail(waiting, job, attempt,
                                                  f"ran past executor.timeout_s={self.cfg.timeout_s:g} s")
                    if outcome is not None:
                        yield job, outcome
        except ray.exceptions.RayError as err:  # the driver lost the cluster itself
            raise RunError(f"lost the Ray cluster ({type(err).__name__}: {err}); resume the run (--resume) once it "
                           f"is back") from None
        finally:  # done, failed, interrupted (Ctrl-C) or closed early: nothing is left running
            for ref in running:
                ray.cancel(ref, force=True)

    def _wait_s(self, running: dict) -> float:
        if self.cfg.timeout_s is None:
            return POLL_S
        first_deadline = min(started for _, _, started in running.values()) + self.cfg.timeout_s
        return max(0.0, min(POLL_S, first_deadline - time.monotonic()))

    def _overdue(self, running: dict) -> list:
        if self.cfg.timeout_s is None:
            return []
        now = time.monotonic()
        return [ref for ref, (_, _, started) in running.items() if now - started > self.cfg.timeout_s]

    @staticmethod
    def _collect(ray, ref) -> Any:
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as err:  # the job raised: reported as is, as in the sequential executor
            cause = getattr(err, "cause", None)
            return cause if isinstance(cause, Exception) else err
        except ray.exceptions.RayError as err:  # its worker or node died, or its result was lost
            first_line = (str(err).strip().splitlines() or [""])[0]
            return _Lost(f"its worker died ({type(err).__name__}: {first_line})")

    def _retry_or_fail(self, waiting: deque, job: Any, attempt: int, reason: str) -> ProposalLost | None:
        """Queue the job again (None) or, past executor.max_retries, the error to report for it."""
        if attempt <= self.cfg.max_retries:
            log.warning("proposal task, attempt %d of %d: %s; submitting it again", attempt,
                        self.cfg.max_retries + 1, reason)
            waiting.appendleft((job, attempt + 1))
            return None
        return ProposalLost(f"{reason} on all {attempt} attempts; raise executor.max_retries, or executor.timeout_s "
                            f"if a fine-tune needs longer (the Ray logs are under /tmp/ray/session_latest/logs)")
