"""Fine-tuning and scoring an iteration's proposals on the executor.

Each finished proposal gets a proposals.csv row, and the best so far has its network in a checkpoint, so an
iteration interrupted part-way picks up from what it had done. `netadapt.refine` (successive halving) fine-tunes
the best few again, longer, and the best of those is kept.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from torch import nn
from tqdm.auto import tqdm

from netadapt.latency.paired import PairedSampler
from netadapt.plugins.executors import Executor
from netadapt.pruning.groups import ChannelGroup
from netadapt.pruning.paired_search import PairedSearch
from netadapt.pruning.proposal import IterationContext, Proposal, ProposalJob, ProposalOutcome, proposal_seed
from netadapt.runs.checkpoint import read_checkpoint, save_checkpoint
from netadapt.runs.config import NetAdaptConfig, RunConfig
from netadapt.runs.rundir import RunDir

__all__ = ["score_proposal", "selection_key", "proposal_row", "best_so_far", "IterationState", "Evaluator",
           "history_row"]

Best = tuple[float, str, int, int]  # (score, group, width, group index) of the best proposal so far


def score_proposal(metrics: dict, metric: str, higher_is_better: bool, rule: str, reference_metric: float,
                   reference_resource: float, resource: float) -> float:
    """Higher is better. `accuracy`: the metric itself (negated if lower is better). `accuracy_per_resource`:
    the metric's change per unit of resource saved (the authors' code), so a small loss for a big saving wins."""
    value = metrics[metric] if higher_is_better else -metrics[metric]
    if rule == "accuracy":
        return value
    reference = reference_metric if higher_is_better else -reference_metric
    saved = reference_resource - resource
    return (value - reference) / saved if saved > 0 else -math.inf


def selection_key(score: float, group_index: int) -> tuple[float, int]:
    """What the best proposal maximises: its score (NaN counts as the worst), ties to the earlier group, so the
    choice does not depend on the order in which an executor finishes the proposals."""
    return (-math.inf if math.isnan(score) else score, -group_index)


def proposal_row(p: Proposal, parent: str, status: str, score, seconds: float, metrics: dict, error: str = "",
                 screening: tuple[float, float] | None = None,
                 confirmation: tuple[float, float] | None = None) -> dict:
    """A proposals.csv row: `seconds` is the fine-tune and scoring; `screen_score` and `screen_seconds` the
    screening's score and time (empty and 0 for a proposal that was not screened)."""
    screen_score, screen_seconds = screening if screening is not None else (None, 0.0)
    row = {"iteration": p.iteration, "parent": parent, "group": p.group, "width": p.width,
           "resource": p.resource, "status": status, "score": score, "seconds": round(seconds, 2),
           "error": error, "screen_score": screen_score, "screen_seconds": round(screen_seconds, 2)}
    if confirmation is not None:
        row.update(measured_saving=confirmation[0], predicted_saving=confirmation[1])
    row.update({f"val_{k}": v for k, v in metrics.items()})
    return row


def best_so_far(path: Path, parent: str, proposals: list[Proposal]) -> Best | None:
    """The best proposal an interrupted iteration had kept in `path`, if it was cut from `parent`."""
    if not path.is_file():
        return None
    extra = read_checkpoint(path).get("extra", {})
    if extra.get("parent") != parent:
        return None
    index = next((p.group_index for p in proposals if p.group == extra["group"]), len(proposals))
    return (float(extra["score"]), extra["group"], int(extra["width"]), index)


