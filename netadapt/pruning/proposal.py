"""A proposal and the job that fine-tunes and scores it: the unit of work an executor runs.

`evaluate_proposal(job, context)` is a module-level function of picklable arguments, so the sequential executor
and a Ray worker run the very same code. The context is what all proposals of an iteration share (the parent
network, the run config) and is sent once per iteration; a job is small (one group, one width, one seed). A job
that runs in another process gets no task object: it builds the task from the config (`task.name` or
`task.factory`), which builds its data from `data:`, once per process.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from netadapt.errors import ConfigError
from netadapt.plugins.tasks import create_task
from netadapt.pruning.batchnorm import scored_statistics
from netadapt.pruning.finetune import finetune, resolve_device
from netadapt.pruning.groups import ChannelGroup, keep_indices, pruned_copy
from netadapt.pruning.spread import spread_cut
from netadapt.runs.config import RunConfig, dump_config

__all__ = ["Proposal", "ProposalJob", "IterationContext", "ProposalOutcome", "proposal_seed", "evaluate_proposal",
           "config_task", "check_config_task"]


@dataclass(frozen=True)
class Proposal:
    """One candidate of an iteration: `group` pruned to `width`, costing `resource`. A spread step
    (`netadapt.spread`) is group `SPREAD`, width 0, its index after the channel groups', and `widths` every
    group's width after it."""

    iteration: int
    group: str
    group_index: int
    width: int
    resource: float
    widths: tuple[tuple[str, int], ...] = ()

    def network(self, parent: nn.Module, group: ChannelGroup | None, example: torch.Tensor,
                groups: list[ChannelGroup] | None = None) -> nn.Module:
        """A copy of `parent` cut as this proposal says (by L2 norm); `group` is its channel group, None for a
        spread step (`groups`: the parent's channel groups, where the caller has them)."""
        if self.widths:
            return spread_cut(parent, example, dict(self.widths), groups)[0]
        return pruned_copy(parent, group, self.width)

    def kept_cut(self, parent: nn.Module, groups: list[ChannelGroup], example: torch.Tensor) -> tuple[nn.Module, list]:
        """The kept proposal's network cut from `parent` (its weights still to be loaded), and what the prune
        history records of it: the kept channel indices, or a spread step's cuts in order."""
        if self.widths:
            return spread_cut(parent, example, dict(self.widths), groups)
        kept = keep_indices(parent, groups[self.group_index], self.width)
        return pruned_copy(parent, groups[self.group_index], kept), kept


@dataclass(frozen=True)
class ProposalJob:
    """One proposal to fine-tune and score: the group to prune (names and channel maps, no modules), the seed, and
    the fine-tune's length if not `short_term.steps` (the longer one of `netadapt.refine`)."""

    proposal: Proposal
    group: ChannelGroup | None = field(repr=False)  # None for a spread step
    seed: int
    steps: int | None = None


@dataclass(frozen=True)
class IterationContext:
    """What every proposal of an iteration needs. `task` is None for jobs run elsewhere: they build it from
    `config`."""

    parent: nn.Module = field(repr=False)
    config: RunConfig = field(repr=False)
    task: Any = field(default=None, repr=False)


@dataclass(frozen=True)
class ProposalOutcome:
    """The val metrics of a fine-tuned proposal, and the network itself (on the CPU, to travel back)."""

    metrics: dict[str, float]
    model: nn.Module = field(repr=False)
    seconds: float


def proposal_seed(run_seed: int, iteration: int, group_index: int) -> int:
    """The seed of the short-term fine-tune of `iteration`'s proposal for the group at `group_index`."""
    return (run_seed * 1_000_003 + iteration * 1_009 + group_index) % (2**31)


def evaluate_proposal(job: ProposalJob, context: IterationContext) -> ProposalOutcome:
    """Prune a copy of the parent (L2 norm), short-term fine-tune it with the job's seed (distilling from the
    parent where `short_term.distill` says so) for the job's steps, re-estimate its BatchNorm statistics where
    `netadapt.reestimate_bn` says so, score it on `val`."""
    start = time.perf_counter()
    cfg = context.config
    task = context.task if context.task is not None else config_task(cfg)
    device = resolve_device(cfg.device)
    example = torch.zeros(1, 3, *cfg.input_size, device=device)
    model = job.proposal.network(context.parent, job.group, example)
    recipe = cfg.netadapt.short_term
    if job.steps is not None:
        recipe = dataclasses.replace(recipe, steps=job.steps)
    finetune(model, task, recipe, device=device, seed=job.seed, workers=cfg.data.workers, progress=False,
             teacher=context.parent)
    scored_statistics(model, task, cfg, device)
    metrics = task.evaluate(model, "val", device=device)
    return ProposalOutcome(metrics=metrics, model=model.cpu(), seconds=time.perf_counter() - start)


_config_tasks: dict[str, Any] = {}


def config_task(cfg: RunConfig) -> Any:
    """The task `cfg` builds, built once per process and config (a worker renders or reads its data once)."""
    key = dump_config(cfg)
    if key not in _config_tasks:
        _config_tasks.clear()  # one run at a time per process: drop the previous run's data
        _config_tasks[key] = create_task(cfg)
    return _config_tasks[key]


def check_config_task(task: Any, cfg: RunConfig) -> None:
    """Refuse a task that jobs run elsewhere could not rebuild: the one the config builds must be of its type."""
    source = f"task.factory={cfg.task.factory}" if cfg.task.factory else f"task.name={cfg.task.name}"
    try:
        built = create_task(cfg)
    except Exception as err:
        raise ConfigError(f"executor.name={cfg.executor.name}: workers build the task from the config, and "
                          f"{source} fails here: {err}") from None
    if type(built) is not type(task):
        raise ConfigError(
            f"executor.name={cfg.executor.name}: workers build the task from the config, and {source} builds "
            f"{type(built).__name__}, not the {type(task).__name__} given to NetAdapt; set task.factory to "
            f"'module:function' building yours from the run config (importable on every worker), or use "
            f"executor.name=sequential"
        )
