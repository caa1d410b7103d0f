"""Confirmation by measurement: a saving the oracle (or a paired search) claims is measured on this machine, paired
with the network it is cut from, in this sitting, before the run believes it.

A measured oracle always confirms each kept cut with fresh rounds: its search stops at the first width whose
rounds meet the step, and selection favours the proposals that cut least, so the search's own estimates of the kept
cuts are biased towards savings they do not have (docs/latency.md). `resource.confirm` does the same for a table
or a count, and on a table also measures the stop against the reference. Each stop check is kept in
budget_checks.json, so a resumed run takes the decisions the first one took.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from typing import Any, Callable

import torch
from torch import nn

from netadapt.io import IntegrityError, write_json_atomic
from netadapt.latency.paired import PairedRule, PairedSampler, PairedSaving, chained_bound
from netadapt.latency.quiet import OtherLoad, wait_until_quiet
from netadapt.pruning.evaluation import IterationState
from netadapt.pruning.groups import ChannelGroup, group_widths, pruned_copy
from netadapt.pruning.iteration_proposals import MAX_HALVINGS
from netadapt.pruning.paired_search import PairedSearch
from netadapt.pruning.proposal import Proposal
from netadapt.runs.rundir import RunDir

__all__ = ["TABLE_SAVING_TOLERANCE", "CONFIRM_STEPS", "confirm_cut", "chained_interval", "paired_sampler",
           "reference_checker", "screen_order", "confirm_proposals", "confirm_screened", "plausible", "confirms_stop",
           "check_stop", "STOP_CHECK_BUSY", "STOP_CHECK_WAIT_S"]

# A measured saving further than this (a share of the parent's latency) plus its own bound from what this machine's
# table predicts for the same cut is measured again before it is believed (the table's error on savings was at
# most about a point where it was built: docs/latency.md).
TABLE_SAVING_TOLERANCE = 0.03

# How many grid steps further a searched cut that fresh rounds do not confirm is taken before the next group is
# searched instead.
CONFIRM_STEPS = 2

# A stop check that other processes kept more than this share of the CPUs busy, and that found the budget not met,
# is measured again once the machine is quiet (waiting at most STOP_CHECK_WAIT_S): on a 2-core machine with a
# 1-thread job beside the run, nine checks read networks at 0.33-0.44 of the reference that the quiet machine
# measured at 0.15-0.24 (docs/latency.md, the stop on a busy machine).
STOP_CHECK_BUSY = 0.10
STOP_CHECK_WAIT_S = 600.0

Log = Callable[[str], None]
Measured = dict[Proposal, tuple[float, bool, float]]  # proposal -> (measured saving, confirmed, its bound)


def chained_interval(row: dict, parent: dict | None) -> dict[str, float]:
    """A measured oracle's interval on an iteration's resource: the parent's (history's previous row; the
    reference's own reading counts as exact) chained with this cut's paired saving and its bound."""
    parent_bound = 0.0
    if parent is not None and parent.get("resource_high") not in (None, ""):
        parent_bound = float(parent["resource_high"]) / float(parent["resource"]) - 1.0
    bound = chained_bound(parent_bound, float(row.get("measured_saving") or 0.0), float(row.get("saving_bound") or 0.0))
    return {"resource_low": row["resource"] * (1 - bound), "resource_high": row["resource"] * (1 + bound)}


def paired_sampler(parent: nn.Module, timer: Any, rule: PairedRule) -> PairedSampler:
    """Paired comparisons against `parent`, timed in this sitting by `timer` (an object with `block_timer`)."""
    cpu = copy.deepcopy(parent).cpu().eval()
    return PairedSampler(timer.block_timer(cpu), lambda m: timer.block_timer(m.cpu().eval()), rule)


def reference_checker(reference: nn.Module, timer: Any, rule: PairedRule) -> PairedSampler:
    """Paired comparisons against the reference that always take max_rounds: the estimate is a latency the
    run records (the current network's sets the step), not only a yes/no, and five rounds resolve "not yet"
    long before they pin the value."""
    return paired_sampler(reference, timer, dataclasses.replace(rule, min_rounds=rule.max_rounds))


def screen_order(to_run: list[Proposal], spare: list[Proposal], screened: dict) -> list[Proposal]:
    """The proposals to fine-tune, then the spare ones by screening score: who takes an unconfirmed place."""
    return list(to_run) + sorted(spare, key=lambda p: screened.get(p, (-math.inf,))[0], reverse=True)


def confirm_proposals(it: IterationState, to_run: list[Proposal], confirmer: PairedSampler, log: Log) -> list[Proposal]:
    """resource.confirm: each proposal about to be fine-tuned measured by `confirmer` (paired with the current
    network); one that does not save what the step needs gives its place to the next best-screened spare one that
    does. The measured ones that are not fine-tuned get an `unconfirmed` row. Returns the proposals to fine-tune."""
    order = screen_order(to_run, it.spare(to_run), it.screened)
    to_run, it.measured = _confirm(confirmer, it.current, it.groups, order, len(to_run),
                                   (it.resource - it.target) / it.resource, log)
    it.record_unconfirmed(to_run)
    return to_run


def confirm_screened(it: IterationState, to_run: list[Proposal], search: PairedSearch, sampler: PairedSampler,
                     confirmer: PairedSampler, unit: str, screen: Callable[..., dict],
                     log: Log) -> list[Proposal] | None:
    """A measured oracle with screening: the screened widths searched by `sampler` and confirmed by `confirmer`
    in the screen's order (None if no group can make the step, even halved). A measured width the screen did not
    judge (the MAC hint was off) is screened itself by `screen(parent, groups, proposals)`, so that proposals.csv
    and the recovery-aware ranking see the score of the cut that is fine-tuned."""
    order = screen_order(to_run, it.spare(to_run), it.screened)
    to_run, it.measured, it.target = _measure_screened(search, sampler, confirmer, it.current, it.groups, order,
                                                       len(to_run), it.resource, it.target, unit, log)
    if not it.measured:
        return None
    moved = it.adopt_measured()
    if moved:
        it.screened.update(screen(it.current, it.groups, moved))
    to_run = [p for p in to_run if (p.group, p.width) not in it.done]
    it.record_unconfirmed(to_run)
    return to_run


def _confirm(sampler: PairedSampler, current: nn.Module, groups: list[ChannelGroup], order: list[Proposal],
            places: int, required: float, log: Log) -> tuple[list[Proposal], Measured]:
    """Measure, paired with the current network, whether each proposal in `order` (see `screen_order`) saves
    `required` of it, until `places` confirm. Returns the confirmed ones and every measured one's (saving,
    confirmed, bound); if none confirms, the first `places` of `order` stand, recorded as unconfirmed."""
    measured, keep = {}, []
    for p in order:
        if len(keep) == places:
            break
        verdict = sampler.saving(lambda p=p: pruned_copy(current, groups[p.group_index], p.width),
                                 (p.group, p.width), required)
        measured[p] = (verdict.mean, verdict.meets, verdict.bound)
        if verdict.meets:
            keep.append(p)
    if not keep:
        log(f"iteration {order[0].iteration}: no proposal's saving is confirmed by measurement on this "
            f"machine; fine-tuning the oracle's choice, recorded as unconfirmed")
        return order[:places], measured
    return keep, measured


def _measure_screened(search: PairedSearch, sampler: PairedSampler, confirmer: PairedSampler, current: nn.Module,
                     groups: list[ChannelGroup], order: list[Proposal], places: int, resource: float,
                     target: float, unit: str, log: Log) -> tuple[list[Proposal], Measured, float]:
    """A measured oracle with screening: in the screen's `order`, find each group's width by the paired search
    (from its screened width) and confirm its saving with fresh rounds by `confirmer`, until `places` are
    confirmed. Returns those proposals (at the measured widths), every measured one's (saving, confirmed, bound),
    and the target; where no group can make the step it is halved, as for the whole iteration. If none confirms,
    the searched ones stand, recorded as unconfirmed."""
    macs = search.macs.resource(current)
    step = resource - target
    for halving in range(MAX_HALVINGS + 1):
        target = resource - step / 2 ** halving
        required = step / 2 ** halving / resource
        measured, keep = {}, []
        for p in order:
            if len(keep) == places:
                break
            group = groups[p.group_index]
            choice = search.search(current, group, required, sampler, resource, macs, p.width)
            if choice is None:
                continue
            q, verdict = confirm_cut(search, confirmer, current, groups,
                                      Proposal(p.iteration, p.group, p.group_index, choice.width, choice.resource),
                                      resource, required, log)
            measured[q] = (verdict.mean, verdict.meets, verdict.bound)
            if verdict.meets:
                keep.append(q)
        if measured:
            break
        if halving < MAX_HALVINGS:
            log(f"iteration {p.iteration}: no screened group can save {step / 2 ** halving:.4g} {unit} by "
                f"measurement; step halved")
    if not keep:
        keep = list(measured)[:places]
        if keep:
            log(f"iteration {keep[0].iteration}: no searched width's saving is confirmed by fresh rounds; "
                f"fine-tuning the searched ones, recorded as unconfirmed")
    return keep, measured, target


def confirm_cut(search: PairedSearch, confirmer: PairedSampler, current: nn.Module, groups: list[ChannelGroup],
                 q: Proposal, resource: float, required: float, log: Log) -> tuple[Proposal, PairedSaving]:
    """The searched cut `q` confirmed by fresh rounds; where they do not confirm it, the group cut one grid step
    further, measured afresh, up to CONFIRM_STEPS times. The search stops at the widest width its own rounds say
    meets the step, so that width's true saving is often just short of it; the next width down is the step's
    answer in this group far more cheaply than a search of another group. Returns the last cut measured (a
    narrowed one priced by its fresh rounds)."""
    def fresh(q: Proposal) -> PairedSaving:
        verdict = confirmer.saving(lambda: pruned_copy(current, groups[q.group_index], q.width), (q.group, q.width),
                                   required)
        return plausible(search, confirmer, current, groups, q, verdict, required, log)

    verdict = fresh(q)
    for _ in range(CONFIRM_STEPS):
        narrower = search.narrower(groups[q.group_index], q.width)
        if verdict.meets or narrower is None:
            break
        log(f"iteration {q.iteration}: {q.group}@{q.width} saves {verdict.mean:.1%} in fresh rounds, short of "
            f"{required:.1%}; measuring {q.group}@{narrower}")
        q = dataclasses.replace(q, width=narrower)
        verdict = fresh(q)
        q = dataclasses.replace(q, resource=resource * (1 - verdict.mean))
    return q, verdict


def plausible(search: PairedSearch, sampler: PairedSampler, model: nn.Module, groups: list[ChannelGroup],
              p: Proposal, verdict: PairedSaving, required: float, log: Log) -> PairedSaving:
    """`verdict`, or, where it contradicts this machine's table (`search.table`) by more than
    TABLE_SAVING_TOLERANCE plus its own bound, the verdict on twice the rounds (measured again, not believed)."""
    if search.table is None:
        return verdict
    predicted = search.table_saving(model, groups[p.group_index], p.width)
    if abs(verdict.mean - predicted) <= TABLE_SAVING_TOLERANCE + verdict.bound:
        return verdict
    again = sampler.remeasure(lambda: pruned_copy(model, groups[p.group_index], p.width), (p.group, p.width),
                              required)
    log(f"iteration {p.iteration}: {p.group}@{p.width} measured to save {verdict.mean:.1%}, the table "
        f"says {predicted:.1%}: measured again, {again.mean:.1%} +- {again.bound:.1%} over {again.rounds} rounds")
    return again


def confirms_stop(confirmer: Any, measured_oracle: bool, oracle: Any) -> bool:
    """resource.confirm (true or stop) with a latency table: the budget is a share of the reference's latency, so
    this machine confirms the stop. (A count's budget is not a latency: only its steps are confirmed; a measured
    oracle's stop is measured already.)"""
    return confirmer is not None and not measured_oracle and oracle.unit == "ms" and not hasattr(oracle, "summary")


def check_stop(rd: RunDir, sampler: PairedSampler, current: nn.Module, example: torch.Tensor, iteration: int,
               initial: float, budget: float, by: str, log: Log) -> dict:
    """The oracle says the budget is met: does this machine measure the current network at most that share of the
    reference's latency (`sampler`: paired with the reference)? If not, the run goes on.
    `by` says who said it was met, for the log. The answer is kept in budget_checks.json, and a check already
    there is taken as it is."""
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
    key = tuple(group_widths(current, example).values())
    def network():
        return copy.deepcopy(current)

    with OtherLoad() as load:
        verdict = sampler.saving(network, key, 1 - share)
    others, waited = load.share, None
    if not verdict.meets and others > STOP_CHECK_BUSY:
        # Other processes on the CPUs stall the timed network's threads, and a small network more than the
        # reference, so a busy check reads the share too high: measured again, in fresh rounds, once it is quiet.
        log(f"iteration {iteration}: other processes kept {others:.0%} of the CPUs busy while the stop was "
            f"measured ({1 - verdict.mean:.3f} of the reference); waiting for a quiet machine to measure it again")
        waited = round(wait_until_quiet(max_wait=STOP_CHECK_WAIT_S), 1)
        with OtherLoad() as load:
            verdict = sampler.fresh().saving(network, key, 1 - share)
    check = {"iteration": iteration, "budget_share": share, "measured_share": 1 - verdict.mean,
             "bound": verdict.bound, "rounds": verdict.rounds, "resolved": verdict.resolved,
             "meets": bool(verdict.meets), "others_busy": round(load.share, 3)}
    if waited is not None:
        check.update(busy_at_first=round(others, 3), waited_s=waited)
    if load.share > STOP_CHECK_BUSY:
        log(f"iteration {iteration}: other processes kept {load.share:.0%} of the CPUs busy while the stop was "
            f"measured: the reading may be high; run on a quiet machine for a stop that holds there")
    log(f"budget met {by} after {iteration} iterations; measured here at {check['measured_share']:.3f} of the "
        f"reference against {share:.3f}: " + ("confirmed" if verdict.meets else "not yet, pruning on"))
    write_json_atomic(path, checks + [check])
    return check