@dataclass
class IterationState:
    """One iteration's work in progress: its parent network (`parent`: its state hash) and groups, the step it
    asks for, its proposals, what screening and measurement said of them, and proposals.csv as it grows. `done`:
    the cuts an interrupted attempt at this iteration had fine-tuned already."""

    rd: RunDir
    iteration: int
    current: nn.Module
    groups: list[ChannelGroup]
    parent: str
    resource: float
    current_metric: float
    target: float
    proposals: list[Proposal]
    rows: list[dict]
    done: dict[tuple[str, int], dict] = field(default_factory=dict)
    screened: dict[Proposal, tuple[float, float]] = field(default_factory=dict)
    measured: dict[Proposal, tuple[float, bool, float]] = field(default_factory=dict)

    def confirmation(self, p: Proposal) -> tuple[float, float] | None:
        """(measured, predicted) saving of `p`, where it was measured."""
        if p not in self.measured:
            return None
        return (self.measured[p][0], (self.resource - p.resource) / self.resource)

    def spare(self, to_run: list[Proposal]) -> list[Proposal]:
        """The proposals screened out and not fine-tuned yet: who may take an unconfirmed place."""
        return [p for p in self.proposals if p not in to_run and (p.group, p.width) not in self.done]

    def adopt_measured(self) -> list[Proposal]:
        """The measured widths replace their groups' proposals and take over the screen scores of the widths
        screened; returns the measured ones the screen did not judge (their widths moved), to be screened."""
        replaced = {p.group for p in self.measured}
        self.proposals = [p for p in self.proposals if p.group not in replaced] + list(self.measured)
        screen_of = {p.group: (p.width, value) for p, value in self.screened.items()}
        moved = [q for q in self.measured if q.group in screen_of and screen_of[q.group][0] != q.width]
        self.screened.update({q: screen_of[q.group][1] for q in self.measured
                              if q.group in screen_of and q not in moved})
        return moved

    def record_unconfirmed(self, to_run: list[Proposal]) -> None:
        """An `unconfirmed` row for each measured proposal that is not fine-tuned, replacing any earlier row of a
        measured cut."""
        touched = {(p.group, p.width) for p in self.measured}
        self.rows = [r for r in self.rows if not (r["iteration"] == self.iteration and r["parent"] == self.parent
                                                  and (r["group"], int(r["width"])) in touched)]
        self.rows += [proposal_row(p, self.parent, "unconfirmed", None, 0.0, {}, screening=self.screened.get(p),
                                   confirmation=self.confirmation(p)) for p in self.measured if p not in to_run]
        self.rd.write_proposals(self.rows)

    def add_target_columns(self, values: dict[tuple, dict[str, float]]) -> None:
        """resource.targets: a `resource_NAME` column per target on this iteration's proposals."""
        for r in self.rows:
            found = values.get((r["iteration"], r["group"], int(r["width"])))
            if found is not None and r["parent"] == self.parent:
                r.update({f"resource_{name}": v for name, v in found.items()})
        self.rd.write_proposals(self.rows)


@dataclass(frozen=True)
class Evaluator:
    """Runs proposals' fine-tunes (`work`, netadapt.pruning.proposal.evaluate_proposal) on `executor` and keeps
    the best by the task's metric and `netadapt.selection`."""

    executor: Executor
    work: Callable[[ProposalJob, IterationContext], ProposalOutcome]
    config: RunConfig
    task: Any
    higher_is_better: bool
    progress: bool
    log: Callable[[str], None]

    def jobs(self, state: IterationState, proposals: list[Proposal], steps: int | None = None):
        """The proposals as executor jobs (fine-tuned for `steps`, if not short_term.steps), and what they share; a
        remote executor gets a CPU copy of the parent and no task object (its workers build the task from the
        config)."""
        jobs = [ProposalJob(p, state.groups[p.group_index] if not p.widths else None,
                            proposal_seed(self.config.seed, p.iteration, p.group_index), steps)
                for p in proposals]
        parent = state.current
        if not getattr(self.executor, "remote", False):
            return jobs, IterationContext(parent=parent, config=self.config, task=self.task)
        if any(t.device.type != "cpu" for t in parent.state_dict().values()):
            parent = copy.deepcopy(parent).cpu()
        return jobs, IterationContext(parent=parent, config=self.config, task=None)

    def fine_tune(self, state: IterationState, to_run: list[Proposal]) -> tuple[Best | None, Path]:
        """The short-term fine-tune of `to_run`, then `netadapt.refine`'s; the best and the checkpoint holding
        its network."""
        best_path = state.rd.best_proposal_checkpoint(state.iteration)
        best = best_so_far(best_path, state.parent, state.proposals)
        bar = tqdm(total=len(state.proposals), initial=len(state.proposals) - len(to_run),
                   desc=f"iteration {state.iteration}", leave=False, disable=not self.progress, dynamic_ncols=True)
        jobs, context = self.jobs(state, to_run)
        best = self.evaluate(state, jobs, context, best, best_path, "done", bar)
        if best is not None and self.config.netadapt.refine.top:
            best, best_path = self.refine(state, best, best_path)
        return best, best_path

    def evaluate(self, state: IterationState, jobs: list[ProposalJob], context: IterationContext,
                 best: Best | None, best_path: Path, status: str, bar) -> Best | None:
        """Run the jobs on the executor, a proposals.csv row each (`status`, or failed), and keep the best one's
        network in `best_path`; returns the best so far."""
        na = self.config.netadapt
        results = self.executor.map(self.work, jobs, context)
        try:
            for job, outcome in results:
                p = job.proposal
                if isinstance(outcome, BaseException):
                    state.rows.append(proposal_row(p, state.parent, "failed", None, 0.0, {},
                                                   error=f"{type(outcome).__name__}: {outcome}"[:300]))
                    self.log(f"iteration {p.iteration}: proposal {p.group}@{p.width} failed: {outcome}")
                else:
                    score = score_proposal(outcome.metrics, self.task.metric, self.higher_is_better, na.selection,
                                           state.current_metric, state.resource, p.resource)
                    if best is None or selection_key(score, p.group_index) > selection_key(best[0], best[3]):
                        best = (score, p.group, p.width, p.group_index)
                        save_checkpoint(best_path, outcome.model, self.config.model,
                                        extra={"parent": state.parent, "group": p.group, "width": p.width,
                                               "score": score, "metrics": outcome.metrics})
                    state.rows.append(proposal_row(p, state.parent, status, score, outcome.seconds,
                                                   outcome.metrics, screening=state.screened.get(p),
                                                   confirmation=state.confirmation(p)))
                state.rd.write_proposals(state.rows)
                bar.update(1)
        finally:
            bar.close()
            close = getattr(results, "close", None)
            if close is not None:
                close()  # an interrupted iteration stops the proposals still running
        return best

    def refine(self, state: IterationState, best: Best, best_path: Path) -> tuple[Best, Path]:
        """Successive halving (`netadapt.refine`): the `top` best proposals of the short-term fine-tune are
        fine-tuned again from the pruned parent for `refine.steps` steps (the same seed), rows with status
        `refined`, and the best of those is kept. Returns the best and the checkpoint holding its network."""
        refine = self.config.netadapt.refine
        iteration = state.proposals[0].iteration
        by_cut = {(p.group, p.width): p for p in state.proposals}
        mine = [r for r in state.rows if r["iteration"] == iteration and r["parent"] == state.parent
                and (r["group"], int(r["width"])) in by_cut]
        ranked = sorted(((float(r["score"]), by_cut[(r["group"], int(r["width"]))]) for r in mine
                         if r["status"] == "done"),
                        key=lambda sp: selection_key(sp[0], sp[1].group_index), reverse=True)
        top = [p for _, p in ranked[: refine.top]]
        if len(top) < 2:
            return best, best_path  # one proposal fine-tuned: nothing to choose between
        refined_path = state.rd.refined_proposal_checkpoint(iteration)
        refined_best = best_so_far(refined_path, state.parent, state.proposals)
        done = {(r["group"], int(r["width"])) for r in mine if r["status"] == "refined"}
        to_run = [p for p in top if (p.group, p.width) not in done]
        bar = tqdm(total=len(top), initial=len(top) - len(to_run), desc=f"iteration {iteration} refine",
                   leave=False, disable=not self.progress, dynamic_ncols=True)
        jobs, context = self.jobs(state, to_run, steps=refine.steps)
        refined_best = self.evaluate(state, jobs, context, refined_best, refined_path, "refined", bar)
        if refined_best is None:  # every refining fine-tune failed: the short-term pick stands
            self.log(f"iteration {iteration}: every refining fine-tune failed; keeping the short-term best")
            return best, best_path
        return refined_best, refined_path


