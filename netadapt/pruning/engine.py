"""The NetAdapt loop (Yang et al., 2018), generic over models, tasks, oracles and executors.

Per iteration: ask the schedule for a target; for each channel group find the largest grid width that meets it;
prune a copy per group (L2 norm); short-term fine-tune and score each on the held-out `val` split; keep the best.
Stop at the budget or at max_iterations; then long-term fine-tune and evaluate on the test split. The engine knows
nothing of FastDepth: it sees a model, a Task, an Oracle, channel groups and an Executor.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import inspect
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import pandas as pd
import torch
from torch import nn
from tqdm.auto import tqdm

from netadapt.complexity import count_complexity
from netadapt.errors import ConfigError, RunError
from netadapt.io import IntegrityError, write_json_atomic
from netadapt.latency.fingerprint import DeviceFingerprint, device_fingerprint
from netadapt.latency.paired import PairedRule, PairedSampler, PairedSaving, chained_bound
from netadapt.latency.runtimes.deployed import RUNTIMES as DEPLOY_RUNTIMES
from netadapt.latency.runtimes.deployed import deployed_model
from netadapt.latency.runtimes.onnx import export_onnx_file
from netadapt.oracles.latency import LatencyOracle
from netadapt.oracles.macs import MacsOracle
from netadapt.plugins.executors import create_executor
from netadapt.plugins.oracles import create_oracle, oracle_target
from netadapt.pruning.checkpointed import LONG_TERM_STATE, checkpointed_finetune
from netadapt.pruning.finetune import finetune, resolve_device
from netadapt.pruning.groups import ChannelGroup, channel_groups, keep_indices, prune_group, pruned_copy
from netadapt.pruning.proposal import (
    IterationContext,
    Proposal,
    ProposalJob,
    ProposalOutcome,
    check_config_task,
    evaluate_proposal,
    proposal_seed,
)
from netadapt.pruning.schedule import ReductionSchedule
from netadapt.pruning.search import search_width, search_width_paired
from netadapt.pruning.shapes import group_space
from netadapt.pruning.ship import ship_verdict, uniform_counterpart
from netadapt.pruning.uniform import uniformly_pruned
from netadapt.runs.budget import parse_budget
from netadapt.runs.checkpoint import read_checkpoint, save_checkpoint
from netadapt.runs.config import RunConfig, dump_config
from netadapt.runs.memory import release_freed_memory
from netadapt.runs.rundir import RunDir, read_rows, write_rows

# When no group can make an iteration's step, the step is halved up to this many times (to 1/16) before the run
# stops: a sixteenth of the flagship's first step is 0.16% of the network, below the latency table's per-entry
# error and any measurement's resolution, so a smaller step would be steered by noise (docs/netadapt.md).
MAX_HALVINGS = 4

__all__ = ["MAX_HALVINGS", "Proposal", "ProposalOutcome", "NetAdaptResult", "NetAdapt", "score_proposal",
           "selection_key", "state_hash", "restore_pruned", "reestimate_batchnorm"]


@dataclass(frozen=True)
class NetAdaptResult:
    model: nn.Module
    widths: dict[str, int]
    history: pd.DataFrame
    summary: dict


def state_hash(model: nn.Module) -> str:
    """A short fingerprint of the weights, to recognise a proposal's parent network on resume."""
    digest = hashlib.sha256()
    for name, tensor in model.state_dict().items():
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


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


def reestimate_batchnorm(model: nn.Module, batches: list[torch.Tensor]) -> None:
    """Recompute BatchNorm running statistics on `batches` (cumulative average), weights untouched."""
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    saved = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None
    model.train()
    with torch.no_grad():
        for x in batches:
            model(x)
    for m, momentum in zip(norms, saved):
        m.momentum = momentum
    model.eval()


def restore_pruned(reference: nn.Module, prune_history: list, example: torch.Tensor) -> nn.Module:
    """The architecture after `prune_history` [[group, width, kept indices], ...] applied to a copy of `reference`.

    The kept indices matter for the shape only where a group spans several producers (a concatenation): they say
    how many channels each producer keeps.
    """
    model = copy.deepcopy(reference)
    for entry in prune_history:
        group_name, width = entry[0], int(entry[1])
        kept = list(entry[2]) if len(entry) > 2 else list(range(width))
        groups = {g.name: g for g in channel_groups(model, example)}
        if group_name not in groups:
            raise RunError(f"cannot restore the pruned network: group {group_name!r} no longer exists")
        prune_group(model, groups[group_name], kept)
    return model


# A measured saving further than this (a share of the parent's latency) plus its own bound from what this machine's
# table predicts for the same cut is measured again before it is believed (the table's error on savings was at
# most about a point where it was built: docs/latency.md).
TABLE_SAVING_TOLERANCE = 0.03


def chained_interval(row: dict, parent: dict | None) -> dict[str, float]:
    """A measured oracle's interval on an iteration's resource: the parent's (history's previous row; the
    reference's own reading counts as exact) chained with this cut's paired saving and its bound."""
    parent_bound = 0.0
    if parent is not None and parent.get("resource_high") not in (None, ""):
        parent_bound = float(parent["resource_high"]) / float(parent["resource"]) - 1.0
    bound = chained_bound(parent_bound, float(row.get("measured_saving") or 0.0), float(row.get("saving_bound") or 0.0))
    return {"resource_low": row["resource"] * (1 - bound), "resource_high": row["resource"] * (1 + bound)}


def _is_depthwise(model: nn.Module, name: str) -> bool:
    module = model.get_submodule(name)
    return getattr(module, "groups", 1) > 1 and module.groups == module.in_channels


