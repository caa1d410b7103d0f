"""A finished run's iteration networks rebuilt from its reference, history.csv and widths.json, without the search.

Each iteration kept one proposal: its parent cut to the chosen width by L2 norm and short-term fine-tuned with that
proposal's seed (for history.csv's `fine_tune_steps` where `netadapt.refine` kept a longer fine-tune), which is
the job the run ran for it (`evaluate_proposal`). Running those jobs again, one per
iteration, gives every iteration's network back for one short-term fine-tune each: the networks of iterations
whose checkpoints a run did not keep. Each replayed step is checked against the run: the same kept channels as
widths.json records, and the same val score as history.csv (the check that the replay is still on the run's
path; a different thread count or BLAS can move the last digits).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterator

import torch
from torch import nn

from netadapt.errors import RunError
from netadapt.pruning.groups import channel_groups, keep_indices
from netadapt.pruning.proposal import IterationContext, Proposal, ProposalJob, evaluate_proposal, proposal_seed
from netadapt.pruning.spread import SPREAD, is_spread, spread_cut
from netadapt.runs.config import RunConfig

__all__ = ["ReplayedIteration", "replay_iterations"]


@dataclass(frozen=True)
class ReplayedIteration:
    """Iteration `iteration`'s kept network, its val metrics, and the val metric the run recorded for it."""

    iteration: int
    group: str
    width: int
    model: nn.Module = field(repr=False)
    metrics: dict[str, float] = field(repr=False)
    recorded: float

    def gap(self, metric: str) -> float:
        """How far the replayed val metric is from the run's."""
        return abs(self.metrics[metric] - self.recorded)


def replay_iterations(reference: nn.Module, cfg: RunConfig, task: Any, history: list[dict], prune_history: list,
                      example: torch.Tensor, last: int, tolerance: float = 1e-4) -> Iterator[ReplayedIteration]:
    """Replay iterations 0..`last` of a run of `cfg` on `reference`, yielding each kept network in turn.

    `history` is history.csv's rows, `prune_history` widths.json's ([group, width, kept indices] per iteration).
    A step whose kept channels differ from the run's, or whose val metric is more than `tolerance` from the run's,
    has left the run's path: a RunError naming the iteration.
    """
    if last >= len(history):
        raise RunError(f"iteration {last}: the run has {len(history)} iterations (0..{len(history) - 1})")
    if len(prune_history) < len(history):
        raise RunError(f"widths.json records {len(prune_history)} pruning steps for {len(history)} iterations in "
                       f"history.csv: not the same run")
    metric = task.metric
    current = reference
    for iteration in range(last + 1):
        row = history[iteration]
        groups = channel_groups(current, example, exclude=cfg.netadapt.exclude)
        proposal, group = _kept_proposal(current, groups, row, prune_history[iteration], example)
        steps = row.get("fine_tune_steps")  # a refined pick (netadapt.refine) was fine-tuned longer
        job = ProposalJob(proposal, group, proposal_seed(cfg.seed, iteration, proposal.group_index),
                          int(steps) if steps not in (None, "") else None)
        name, width = proposal.group, proposal.width
        outcome = evaluate_proposal(job, IterationContext(parent=current, config=cfg, task=task))
        step = ReplayedIteration(iteration, name, width, outcome.model.eval(), outcome.metrics,
                                 float(row[f"val_{metric}"]))
        if step.gap(metric) > tolerance:
            raise RunError(f"iteration {iteration}: the replayed network scores val {metric} "
                           f"{outcome.metrics[metric]:.6f}, the run recorded {step.recorded:.6f} (more than "
                           f"{tolerance:g} apart): the replay has left the run's path")
        yield step
        current = step.model


def _kept_proposal(current: nn.Module, groups: list, row: dict, entry: list,
                   example: torch.Tensor) -> tuple[Proposal, object]:
    """The proposal iteration `row` kept, rebuilt on `current`, and its channel group (None for a spread step),
    checked to keep the channels widths.json's `entry` records."""
    iteration, name, width = int(row["iteration"]), row["group"], int(row["width"])
    if is_spread(name):
        widths = tuple((cut[0], int(cut[1])) for cut in entry[2])
        cuts = spread_cut(current, example, dict(widths), groups)[1]
        if [[c[0], int(c[1]), [int(i) for i in c[2]]] for c in cuts] != [
                [c[0], int(c[1]), [int(i) for i in c[2]]] for c in entry[2]]:
            raise RunError(f"iteration {iteration}: the spread step keeps other channels than the run did "
                           f"(widths.json): the replay has left the run's path")
        return Proposal(iteration, SPREAD, len(groups), 0, float(row["resource"]), widths), None
    index = next((i for i, g in enumerate(groups) if g.name == name), None)
    if index is None:
        raise RunError(f"iteration {iteration}: the run pruned group {name!r}, which this network does not have "
                       f"(groups: {', '.join(g.name for g in groups)})")
    kept = [int(i) for i in keep_indices(current, groups[index], width)]
    if kept != [int(i) for i in entry[2]]:
        raise RunError(f"iteration {iteration}: cutting {name} to {width} keeps other channels than the run "
                       f"did (widths.json): the replay has left the run's path")
    return Proposal(iteration, name, index, width, float(row["resource"])), groups[index]