def history_row(it: IterationState, chosen: Proposal, network: nn.Module, widths: dict[str, int], extra: dict, *,
                settings: NetAdaptConfig, oracle: Any, refined: bool, seconds: float,
                sampler: PairedSampler | None = None, search: PairedSearch | None = None,
                search_seconds: float = 0.0) -> dict:
    """The history.csv row of the kept proposal `chosen`: its `network` and `widths`, its checkpoint's score and
    metrics (`extra`), whether netadapt.refine's longer fine-tune made it, and what the iteration cost; on a
    measured oracle (`sampler`, the iteration's paired comparisons) the fresh estimate of its resource."""
    resource, measured = it.resource, it.measured
    kept_resource = chosen.resource
    if sampler is not None and chosen in measured:  # a measured oracle: the fresh, unselected estimate
        kept_resource = resource * (1 - measured[chosen][0])
    row = {"iteration": it.iteration, "group": chosen.group, "width": chosen.width,
           "widths": " ".join(str(w) for w in widths.values()), "resource": kept_resource, "target": it.target,
           "score": extra["score"], "seconds": round(seconds, 2)}
    row.update({f"val_{k}": v for k, v in extra["metrics"].items()})
    if settings.refine.top:  # how long the kept network was fine-tuned: what a replay of it must run
        row["fine_tune_steps"] = settings.refine.steps if refined else settings.short_term.steps
    if sampler is not None:  # what the paired width search cost
        row.update(parent_resource=resource, timed_rounds=sampler.rounds_timed,
                   search_seconds=round(search_seconds, 2))
    values = getattr(oracle, "values", None)
    if values is not None and hasattr(oracle, "no_worse"):
        row.update({f"resource_{name}": v for name, v in values(network).items()})
    if chosen in measured:  # both figures for the kept cut: what the oracle said, what this machine measured
        row.update(predicted_saving=(resource - chosen.resource) / resource, measured_saving=measured[chosen][0],
                   confirmed=measured[chosen][1], saving_bound=measured[chosen][2])
        if search is not None and search.table is not None:
            row["table_saving"] = search.table_saving(it.current, it.groups[chosen.group_index], chosen.width)
    return row
