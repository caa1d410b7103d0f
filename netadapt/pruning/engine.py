"""The NetAdapt loop (Yang et al., 2018), generic over models, tasks, oracles and executors.

Per iteration: ask the schedule for a target; for each channel group find the largest grid width that meets it;
prune a copy per group (L2 norm); short-term fine-tune and score each on the held-out `val` split; keep the best.
Stop at the budget or at max_iterations; then long-term fine-tune and evaluate on the test split. The engine knows
nothing of FastDepth: it sees a model, a Task, an Oracle, channel groups and an Executor.

The loop names the steps; its collaborators do them, each in its own module: the floors and the budget check
(`floors`, `budget_check`), the proposals (`iteration_proposals`, `paired_search`), screening, confirmation by
measurement, the fine-tunes (`evaluation`), the run directory's restore, the uniform baselines and the finish.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import pandas as pd
import torch
from torch import nn
from tqdm.auto import tqdm

from netadapt.errors import RunError
from netadapt.io import write_json_atomic
from netadapt.latency.fingerprint import device_fingerprint
from netadapt.latency.paired import PairedRule, PairedSampler
from netadapt.plugins.executors import create_executor
from netadapt.plugins.oracles import create_oracle, oracle_target
from netadapt.pruning.batchnorm import reestimate_batchnorm
from netadapt.pruning.budget_check import check_budget
from netadapt.pruning.checkpointed import checkpointed_finetune
from netadapt.pruning.confirmation import (
    chained_interval,
    check_stop,
    confirm_proposals,
    confirm_screened,
    confirms_stop,
    paired_sampler,
    reference_checker,
)
from netadapt.pruning.evaluation import (
    Evaluator,
    IterationState,
    history_row,
    proposal_row,
    score_proposal,
    selection_key,
)
from netadapt.pruning.finetune import finetune, resolve_device
from netadapt.pruning.finish import (
    deployed_test,
    export_final,
    long_term_finetune,
    measured_latency,
    summary_extras,
    table_device_of,
)
from netadapt.pruning.floors import WidthFloors
from netadapt.pruning.groups import ChannelGroup, channel_groups, group_widths
from netadapt.pruning.iteration_proposals import MAX_HALVINGS, OraclePricer, ProposalSearch
from netadapt.pruning.paired_search import PairedSearch
from netadapt.pruning.proposal import Proposal, ProposalOutcome, check_config_task, evaluate_proposal
from netadapt.pruning.restore import (
    finished_prune_history,
    iteration_network,
    record_iteration,
    reference_metrics,
    reference_network,
    restore_pruned,
    state_hash,
)
from netadapt.pruning.schedule import ReductionSchedule
from netadapt.pruning.screening import recoveries, screen, to_fine_tune
from netadapt.pruning.ship import FineTuneSteps, ship_verdict
from netadapt.pruning.spread import check_spread
from netadapt.pruning.teacher_outputs import TeacherOutputs
from netadapt.pruning.uniform_baselines import fine_tuned_counterpart, uniform_baseline
from netadapt.runs.checkpoint import read_checkpoint
from netadapt.runs.config import RunConfig, dump_config
from netadapt.runs.memory import release_freed_memory
from netadapt.runs.rundir import RunDir

__all__ = ["MAX_HALVINGS", "Proposal", "ProposalOutcome", "NetAdaptResult", "NetAdapt", "score_proposal",
           "selection_key", "state_hash", "restore_pruned", "reestimate_batchnorm"]


@dataclass(frozen=True)
class NetAdaptResult:
    model: nn.Module
    widths: dict[str, int]
    history: pd.DataFrame
    summary: dict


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
        # netadapt.min_keep: no group goes below this share of its width in the reference (`model`), nor below
        # netadapt.min_channels; a group at its floor sits the iterations out.
        self._floors = WidthFloors.of(self.na, model, self.example)
        # A measured oracle (one that times blocks of calls) is asked paired questions, never absolute ones.
        r = config.resource
        self._paired = (PairedRule(r.confidence, r.min_rounds, r.max_rounds, r.round_calls)
                        if getattr(oracle, "block_timer", None) is not None else None)
        self._search: PairedSearch | None = None
        if self._paired is not None:
            # With resource.table (a table of this machine: `auto`) the table says where each paired width search
            # starts, and a measured saving that contradicts it is measured again; else MACs say where.
            table = create_oracle(config, "lut") if r.table else None
            self._search = PairedSearch(create_oracle(config, "macs"), table, self._floors, self.na.granularity,
                                        learn=lambda *cut: self._learn_latency_per_mac(*cut))
        self._proposals = ProposalSearch(oracle, OraclePricer(oracle, self.example.to(self.device)), self._floors,
                                         self.na.granularity, self._search, spread=self.na.spread)
        # resource.confirm: the oracle proposes, this machine's measured latency confirms each saving; a measured
        # oracle always confirms, with fresh rounds (netadapt.pruning.confirmation says why).
        if self._paired is not None:
            self._confirmer = oracle
        else:
            self._confirmer = create_oracle(config, "latency") if r.confirm else None
        # `confirm: stop` measures only the stop; true (or a measured oracle) measures each step as well.
        self._confirms_steps = self._confirmer is not None and (self._paired is not None or r.confirm is True)
        self._confirm_rule = PairedRule(r.confidence, r.min_rounds, r.max_rounds, r.round_calls)
        check_spread(self.na, measured=self._paired is not None, confirms_steps=self._confirms_steps)
        self._log: Callable[[str], None] = (lambda msg: tqdm.write(msg)) if progress else (lambda msg: None)

    # ----- the run ----------------------------------------------------------------------------------------------
    def run(self, out_dir: str | Path, resume: bool = False, force: bool = False) -> NetAdaptResult:
        rd = self._prepare(Path(out_dir), resume, force)
        initial = self._resource(self.model)  # the resource does not depend on the weights
        budget = check_budget(self.oracle, self.model, initial, self.cfg.resource.budget, self.na, self._floors,
                              self.example, self._log)
        reference = reference_network(rd, self.model, self.cfg, self.task, self.device, finetune, self.progress,
                                      self._log)
        reference_test = reference_metrics(rd, reference, self.task, self.device)
        history = rd.history()
        prune_history = finished_prune_history(rd, len(history))
        current = iteration_network(rd, reference, prune_history, self.example, self.device)
        bar = tqdm(total=self.na.max_iterations, initial=len(history), desc="netadapt", disable=not self.progress,
                   dynamic_ncols=True)
        checker = reference_checker(reference, self.oracle, self._paired) if self._paired is not None else None
        try:
            current, stop, resource, budget_check = self._iterations(
                rd, reference, current, history, prune_history, (initial, budget), reference_test["val"], checker, bar)
        finally:
            bar.close()
            self._close_executor()  # before the final fine-tune and latency timing, which run here
        summary = self._finish(rd, reference, current, prune_history, initial, budget, reference_test, stop,
                               resource if checker is not None else None, budget_check)
        return NetAdaptResult(model=current, widths=group_widths(current, self.example.to(self.device)),
                              history=pd.DataFrame(rd.history()), summary=summary)

    def _iterations(self, rd: RunDir, reference: nn.Module, current: nn.Module, history: list[dict],
                    prune_history: list, resources: tuple[float, float], reference_val: dict,
                    checker: PairedSampler | None, bar):
        """The iterations from the first unfinished one until the budget is met (measured, where the run measures
        its stop), max_iterations, or a step no group can make: (network, why it stopped, its resource, the last
        stop check)."""
        initial, budget = resources
        schedule = ReductionSchedule(initial, self.na.initial_reduction, self.na.decay)
        stop = f"netadapt.max_iterations ({self.na.max_iterations}) reached"
        stop_checker, budget_check = None, None  # resource.confirm on a table: the stop measured, too
        resource = initial
        measures_stop = checker is not None or confirms_stop(self._confirmer, self._paired is not None, self.oracle)
        for iteration in range(len(history), self.na.max_iterations + 1):
            # The kept proposal's resource is the current network's: priced by the oracle, or on a measured
            # oracle its parent's less the saving measured paired with the parent (so it falls with every cut).
            resource = float(history[-1]["resource"]) if history else initial
            within = resource <= budget
            if within and history and measures_stop:
                # The stop is measured: the current network paired with the reference, in this sitting.
                stop_checker = checker or stop_checker or paired_sampler(reference, self._confirmer,
                                                                         self._confirm_rule)
                by = "by the paired estimates" if self._paired is not None else "on the table"
                budget_check = check_stop(rd, stop_checker, current, self.example.to(self.device), iteration,
                                          initial, budget, by, self._log)
                within = budget_check["meets"]
            if within:
                return current, "budget met", resource, budget_check
            if iteration == self.na.max_iterations:
                break
            # The current network's val score is already known: the reference's, or the kept proposal's.
            metric = history[-1][f"val_{self.task.metric}"] if history else reference_val[self.task.metric]
            target = schedule.target(iteration, resource)
            kept = self._iteration(rd, current, iteration, target, resource, float(metric))
            if kept is None:
                stop = (f"no group can meet iteration {iteration}'s step, even halved {MAX_HALVINGS} times "
                        f"(to {(resource - target) / 2 ** MAX_HALVINGS:.4g} {self.oracle.unit})")
                self._log(f"iteration {iteration}: {stop}; stopping")
                break
            current, row, indices = kept
            if checker is not None:
                row.update(chained_interval(row, history[-1] if history else None))
            release_freed_memory()  # the iteration's proposals are gone: hand their heap pages back
            record_iteration(rd, history, prune_history, current, row, indices, self.cfg.model)
            bar.set_postfix(resource=f"{row['resource']:.4g}", budget=f"{budget:.4g}", group=row["group"])
            bar.update(1)
        return current, stop, resource, budget_check

    def _iteration(self, rd: RunDir, current: nn.Module, iteration: int, target: float, resource: float,
                   current_metric: float):
        """Propose, screen, confirm by measurement, fine-tune and keep the best: (network, history row, kept
        channel indices), or None where no group can make the step, even halved."""
        start = time.perf_counter()
        groups = channel_groups(current, self.example.to(self.device), exclude=self.na.exclude)
        sampler = paired_sampler(current, self.oracle, self._paired) if self._paired is not None else None
        lazy = sampler is not None and self.na.top_k is not None  # measure only what the screen ranks first
        proposals, target = self._proposals.propose_halving(current, groups, iteration, target, resource, sampler,
                                                            lazy, self._log)
        if not proposals:
            return None
        search = time.perf_counter() - start
        parent, rows = state_hash(current), rd.proposals()
        done = {(r["group"], int(r["width"])): r for r in rows if r["iteration"] == iteration and r["parent"] == parent}
        it = IterationState(rd, iteration, current, groups, parent, resource, current_metric, target, proposals,
                            rows, done)
        to_run = self._screened(it)
        if self._confirms_steps and to_run:
            measuring = time.perf_counter()
            if lazy:
                confirmer = sampler.fresh(self._confirm_rule)  # fresh rounds, the same warm sessions
                to_run = confirm_screened(it, to_run, self._search, sampler, confirmer, self.oracle.unit,
                                          self._screen, self._log)
                search += time.perf_counter() - measuring  # the paired searches and confirmations
            else:
                confirmer = paired_sampler(current, self._confirmer, self._confirm_rule)
                to_run = confirm_proposals(it, to_run, confirmer, self._log)
            if to_run is None:
                return None  # no group can make the step, even halved
        evaluator = Evaluator(self.executor, evaluate_proposal, self.cfg, self.task, self.higher_is_better,
                              self.progress, self._log)
        best, best_path = evaluator.fine_tune(it, to_run)
        if self._proposals.target_values:  # a column per target on this iteration's proposals
            it.add_target_columns(self._proposals.target_values)
        if best is None:
            raise RunError(f"iteration {iteration}: every proposal failed; see proposals.csv for the errors")
        chosen = next(p for p in it.proposals if p.group == best[1] and p.width == best[2])
        payload = read_checkpoint(best_path)
        model, kept = chosen.kept_cut(current, groups, self.example.to(self.device))
        model.load_state_dict(payload["state_dict"])
        widths = group_widths(model, self.example.to(self.device))
        refined = best_path == rd.refined_proposal_checkpoint(iteration)
        row = history_row(it, chosen, model, widths, payload["extra"], settings=self.na, oracle=self.oracle,
                          refined=refined, seconds=time.perf_counter() - start, sampler=sampler, search=self._search,
                          search_seconds=search)
        return model, row, kept

    def _screened(self, it: IterationState) -> list[Proposal]:
        """The proposals to fine-tune: those not fine-tuned yet, and with netadapt.top_k only those the screen
        sends on (the others get a `screened_out` row)."""
        to_run = [p for p in it.proposals if (p.group, p.width) not in it.done]
        if self.na.top_k is None or len(it.proposals) <= self.na.top_k or not to_run:
            return to_run
        it.screened = self._screen(it.current, it.groups, it.proposals)
        keep = self._to_fine_tune(it.proposals, it.screened, it.rows, it.iteration)
        it.rows += [proposal_row(p, it.parent, "screened_out", it.screened[p][0], 0.0, {}, screening=it.screened[p])
                    for p in to_run if p not in keep]
        it.rd.write_proposals(it.rows)
        return [p for p in to_run if p in keep]

    def _finish(self, rd: RunDir, reference: nn.Module, current: nn.Module, prune_history: list, initial: float,
                budget: float, reference_test: dict, stop: str, measured: float | None = None,
                budget_check: dict | None = None) -> dict:
        """The long-term fine-tune, the outputs and summary.json. `measured`: on a measured oracle, the final
        network's latency as the last paired check against the reference estimated it (else the oracle prices it).
        `budget_check`: with resource.confirm on a table, the last measured check of the stop."""
        example, metric = self.example.to(self.device), self.task.metric
        # The final and its uniform counterpart share the long-term seed and teacher: the teacher runs once a batch.
        outputs = TeacherOutputs(reference) if self.device.type == "cpu" and self.na.compare_uniform else None
        long_term_finetune(rd, reference, current, prune_history, self.cfg, self.task, self.device, self.progress,
                           self._log, functools.partial(checkpointed_finetune, teacher_outputs=outputs))
        final_test = self.task.evaluate(current, "test", device=self.device)
        export_final(rd, reference, current, prune_history, self.cfg.input_size, example, self.device)
        checker = None if self._paired is None else (lambda: reference_checker(reference, self.oracle, self._paired))
        pruned_price = self._proposals.pricer(reference) or self._resource  # the reference's pruned copies
        baseline = uniform_baseline(rd.file("baseline.csv"), reference, example, self.cfg, self.task, self.device,
                                    finetune, initial, pruned_price, checker)
        uniform = None
        steps = FineTuneSteps.of(self.na, len(prune_history))
        timer = create_oracle(self.cfg, "latency")  # the end-of-run timing: this machine, the configured runtime
        if self.na.compare_uniform:  # priced as the final network is, or by an absolute price on a measured oracle
            price = self._search.price(current) if self._search is not None else pruned_price
            uniform = fine_tuned_counterpart(reference, current, example, self.cfg, self.task, self.device,
                                             functools.partial(finetune, teacher_outputs=outputs),
                                             price, steps, self.progress, self._log,
                                             self._latency_ratio(timer, current))
        latency = measured_latency(timer, reference, current, *([uniform[0]] if uniform else []))
        summary = {
            "oracle": self.oracle.name, "unit": self.oracle.unit, "target": oracle_target(self.oracle),
            "resource_before": initial,
            "resource_after": measured if measured is not None else self._resource(current), "budget": budget,
            "budget_met": stop == "budget met", "stop_reason": stop,
            "iterations": len(prune_history), "metric": metric,
            "test_before": reference_test["test"], "test_after": final_test,
            "val_before": reference_test["val"], "uniform_baseline": baseline,
            "latency_before_ms": latency[0], "latency_after_ms": latency[1],
            "latency_measured_on": timer.target, "device": self._device(),
        }
        if uniform is not None:
            summary["ship"] = ship_verdict(metric, self.higher_is_better,
                                           {"test": final_test[metric], "latency_ms": latency[1]},
                                           {**uniform[1], "latency_ms": latency[2]}, steps)
            self._log(summary["ship"]["sentence"])
        deployed = deployed_test(rd, self.task, self.cfg.resource, final_test)
        summary.update(summary_extras(self.oracle, reference, current, deployed, budget_check))
        write_json_atomic(rd.file("summary.json"), summary)
        return summary

    def _latency_ratio(self, timer: Any, final: nn.Module) -> Callable[[nn.Module], float] | None:
        """Where the run prices this machine (the measured oracle, or a table of this device): a network's latency
        over the final one's, timed beside it; None where the price is a count or another device's."""
        report = table_device_of(self.oracle) or {}
        if self.oracle.name != "latency" and report.get("same_device") is not True:
            return None

        def ratio(model: nn.Module) -> float:
            final_ms, model_ms = measured_latency(timer, final, model)
            return model_ms / final_ms

        return ratio

    # ----- what the steps share -----------------------------------------------------------------------------------
    # The fine-tunes, the proposal job, the screen and the latency-per-MAC learning reach the collaborators through
    # this module's names and these methods, looked up when called: replacing one (a test's fault injection, a
    # benchmark's variant) reaches every step that uses it.
    def _prepare(self, out_dir: Path, resume: bool, force: bool) -> RunDir:
        """The run directory, made or taken up, with this machine's environment; the oracle bound to the model."""
        if getattr(self.executor, "remote", False):
            check_config_task(self.task, self.cfg)
        rd = RunDir(out_dir)
        rd.prepare(resume=resume, force=force, config_text=dump_config(self.cfg))
        rd.write_env(self.cfg.resource.threads, self._device())
        table_device = table_device_of(self.oracle)
        if table_device is not None and table_device.get("note"):
            self._log(f"note: {table_device['note']}")
        bind = getattr(self.oracle, "bind", None)
        if bind is not None:
            bind(self.model)  # resource.targets: each budget against the reference
        return rd

    def _resource(self, model: nn.Module) -> float:
        return float(self.oracle.resource(model))

    def _device(self) -> dict:
        """The device this machine's timing runs on: the configured runtime, device and threads."""
        r = self.cfg.resource
        return device_fingerprint(r.backend, r.device, r.threads).to_json()

    def _learn_latency_per_mac(self, model: nn.Module, group: ChannelGroup, width: int, macs: float,
                               saving: float) -> None:
        self._search.learn(model, group, width, macs, saving)

    def _screen(self, parent: nn.Module, groups: list[ChannelGroup], proposals: list[Proposal]) -> dict:
        return screen(parent, groups, proposals, self.task, self.na, self.cfg.seed, self.device,
                      self.higher_is_better, self.example.to(self.device))

    def _recoveries(self, rows: list[dict], iteration: int) -> dict[str, float]:
        return recoveries(rows, iteration, self.task.metric, self.higher_is_better)

    def _to_fine_tune(self, proposals: list[Proposal], screened: dict, rows: list[dict],
                      iteration: int) -> set[Proposal]:
        return to_fine_tune(proposals, screened, rows, iteration, self.na, self.task.metric, self.higher_is_better)

    def _close_executor(self) -> None:
        close = getattr(self.executor, "close", None)
        if self._owns_executor and close is not None:
            close()