class NetAdapt:
    """`NetAdapt(model, task, oracle, config).run(out_dir)` prunes `model` to `config.resource.budget`.

    `model` is the trained network (pretrained first if the config has no `model.checkpoint` and
    `pretrain.steps > 0`), `task` a `netadapt.Task`, `oracle` what `create_oracle` returns. `run` writes the run
    directory and returns a `NetAdaptResult`: the pruned, long-term fine-tuned `model`, `widths` per group,
    `history` (history.csv as a pandas DataFrame) and `summary`.

        >>> cfg = netadapt.load_config("experiments/fastdepth-quick.yaml")
        >>> engine = netadapt.NetAdapt(netadapt.create_model(cfg), netadapt.create_task(cfg),
        ...                            netadapt.create_oracle(cfg), cfg)
        >>> result = engine.run("runs/fastdepth-quick")           # or run(..., resume=True) after a stop
        >>> result.history[["iteration", "group", "width", "resource"]]
    """

    def __init__(self, model: nn.Module, task: Any, oracle: Any, config: RunConfig, *,
                 executor: Any = None, progress: bool = True,
                 example_inputs: torch.Tensor | None = None):
        self.model = model
        self.task = task
        self.oracle = oracle
        self.cfg = config
        self.na = config.netadapt
        self._owns_executor = executor is None  # then the engine closes it when the iterations end
        self.executor = executor or create_executor(config)
        self.progress = progress
        self.device = resolve_device(config.device)
        self.example = example_inputs if example_inputs is not None else torch.randn(1, 3, *config.input_size)
        self.higher_is_better = getattr(task, "higher_is_better", {}).get(task.metric, True)
        self._shape_space = None  # the reference's channel-group shape space, made when a lut oracle needs it
        # netadapt.min_keep: no group goes below this share of its width in the reference (`model`), nor below
        # netadapt.min_channels; a group at its floor sits the iterations out. (Rounded before the ceiling, so
        # that 0.07 of 100 channels is 7, not the 8 that 7.000000000000001 would give.)
        self._floors: dict[str, int] = {}
        if self.na.min_keep > 0:
            self._floors = {g.name: max(self.na.min_channels, math.ceil(round(self.na.min_keep * g.width, 9)))
                            for g in channel_groups(model, self.example, exclude=self.na.exclude)}
        # A measured oracle (one that times blocks of calls) is asked paired questions, never absolute ones.
        r = config.resource
        self._paired = (PairedRule(r.confidence, r.min_rounds, r.max_rounds, r.round_calls)
                        if getattr(oracle, "block_timer", None) is not None else None)
        self._macs = MacsOracle(tuple(config.input_size))  # where the paired width search starts, without a table
        # A measured oracle with resource.table (a table of this machine: `auto`): the table says where each
        # paired width search starts, and a measured saving that contradicts it is measured again.
        self._hint = create_oracle(config, "lut") if self._paired is not None and r.table else None
        # Per group, the measured latency saving per unit of MAC saving at its last chosen cut: the paired search's
        # MAC hint is scaled by it, so later iterations start near the answer (only the cost depends on it).
        self._latency_per_mac: dict[str, float] = {}
        self._target_values: dict[tuple, dict[str, float]] = {}  # resource.targets: each proposal's per target
        # resource.confirm: the oracle proposes, this machine's measured latency confirms each saving. A measured
        # oracle always confirms, with fresh rounds: the search stops at the first width whose rounds say it meets
        # the step, and selection then favours the proposals that cut least, so the search's own estimates of the
        # kept cuts are biased towards savings they do not have (docs/latency.md measures it).
        if self._paired is not None:
            self._confirmer = oracle
        else:
            self._confirmer = LatencyOracle(tuple(config.input_size), r.backend, r.device, r.threads, r.warmup,
                                            r.repeats) if r.confirm else None
        # `confirm: stop` measures only the stop; true (or a measured oracle) measures each step as well.
        self._confirms_steps = self._confirmer is not None and (self._paired is not None or r.confirm is True)
        self._confirm_rule = PairedRule(r.confidence, r.min_rounds, r.max_rounds, r.round_calls)
        self._log: Callable[[str], None] = (lambda msg: tqdm.write(msg)) if progress else (lambda msg: None)

    # ----- resources and budget -------------------------------------------------------------------------------
    def _resource(self, model: nn.Module) -> float:
        return float(self.oracle.resource(model))

    def _min_width(self, group: ChannelGroup) -> int:
        """The narrowest width `group` may be cut to (before rounding up to its grid)."""
        return self._floors.get(group.name, self.na.min_channels)

    def _narrowest(self, group: ChannelGroup) -> int:
        """The narrowest width one iteration may cut `group` (at its current width) to: its floor, and with
        netadapt.max_cut < 1 no more than that share of its channels at once (a step no group can make within
        it is halved, as any step no group can make)."""
        floor = self._min_width(group)
        if self.na.max_cut < 1:
            floor = max(floor, math.ceil(round((1 - self.na.max_cut) * group.width, 9)))
        return floor

    def _floor_keys(self) -> str:
        return "netadapt.min_keep or netadapt.min_channels" if self.na.min_keep > 0 else "netadapt.min_channels"

    def _smallest(self, model: nn.Module) -> nn.Module:
        smallest = copy.deepcopy(model)
        for group in channel_groups(smallest, self.example, exclude=self.na.exclude):
            width = max(self._min_width(group), self.na.granularity)
            if group.width > width:
                current = {g.name: g for g in channel_groups(smallest, self.example)}[group.name]
                prune_group(smallest, current, width)
        return smallest

    def _check_budget(self, model: nn.Module, initial: float) -> float:
        fixed = getattr(self.oracle, "fixed_budget", None)
        budget = fixed if fixed is not None else parse_budget(self.cfg.resource.budget).resolve(initial,
                                                                                                  self.oracle.unit)
        if budget >= initial:
            return budget
        smallest = self._smallest(model)
        floor = self._resource(smallest)
        if budget < floor and hasattr(self.oracle, "summary"):
            out = [t for t in self.oracle.summary(model, smallest) if not t["met"]]
            raise ConfigError("resource.targets: not reachable: " + "; ".join(
                f"the smallest network costs {t['after']:.4g} {t['unit']} on {t['name']}, above its budget "
                f"{t['budget']:.4g}" for t in out) + f"; raise those budgets or lower {self._floor_keys()}")
        if budget < floor:
            at = f"{max(self.na.min_channels, self.na.granularity)} channels"
            if self.na.min_keep > 0:
                at = f"{self.na.min_keep:g} of its width in the reference, and at least {at}"
            raise ConfigError(
                f"resource.budget: not reachable: the smallest network (every group at {at}"
                f"{', but those netadapt.exclude names' if self.na.exclude else ''}) "
                f"costs {floor:.4g} {self.oracle.unit}, "
                f"above the budget {budget:.4g}; raise the budget or lower {self._floor_keys()}"
            )
        cap = self.na.initial_reduction / (1 - self.na.decay) if self.na.decay < 1 else math.inf
        if initial * (1 - cap) > budget:
            raise ConfigError(
                f"resource.budget: not reachable with this schedule: initial_reduction={self.na.initial_reduction} "
                f"and decay={self.na.decay} remove at most {cap:.1%} of the initial resource however many "
                f"iterations run, and the budget needs {1 - budget / initial:.1%}; raise netadapt.initial_reduction "
                f"or netadapt.decay"
            )
        schedule = ReductionSchedule(initial, self.na.initial_reduction, self.na.decay)
        most = schedule.total_reduction(self.na.max_iterations)
        if initial - most > budget:
            self._log(f"note: {self.na.max_iterations} iterations remove at most {most / initial:.1%}; the run may "
                      f"stop at netadapt.max_iterations before the budget")
        return budget

    # ----- proposals --------------------------------------------------------------------------------------------
    def _seed(self, iteration: int, group_index: int) -> int:
        return proposal_seed(self.cfg.seed, iteration, group_index)

    def _pricer(self, model: nn.Module) -> Callable[[nn.Module], float] | None:
        """The oracle's fast price for `model` and its pruned copies, where it has one (a lut oracle's template).

        An oracle whose `pricer_for` takes `space` gets the channel-group shape space of the first network it
        is asked about (the reference), made once: how a table prices a model its config cannot rebuild.
        """
        pricer_for = getattr(self.oracle, "pricer_for", None)
        if pricer_for is None:
            return None
        if "space" not in inspect.signature(pricer_for).parameters:
            return pricer_for(model)

        def space():
            if self._shape_space is None:
                self._shape_space = group_space(model, self.example.to(self.device))
            return self._shape_space

        return pricer_for(model, space=space)

    def _propose(self, model: nn.Module, groups: list[ChannelGroup], iteration: int, target: float,
                 resource: float, sampler: PairedSampler | None = None, lazy: bool = False) -> list[Proposal]:
        """For each group, the largest width whose copy of `model` (at `resource`) gets to `target`: priced by
        the oracle, or, on a measured oracle, measured paired with `model` by `sampler`. `lazy` (a measured
        oracle with screening): the width the MAC count, scaled by the group's learned latency per MAC, says
        meets the step, unmeasured; `_measure_screened` measures the ones the screen ranks first."""
        price = None if sampler is not None else (self._pricer(model) or self._resource)
        macs = self._macs.resource(model) if sampler is not None else None
        proposals = []
        for index, group in enumerate(groups):
            if sampler is not None:
                required = (resource - target) / resource
                hint = self._width_hint(model, group, required, macs)
                if lazy:
                    if hint is not None:
                        proposals.append(Proposal(iteration, group.name, index, hint.width, target))
                    continue
                choice = search_width_paired(model, group, required, sampler, resource, self.na.granularity,
                                             self._narrowest(group), hint.width if hint is not None else None)
                if choice is not None:
                    self._learn_latency_per_mac(model, group, choice.width, macs, 1 - choice.resource / resource)
            else:
                choice = search_width(model, group, target, price, self.na.granularity, self._narrowest(group))
            if choice is None:
                continue
            if hasattr(self.oracle, "no_worse"):  # resource.targets: no target may go up
                pruned = pruned_copy(model, group, choice.width)
                if not self.oracle.no_worse(pruned, model):
                    continue
                self._target_values[(iteration, group.name, choice.width)] = self.oracle.values(pruned)
            proposals.append(Proposal(iteration, group.name, index, choice.width, choice.resource))
        return proposals

    def _width_hint(self, model: nn.Module, group: ChannelGroup, required: float, macs: float):
        """Where a paired width search for a cut saving `required` of `model`'s latency starts: the width this
        machine's table says saves it (resource.table), else the MAC count scaled by the group's learned latency
        per MAC."""
        if self._hint is not None:
            price = self._hint_price(model)
            return search_width(model, group, price(model) * (1 - required), price, self.na.granularity,
                                self._narrowest(group))
        mac_required = min(required / self._latency_per_mac.get(group.name, 1.0), 0.95)
        return search_width(model, group, macs * (1 - mac_required), self._macs.resource, self.na.granularity,
                            self._narrowest(group))

    def _hint_price(self, model: nn.Module) -> Callable[[nn.Module], float]:
        pricer = self._hint.pricer_for(model)
        return pricer if pricer is not None else self._hint.resource

    def _table_saving(self, model: nn.Module, group: ChannelGroup, width: int) -> float:
        """The saving this machine's table predicts for cutting `group` of `model` to `width`."""
        price = self._hint_price(model)
        return 1.0 - price(pruned_copy(model, group, width)) / price(model)

    def _plausible(self, sampler: PairedSampler, model: nn.Module, groups: list[ChannelGroup], p: Proposal,
                   verdict: PairedSaving, required: float) -> PairedSaving:
        """`verdict`, or, where it contradicts this machine's table by more than TABLE_SAVING_TOLERANCE plus its
        own bound, the verdict on twice the rounds (measured again, not believed)."""
        if self._hint is None:
            return verdict
        predicted = self._table_saving(model, groups[p.group_index], p.width)
        if abs(verdict.mean - predicted) <= TABLE_SAVING_TOLERANCE + verdict.bound:
            return verdict
        again = sampler.remeasure(lambda: pruned_copy(model, groups[p.group_index], p.width), (p.group, p.width),
                                  required)
        self._log(f"iteration {p.iteration}: {p.group}@{p.width} measured to save {verdict.mean:.1%}, the table "
                  f"says {predicted:.1%}: measured again, {again.mean:.1%} +- {again.bound:.1%} over {again.rounds} "
                  f"rounds")
        return again

    def _learn_latency_per_mac(self, model: nn.Module, group: ChannelGroup, width: int, macs: float,
                               saving: float) -> None:
        """Remember what a cut of `group` to `width` saved in measured latency per unit of MAC saving."""
        mac_saving = 1 - self._macs.resource(pruned_copy(model, group, width)) / macs
        if mac_saving > 0 and saving > 0:
            self._latency_per_mac[group.name] = saving / mac_saving

    def _sampler(self, parent: nn.Module, rule: PairedRule | None = None, timer: Any = None) -> PairedSampler:
        """Paired comparisons against `parent`, timed in this sitting by `timer` (default the oracle)."""
        timer = timer if timer is not None else self.oracle
        cpu = copy.deepcopy(parent).cpu().eval()
        return PairedSampler(timer.block_timer(cpu), lambda m: timer.block_timer(m.cpu().eval()),
                             rule or self._paired)

    def _reference_checker(self, reference: nn.Module) -> PairedSampler:
        """Paired comparisons against the reference that always take max_rounds: the estimate is a latency the
        run records (the current network's sets the step), not only a yes/no, and five rounds resolve "not yet"
        long before they pin the value."""
        return self._sampler(reference, dataclasses.replace(self._paired, min_rounds=self._paired.max_rounds))

    @staticmethod
    def _screen_order(to_run: list[Proposal], spare: list[Proposal], screened: dict) -> list[Proposal]:
        """The proposals to fine-tune, then the spare ones by screening score: who takes an unconfirmed place."""
        return list(to_run) + sorted(spare, key=lambda p: screened.get(p, (-math.inf,))[0], reverse=True)

    def _remeasure(self, sampler: PairedSampler, current: nn.Module, initial: float, budget: float):
        """The current network's latency re-measured now, paired with the reference, and whether it is within the
        budget (the sequential test asks: does it save at least 1 - budget / initial of the reference?)."""
        key = tuple(self._widths(current).values())
        check = sampler.saving(lambda: copy.deepcopy(current), key, 1 - budget / initial)
        return initial * (1 - check.mean), check

    def _confirms_budget(self) -> bool:
        """resource.confirm (true or stop) with a latency table: the budget is a share of the reference's
        latency, so this machine confirms the stop. (A count's budget is not a latency: only its steps are
        confirmed; a measured oracle's stop is measured already.)"""
        return (self._confirmer is not None and self._paired is None and self.oracle.unit == "ms"
                and not hasattr(self.oracle, "summary"))

    def _check_stop(self, rd: RunDir, sampler: PairedSampler, current: nn.Module, iteration: int, initial: float,
                    budget: float) -> dict:
        """The table says the budget is met: does this machine measure the current network at most that share of
        the reference's latency (paired with the reference, in this sitting)? If not, the run goes on. Each answer
        is kept in budget_checks.json, so a resumed run takes the decisions the first one took."""
        path = rd.file("budget_checks.json")
        try:
            checks = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else []
        except (ValueError, UnicodeDecodeError) as err:
            raise IntegrityError(f"{path}: not readable ({err}); delete it to measure the stop again, or "
                                 f"start over with --force") from None
        done = next((c for c in checks if c["iteration"] == iteration), None)
        if done is not None:
            return done
        share = budget / initial
        _, verdict = self._remeasure(sampler, current, initial, budget)
        check = {"iteration": iteration, "budget_share": share, "measured_share": 1 - verdict.mean,
                 "bound": verdict.bound, "rounds": verdict.rounds, "resolved": verdict.resolved,
                 "meets": bool(verdict.meets)}
        self._log(f"budget met {'by the paired estimates' if self._paired is not None else 'on the table'} after "
                  f"{iteration} iterations; measured here at "
                  f"{check['measured_share']:.3f} of the reference against {share:.3f}: "
                  + ("confirmed" if verdict.meets else "not yet, pruning on"))
        write_json_atomic(path, checks + [check])
        return check

    def _jobs(self, parent: nn.Module, groups: list[ChannelGroup], proposals: list[Proposal],
              steps: int | None = None):
        """The proposals as executor jobs (fine-tuned for `steps`, if not short_term.steps), and what they share; a
        remote executor gets a CPU copy of the parent and no task object (its workers build the task from the
        config)."""
        jobs = [ProposalJob(p, groups[p.group_index], self._seed(p.iteration, p.group_index), steps)
                for p in proposals]
        if not getattr(self.executor, "remote", False):
            return jobs, IterationContext(parent=parent, config=self.cfg, task=self.task)
        if any(t.device.type != "cpu" for t in parent.state_dict().values()):
            parent = copy.deepcopy(parent).cpu()
        return jobs, IterationContext(parent=parent, config=self.cfg, task=None)

    def _close_executor(self) -> None:
        close = getattr(self.executor, "close", None)
        if self._owns_executor and close is not None:
            close()

    def _screen(self, parent: nn.Module, groups: list[ChannelGroup], proposals: list[Proposal]) -> dict:
        """Score each proposal without fine-tuning, after BatchNorm re-estimation: proposal -> (metric score,
        seconds it took)."""
        from torch.utils.data import DataLoader

        loader = DataLoader(self.task.dataset("train"), batch_size=self.na.short_term.batch_size, shuffle=True,
                            generator=torch.Generator().manual_seed(self.cfg.seed))
        batches = []
        for rgb, _ in loader:
            batches.append(rgb.to(self.device))
            if len(batches) >= self.na.bn_batches:
                break
        scores = {}
        for p in proposals:
            start = time.perf_counter()
            model = pruned_copy(parent, groups[p.group_index], p.width).to(self.device)
            reestimate_batchnorm(model, batches)
            metrics = self.task.evaluate(model, "val", device=self.device)
            score = metrics[self.task.metric] if self.higher_is_better else -metrics[self.task.metric]
            scores[p] = (score, time.perf_counter() - start)
        return scores

    # ----- the run ----------------------------------------------------------------------------------------------
    def run(self, out_dir: str | Path, resume: bool = False, force: bool = False) -> NetAdaptResult:
        if getattr(self.executor, "remote", False):
            check_config_task(self.task, self.cfg)
        rd = RunDir(Path(out_dir))
        rd.prepare(resume=resume, force=force, config_text=dump_config(self.cfg))
        rd.write_env(self.cfg.resource.threads, self._device().to_json())
        table_device = self._table_device()
        if table_device is not None and table_device.get("note"):
            self._log(f"note: {table_device['note']}")
        bind = getattr(self.oracle, "bind", None)
        if bind is not None:
            bind(self.model)  # resource.targets: each budget against the reference
        initial = self._resource(self.model)  # the resource does not depend on the weights
        budget = self._check_budget(self.model, initial)
        reference = self._reference(rd)
        schedule = ReductionSchedule(initial, self.na.initial_reduction, self.na.decay)
        reference_test = self._reference_test_metrics(rd, reference)

        history = rd.history()
        prune_history = self._prune_history(rd, len(history))
        current = self._load_iteration(rd, reference, prune_history)
        bar = tqdm(total=self.na.max_iterations, initial=len(history), desc="netadapt", disable=not self.progress,
                   dynamic_ncols=True)
        stop = f"netadapt.max_iterations ({self.na.max_iterations}) reached"
        checker = self._reference_checker(reference) if self._paired is not None else None
        stop_checker, budget_check = None, None  # resource.confirm on a table: the stop measured, too
        resource = initial
        try:
            for iteration in range(len(history), self.na.max_iterations + 1):
                # The kept proposal's resource is the current network's: priced by the oracle, or on a measured
                # oracle its parent's less the saving measured paired with the parent (so it falls with every cut).
                resource = float(history[-1]["resource"]) if history else initial
                within = resource <= budget
                if within and history and (checker is not None or self._confirms_budget()):
                    # The stop is measured: the current network paired with the reference, in this sitting.
                    stop_checker = checker or stop_checker or self._sampler(reference, self._confirm_rule,
                                                                            self._confirmer)
                    budget_check = self._check_stop(rd, stop_checker, current, iteration, initial, budget)
                    within = budget_check["meets"]
                if within:
                    stop = "budget met"
                    break
                if iteration == self.na.max_iterations:
                    break
                # The current network's val score is already known: the reference's, or the kept proposal's.
                metric = history[-1][f"val_{self.task.metric}"] if history else reference_test["val"][self.task.metric]
                row = self._iteration(rd, current, iteration, schedule.target(iteration, resource), resource,
                                      float(metric))
                if row is None:
                    stop = (f"no group can meet iteration {iteration}'s step, even halved {MAX_HALVINGS} times "
                            f"(to {(resource - schedule.target(iteration, resource)) / 2 ** MAX_HALVINGS:.4g} "
                            f"{self.oracle.unit})")
                    self._log(f"iteration {iteration}: {stop}; stopping")
                    break
                current, row, kept = row
                if checker is not None:
                    row.update(chained_interval(row, history[-1] if history else None))
                release_freed_memory()  # the iteration's proposals are gone: hand their heap pages back
                history.append(row)
                prune_history.append([row["group"], int(row["width"]), kept])
                save_checkpoint(rd.iteration_checkpoint(iteration), current, self.cfg.model,
                                extra={"prune_history": prune_history, "iteration": iteration})
                rd.write_history(history)
                for path in (rd.best_proposal_checkpoint(iteration), rd.refined_proposal_checkpoint(iteration)):
                    if path.exists():
                        path.unlink()
                bar.set_postfix(resource=f"{row['resource']:.4g}", budget=f"{budget:.4g}", group=row["group"])
                bar.update(1)
        finally:
            bar.close()
            self._close_executor()  # before the final fine-tune and latency timing, which run here
        summary = self._finish(rd, reference, current, prune_history, initial, budget, reference_test, stop,
                               resource if checker is not None else None, budget_check)
        return NetAdaptResult(model=current, widths=self._widths(current), history=pd.DataFrame(rd.history()),
                              summary=summary)

    def _reference(self, rd: RunDir) -> nn.Module:
        """The trained network to prune: the given model, or pretrained now if no checkpoint was configured."""
        model = self.model
        path = rd.reference_checkpoint
        if path.is_file():
            model.load_state_dict(read_checkpoint(path)["state_dict"])
            return model.to(self.device)
        if not self.cfg.model.checkpoint and self.cfg.pretrain.steps > 0:
            self._log(f"no model.checkpoint: training the reference network ({self.cfg.pretrain.steps} steps)")
            finetune(model, self.task, self.cfg.pretrain, device=self.device, seed=self.cfg.seed,
                     workers=self.cfg.data.workers, progress=self.progress, desc="pretrain")
        save_checkpoint(path, model, self.cfg.model, extra={"prune_history": []})
        return model.to(self.device)

    def _reference_test_metrics(self, rd: RunDir, reference: nn.Module) -> dict:
        saved = rd.read_json("reference.json")
        if saved is None:
            saved = {"test": self.task.evaluate(reference, "test", device=self.device),
                     "val": self.task.evaluate(reference, "val", device=self.device)}
            write_json_atomic(rd.file("reference.json"), saved)
        return saved

    def _prune_history(self, rd: RunDir, iterations: int) -> list:
        """What the finished iterations pruned, as stored in the last iteration's checkpoint."""
        if not iterations:
            return []
        history = read_checkpoint(rd.iteration_checkpoint(iterations - 1))["extra"].get("prune_history")
        if history is None or len(history) != iterations:
            raise RunError(f"{rd.iteration_checkpoint(iterations - 1)}: does not match history.csv "
                           f"({iterations} iterations); restore both or start a new run")
        return [list(entry) for entry in history]

    def _load_iteration(self, rd: RunDir, reference: nn.Module, prune_history: list) -> nn.Module:
        if not prune_history:
            return copy.deepcopy(reference)
        path = rd.iteration_checkpoint(len(prune_history) - 1)
        payload = read_checkpoint(path)
        model = restore_pruned(reference, prune_history, self.example)
        model.load_state_dict(payload["state_dict"])
        return model.to(self.device)

    def _iteration(self, rd: RunDir, current: nn.Module, iteration: int, target: float, resource: float,
                   current_metric: float):
        start = time.perf_counter()
        groups = channel_groups(current, self.example.to(self.device), exclude=self.na.exclude)
        sampler = self._sampler(current) if self._paired is not None else None
        lazy = sampler is not None and self.na.top_k is not None  # measure only what the screen ranks first
        proposals = self._propose(current, groups, iteration, target, resource, sampler, lazy)
        step = resource - target
        for halving in range(1, MAX_HALVINGS + 1):
            if proposals:
                break
            target = resource - step / 2 ** halving
            proposals = self._propose(current, groups, iteration, target, resource, sampler, lazy)
            if proposals:
                self._log(f"iteration {iteration}: no group can save {step:.4g} {self.oracle.unit}; step halved "
                          f"to {step / 2 ** halving:.4g} {self.oracle.unit}")
        if not proposals:
            return None
        search = time.perf_counter() - start
        parent = state_hash(current)
        rows = rd.proposals()
        done = {(r["group"], int(r["width"])): r for r in rows
                if r["iteration"] == iteration and r["parent"] == parent}
        to_run = [p for p in proposals if (p.group, p.width) not in done]
        screened: dict[Proposal, tuple[float, float]] = {}
        if self.na.top_k is not None and len(proposals) > self.na.top_k and to_run:
            screened = self._screen(current, groups, proposals)
            keep = self._to_fine_tune(proposals, screened, rows, iteration)
            rows += [self._row(p, parent, "screened_out", screened[p][0], 0.0, {}, screening=screened[p])
                     for p in to_run if p not in keep]
            rd.write_proposals(rows)
            to_run = [p for p in to_run if p in keep]

        measured: dict[Proposal, tuple[float, bool]] = {}
        if self._confirms_steps and to_run:
            spare = [p for p in proposals if p not in to_run and (p.group, p.width) not in done]
            if lazy:
                measuring = time.perf_counter()
                to_run, measured, target = self._measure_screened(current, groups, spare, to_run, screened,
                                                                  resource, target, sampler)
                search += time.perf_counter() - measuring  # the paired searches and confirmations
                if not measured:
                    return None  # no group can make the step, even halved
                replaced = {p.group for p in measured}
                proposals = [p for p in proposals if p.group not in replaced] + list(measured)
                # A measured width the screen did not judge (the MAC hint was off) is screened itself, so that
                # proposals.csv and the recovery-aware ranking see the score of the cut that is fine-tuned.
                screen_of = {p.group: (p.width, value) for p, value in screened.items()}
                moved = [q for q in measured if q.group in screen_of and screen_of[q.group][0] != q.width]
                screened.update({q: screen_of[q.group][1] for q in measured
                                 if q.group in screen_of and q not in moved})
                if moved:
                    screened.update(self._screen(current, groups, moved))
                to_run = [p for p in to_run if (p.group, p.width) not in done]
            else:
                to_run, measured = self._confirm(current, groups, spare, to_run, screened, resource, target)
            touched = {(p.group, p.width) for p in measured}
            rows = [r for r in rows if not (r["iteration"] == iteration and r["parent"] == parent
                                            and (r["group"], int(r["width"])) in touched)]
            rows += [self._row(p, parent, "unconfirmed", None, 0.0, {}, screening=screened.get(p),
                               confirmation=(measured[p][0], (resource - p.resource) / resource))
                     for p in measured if p not in to_run]
            rd.write_proposals(rows)

        best_path = rd.best_proposal_checkpoint(iteration)
        best = self._best_so_far(best_path, parent, proposals)
        bar = tqdm(total=len(proposals), initial=len(proposals) - len(to_run), desc=f"iteration {iteration}",
                   leave=False, disable=not self.progress, dynamic_ncols=True)
        jobs, context = self._jobs(current, groups, to_run)
        best = self._evaluate(rd, rows, jobs, context, best, best_path, parent, "done", bar,
                              (current_metric, resource), screened, measured)
        if best is not None and self.na.refine.top:
            best, best_path = self._refine(rd, rows, current, groups, proposals, parent, best, best_path,
                                           (current_metric, resource), screened, measured)
        if self._target_values:  # a column per target on this iteration's proposals
            for r in rows:
                values = self._target_values.get((r["iteration"], r["group"], int(r["width"])))
                if values is not None and r["parent"] == parent:
                    r.update({f"resource_{name}": v for name, v in values.items()})
            rd.write_proposals(rows)
        if best is None:
            raise RunError(f"iteration {iteration}: every proposal failed; see proposals.csv for the errors")
        _, group_name, width, _ = best
        chosen = next(p for p in proposals if p.group == group_name and p.width == width)
        payload = read_checkpoint(best_path)
        kept = keep_indices(current, groups[chosen.group_index], chosen.width)
        model = pruned_copy(current, groups[chosen.group_index], kept)
        model.load_state_dict(payload["state_dict"])
        kept_resource = chosen.resource
        if sampler is not None and chosen in measured:  # a measured oracle: the fresh, unselected estimate
            kept_resource = resource * (1 - measured[chosen][0])
        row = {"iteration": iteration, "group": chosen.group, "width": chosen.width,
               "widths": " ".join(str(w) for w in self._widths(model).values()),
               "resource": kept_resource, "target": target, "score": payload["extra"]["score"],
               "seconds": round(time.perf_counter() - start, 2)}
        row.update({f"val_{k}": v for k, v in payload["extra"]["metrics"].items()})
        if self.na.refine.top:  # how long the kept network was fine-tuned: what a replay of it must run
            refined = best_path == rd.refined_proposal_checkpoint(iteration)
            row["fine_tune_steps"] = self.na.refine.steps if refined else self.na.short_term.steps
        if sampler is not None:  # what the paired width search cost
            row.update(parent_resource=resource, timed_rounds=sampler.rounds_timed, search_seconds=round(search, 2))
        values = getattr(self.oracle, "values", None)
        if values is not None and hasattr(self.oracle, "no_worse"):
            row.update({f"resource_{name}": v for name, v in values(model).items()})
        if chosen in measured:  # both figures for the kept cut: what the oracle said, what this machine measured
            row.update(predicted_saving=(resource - chosen.resource) / resource, measured_saving=measured[chosen][0],
                       confirmed=measured[chosen][1], saving_bound=measured[chosen][2])
            if self._hint is not None:
                row["table_saving"] = self._table_saving(current, groups[chosen.group_index], chosen.width)
        return model, row, kept

    def _evaluate(self, rd: RunDir, rows: list[dict], jobs: list[ProposalJob], context: IterationContext, best,
                  best_path: Path, parent: str, status: str, bar, scoring: tuple[float, float], screened: dict,
                  measured: dict):
        """Run the jobs on the executor, a proposals.csv row each (`status`, or failed), and keep the best one's
        network in `best_path`; returns (score, group, width, group index) of the best so far."""
        current_metric, resource = scoring
        results = self.executor.map(evaluate_proposal, jobs, context)
        try:
            for job, outcome in results:
                proposal = job.proposal
                if isinstance(outcome, BaseException):
                    rows.append(self._row(proposal, parent, "failed", None, 0.0, {},
                                          error=f"{type(outcome).__name__}: {outcome}"[:300]))
                    self._log(f"iteration {proposal.iteration}: proposal {proposal.group}@{proposal.width} failed: "
                              f"{outcome}")
                else:
                    score = score_proposal(outcome.metrics, self.task.metric, self.higher_is_better,
                                           self.na.selection, current_metric, resource, proposal.resource)
                    if best is None or selection_key(score, proposal.group_index) > selection_key(best[0], best[3]):
                        best = (score, proposal.group, proposal.width, proposal.group_index)
                        save_checkpoint(best_path, outcome.model, self.cfg.model,
                                        extra={"parent": parent, "group": proposal.group, "width": proposal.width,
                                               "score": score, "metrics": outcome.metrics})
                    confirmation = None
                    if proposal in measured:
                        confirmation = (measured[proposal][0], (resource - proposal.resource) / resource)
                    rows.append(self._row(proposal, parent, status, score, outcome.seconds, outcome.metrics,
                                          screening=screened.get(proposal), confirmation=confirmation))
                rd.write_proposals(rows)
                bar.update(1)
        finally:
            bar.close()
            close = getattr(results, "close", None)
            if close is not None:
                close()  # an interrupted iteration stops the proposals still running
        return best

    def _refine(self, rd: RunDir, rows: list[dict], current: nn.Module, groups: list[ChannelGroup],
                proposals: list[Proposal], parent: str, best, best_path: Path, scoring: tuple[float, float],
                screened: dict, measured: dict):
        """Successive halving (`netadapt.refine`): the `top` best proposals of the short-term fine-tune are
        fine-tuned again from the pruned parent for `refine.steps` steps (the same seed), rows with status
        `refined`, and the best of those is kept. Returns the best and the checkpoint holding its network."""
        iteration = proposals[0].iteration
        by_cut = {(p.group, p.width): p for p in proposals}
        mine = [r for r in rows if r["iteration"] == iteration and r["parent"] == parent
                and (r["group"], int(r["width"])) in by_cut]
        ranked = sorted(((float(r["score"]), by_cut[(r["group"], int(r["width"]))]) for r in mine
                         if r["status"] == "done"),
                        key=lambda sp: selection_key(sp[0], sp[1].group_index), reverse=True)
        top = [p for _, p in ranked[: self.na.refine.top]]
        if len(top) < 2:
            return best, best_path  # one proposal fine-tuned: nothing to choose between
        refined_path = rd.refined_proposal_checkpoint(iteration)
        refined_best = self._best_so_far(refined_path, parent, proposals)
        done = {(r["group"], int(r["width"])) for r in mine if r["status"] == "refined"}
        to_run = [p for p in top if (p.group, p.width) not in done]
        bar = tqdm(total=len(top), initial=len(top) - len(to_run), desc=f"iteration {iteration} refine",
                   leave=False, disable=not self.progress, dynamic_ncols=True)
        jobs, context = self._jobs(current, groups, to_run, steps=self.na.refine.steps)
        refined_best = self._evaluate(rd, rows, jobs, context, refined_best, refined_path, parent, "refined", bar,
                                      scoring, screened, measured)
        if refined_best is None:  # every refining fine-tune failed: the short-term pick stands
            self._log(f"iteration {iteration}: every refining fine-tune failed; keeping the short-term best")
            return best, best_path
        return refined_best, refined_path

    def _recoveries(self, rows: list[dict], iteration: int) -> dict[str, float]:
        """Per group, what the short-term fine-tune added to the screening score of the group's latest
        fine-tuned proposal before `iteration` (its signed val metric less its screen score)."""
        recovery: dict[str, float] = {}
        column = f"val_{self.task.metric}"
        for r in sorted((r for r in rows if r["iteration"] < iteration and r["status"] == "done"
                         and r.get("screen_score") is not None and r.get(column) is not None),
                        key=lambda r: r["iteration"]):
            value = r[column] if self.higher_is_better else -r[column]
            recovery[r["group"]] = float(value) - float(r["screen_score"])
        return recovery

    def _to_fine_tune(self, proposals: list[Proposal], screened: dict, rows: list[dict],
                      iteration: int) -> set[Proposal]:
        """The screened proposals that go on to the short-term fine-tune.

        The best `top_k` by screening score, or, with `screen_recovery`, by screening score plus what fine-tuning
        recovered for the same group last time it was measured (a group never fine-tuned gets no correction);
        then `explore` more: the best-screened proposals of groups with no fine-tuned proposal yet in this run, so
        that every group's recovery gets measured. A cut that costs much before fine-tuning but recovers (a narrow
        full-resolution layer) is not screened out for ever on its first score.
        """
        recovery = self._recoveries(rows, iteration) if self.na.screen_recovery else {}
        ranked = sorted(proposals, key=lambda p: (screened[p][0] + recovery.get(p.group, 0.0), -p.group_index),
                        reverse=True)
        keep = ranked[: self.na.top_k]
        if self.na.explore:
            tried = {r["group"] for r in rows if r["iteration"] < iteration and r["status"] == "done"}
            by_screen = sorted(proposals, key=lambda p: (screened[p][0], -p.group_index), reverse=True)
            keep += [p for p in by_screen if p not in keep and p.group not in tried][: self.na.explore]
        return set(keep)

    def _best_so_far(self, path: Path, parent: str, proposals: list[Proposal]):
        """(score, group, width, group index) of the best proposal an interrupted iteration had kept."""
        if not path.is_file():
            return None
        extra = read_checkpoint(path).get("extra", {})
        if extra.get("parent") != parent:
            return None
        index = next((p.group_index for p in proposals if p.group == extra["group"]), len(proposals))
        return (float(extra["score"]), extra["group"], int(extra["width"]), index)

    def _measure_screened(self, current: nn.Module, groups: list[ChannelGroup], spare: list[Proposal],
                          to_run: list[Proposal], screened: dict, resource: float, target: float,
                          sampler: PairedSampler):
        """A measured oracle with screening: in the screen's order (the proposals to fine-tune, then the rest by
        screening score), find each group's width by the paired search (from its screened width), and confirm
        its saving with fresh rounds, until as many as `to_run` are confirmed. Returns those proposals (at the
        measured widths), {proposal: (fresh saving, confirmed)} for every one measured, and the target; where no
        group can make the step the step is halved, as for the whole iteration. If none confirms, the searched
        ones stand, recorded as unconfirmed."""
        confirm = self._sampler(current, self._confirm_rule)
        order = self._screen_order(to_run, spare, screened)
        macs = self._macs.resource(current)
        step = resource - target
        for halving in range(MAX_HALVINGS + 1):
            target = resource - step / 2 ** halving
            required = step / 2 ** halving / resource
            measured, keep = {}, []
            for p in order:
                if len(keep) == len(to_run):
                    break
                group = groups[p.group_index]
                choice = search_width_paired(current, group, required, sampler, resource, self.na.granularity,
                                             self._narrowest(group), p.width)
                if choice is None:
                    continue
                self._learn_latency_per_mac(current, group, choice.width, macs, 1 - choice.resource / resource)
                q = Proposal(p.iteration, p.group, p.group_index, choice.width, choice.resource)
                verdict = confirm.saving(lambda q=q: pruned_copy(current, groups[q.group_index], q.width),
                                         (q.group, q.width), required)
                verdict = self._plausible(confirm, current, groups, q, verdict, required)
                measured[q] = (verdict.mean, verdict.meets, verdict.bound)
                if verdict.meets:
                    keep.append(q)
            if measured:
                break
            if halving < MAX_HALVINGS:
                self._log(f"iteration {p.iteration}: no screened group can save {step / 2 ** halving:.4g} "
                          f"{self.oracle.unit} by measurement; step halved")
        if not keep:
            keep = list(measured)[: len(to_run)]
            if keep:
                self._log(f"iteration {keep[0].iteration}: no searched width's saving is confirmed by fresh "
                          f"rounds; fine-tuning the searched ones, recorded as unconfirmed")
        return keep, measured, target

    def _confirm(self, current: nn.Module, groups: list[ChannelGroup], spare: list[Proposal],
                 to_run: list[Proposal], screened: dict, resource: float, target: float):
        """resource.confirm: measure, paired with the current network, whether each proposal about to be
        fine-tuned saves what the oracle says the step needs; one that does not gives its place to the next
        best-screened of the `spare` proposals (screened out) that does. Returns the proposals to fine-tune and
        {proposal: (measured saving as a fraction of the current network, confirmed)}. If none confirms, the
        oracle's choice stands, recorded as unconfirmed."""
        sampler = self._sampler(current, self._confirm_rule, self._confirmer)
        required = (resource - target) / resource
        order = self._screen_order(to_run, spare, screened)
        measured, keep = {}, []
        for p in order:
            if len(keep) == len(to_run):
                break
            verdict = sampler.saving(lambda p=p: pruned_copy(current, groups[p.group_index], p.width),
                                     (p.group, p.width), required)
            measured[p] = (verdict.mean, verdict.meets, verdict.bound)
            if verdict.meets:
                keep.append(p)
        if not keep:
            self._log(f"iteration {to_run[0].iteration}: no proposal's saving is confirmed by measurement on this "
                      f"machine; fine-tuning the oracle's choice, recorded as unconfirmed")
            return to_run, measured
        return keep, measured

    @staticmethod
    def _row(p: Proposal, parent: str, status: str, score, seconds: float, metrics: dict, error: str = "",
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

    def _timer(self) -> LatencyOracle:
        """The end-of-run timing on this machine: the configured runtime, device and threads."""
        r = self.cfg.resource
        return LatencyOracle(tuple(self.cfg.input_size), backend=r.backend, device=r.device, threads=r.threads,
                             warmup=r.warmup, repeats=r.repeats)

    def _device(self) -> DeviceFingerprint:
        """The device this machine's timing runs on: the configured runtime, device and threads."""
        r = self.cfg.resource
        return device_fingerprint(r.backend, r.device, r.threads)

    def _table_device(self) -> dict | None:
        """A table oracle's table against this machine's device (netadapt.oracles.lut), or None."""
        report = getattr(self.oracle, "device_report", None)
        return report() if report is not None else None

    def _deployed_test(self, rd: RunDir, final_test: dict) -> dict | None:
        """The final network's test metrics as deployed: final.onnx under the runtime it was timed in, beside
        PyTorch's, with the difference (None where the timing runtime runs no ONNX, e.g. torch)."""
        runtime = self.cfg.resource.backend
        if runtime not in DEPLOY_RUNTIMES:
            return None
        model = deployed_model(rd.file("final.onnx"), runtime, self.cfg.resource.threads, self.cfg.resource.device)
        try:
            metrics = self.task.evaluate(model, "test", device="cpu")
        except ConfigError as error:  # data at another size than the export's input_size
            return {"runtime": model.runtime, "skipped": str(error)}
        return {"runtime": model.runtime, "metrics": metrics,
                "difference": {k: metrics[k] - final_test[k] for k in metrics if k in final_test}}

    def _measured_latency(self, reference: nn.Module, *others: nn.Module) -> list[float]:
        """Reference and the other networks timed end to end, interleaved, under the configured runtime and
        threads: their median ms."""
        models = [copy.deepcopy(m).cpu().eval() for m in (reference, *others)]
        return [timing.median_ms for timing in self._timer().measure_many(models)]

    def _uniform_counterpart(self, reference: nn.Module, current: nn.Module) -> tuple[nn.Module, dict]:
        """netadapt.compare_uniform: the uniform network at the final network's price (this machine's table on a
        measured oracle with one), given the final's long-term fine-tune, with its test metrics."""
        price = self._hint_price(current) if self._hint is not None else self._resource
        if self._paired is not None and self._hint is None:
            price = self._macs.resource  # no absolute readings on a measured oracle: matched on MACs
        example = self.example.to(self.device)
        counterpart = uniform_counterpart(reference, example, price, price(current), self.na.granularity,
                                          self.na.min_channels, self.na.exclude)
        model = counterpart.model
        self._log(f"uniform x{counterpart.scale:g} at the final network's price: long-term fine-tune "
                  f"({self.na.long_term.steps} steps)")
        finetune(model, self.task, self.na.long_term, device=self.device, seed=self.cfg.seed + 1,
                 workers=self.cfg.data.workers, progress=self.progress, teacher=reference, desc="uniform")
        metrics = self.task.evaluate(model, "test", device=self.device)
        return model, {"scale": counterpart.scale, "resource": counterpart.resource, "test_metrics": metrics,
                       "test": metrics[self.task.metric]}

    def _uniform_baseline(self, rd: RunDir, reference: nn.Module, initial: float) -> list[dict]:
        """Uniformly scaled networks, each given one short-term fine-tune, scored on val (for the trajectory).
        On a measured oracle each is priced as the run's own networks are: paired with the reference in this
        sitting (its saving on the reference's latency `initial`), not by one absolute reading."""
        path = rd.file("baseline.csv")
        rows = read_rows(path)
        done = {float(r["scale"]) for r in rows}
        checker = None
        for index, scale in enumerate(self.na.uniform_baseline):
            if scale in done:
                continue
            model = uniformly_pruned(reference, self.example.to(self.device), scale, self.na.granularity,
                                     self.na.min_channels, exclude=self.na.exclude)
            finetune(model, self.task, self.na.short_term, device=self.device, seed=self._seed(10_000, index),
                     workers=self.cfg.data.workers, progress=False, teacher=reference)
            metrics = self.task.evaluate(model, "val", device=self.device)
            if self._paired is not None:
                checker = checker or self._reference_checker(reference)  # built once, and only if needed
                saving = checker.saving(lambda m=model: copy.deepcopy(m), ("uniform", scale), 0.0).mean
                resource = initial * (1 - saving)
            else:
                resource = self._resource(model)
            rows.append({"scale": scale, "resource": resource, **{f"val_{k}": v for k, v in metrics.items()}})
            write_rows(path, ("scale", "resource"), rows)
        return rows

    def _widths(self, model: nn.Module) -> dict[str, int]:
        return {g.name: g.width for g in channel_groups(model, self.example.to(self.device))}

    def _finish(self, rd: RunDir, reference: nn.Module, current: nn.Module, prune_history: list, initial: float,
                budget: float, reference_test: dict, stop: str, measured: float | None = None,
                budget_check: dict | None = None) -> dict:
        """The long-term fine-tune, the outputs and summary.json. `measured`: on a measured oracle, the final
        network's latency as the last paired check against the reference estimated it (else the oracle prices it).
        `budget_check`: with resource.confirm on a table, the last measured check of the stop."""
        final_path = rd.file("final.pt")
        if final_path.is_file() and read_checkpoint(final_path)["extra"].get("prune_history") == prune_history:
            current.load_state_dict(read_checkpoint(final_path)["state_dict"])
        else:
            if self.na.long_term.steps > 0:
                self._log(f"long-term fine-tune ({self.na.long_term.steps} steps)")
            # Its state goes to checkpoints/ every CHECKPOINT_EVERY steps: a resumed run continues it from there.
            started = checkpointed_finetune(
                current, self.task, self.na.long_term, final_path, self.cfg.model, seed=self.cfg.seed + 1,
                extra={"prune_history": prune_history, "input_size": list(self.cfg.input_size)},
                state_path=rd.checkpoints / LONG_TERM_STATE, device=self.device, workers=self.cfg.data.workers,
                progress=self.progress, desc="long-term", teacher=reference)
            if started:
                self._log(f"long-term fine-tune continued from step {started}")
        final_test = self.task.evaluate(current, "test", device=self.device)
        export_onnx_file(current.cpu(), tuple(self.cfg.input_size), rd.file("final.onnx"))
        current.to(self.device)
        widths = self._widths(current)
        before = count_complexity(reference, tuple(self.cfg.input_size)).layers
        after = {layer.name: layer for layer in count_complexity(current, tuple(self.cfg.input_size)).layers}
        layers = [{"name": b.name, "type": b.type, "depthwise": _is_depthwise(reference, b.name),
                   "in_before": b.in_channels, "in_after": after[b.name].in_channels,
                   "out_before": b.out_channels, "out_after": after[b.name].out_channels} for b in before]
        manifest = {"groups": widths, "prune_history": prune_history, "layers": layers}
        if getattr(current, "widths", None) is not None:
            manifest["model_widths"] = list(current.widths)
        rd.write_widths(manifest)
        baseline = self._uniform_baseline(rd, reference, initial)
        uniform = self._uniform_counterpart(reference, current) if self.na.compare_uniform else None
        latency = self._measured_latency(reference, current, *([uniform[0]] if uniform else []))
        summary = {
            "oracle": self.oracle.name, "unit": self.oracle.unit, "target": oracle_target(self.oracle),
            "resource_before": initial,
            "resource_after": measured if measured is not None else self._resource(current), "budget": budget,
            "budget_met": stop == "budget met", "stop_reason": stop,
            "iterations": len(prune_history), "metric": self.task.metric,
            "test_before": reference_test["test"], "test_after": final_test,
            "val_before": reference_test["val"], "uniform_baseline": baseline,
            "latency_before_ms": latency[0], "latency_after_ms": latency[1],
            "latency_measured_on": self._timer().target, "device": self._device().to_json(),
        }
        if uniform is not None:
            summary["ship"] = ship_verdict(self.task.metric, self.higher_is_better,
                                           {"test": final_test[self.task.metric], "latency_ms": latency[1]},
                                           {**uniform[1], "latency_ms": latency[2]})
            self._log(summary["ship"]["sentence"])
        deployed = self._deployed_test(rd, final_test)
        if deployed is not None:
            summary["test_after_deployed"] = deployed
        table_device = self._table_device()
        if table_device is not None:
            summary["table_device"] = table_device
        if budget_check is not None:
            summary["budget_check"] = budget_check
        if hasattr(self.oracle, "summary"):  # resource.targets: each before, after and against its budget
            summary["targets"] = self.oracle.summary(reference, current)
        write_json_atomic(rd.file("summary.json"), summary)
        return summary
