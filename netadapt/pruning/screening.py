"""Screening (`netadapt.top_k`): each proposal scored without fine-tuning, after BatchNorm re-estimation, and the
best of them sent on to the short-term fine-tune.

With `netadapt.screen_recovery` a proposal's screening score is corrected by what fine-tuning recovered for the
same group the last time it was measured, and `netadapt.explore` sends on the best-screened proposals of groups
never fine-tuned yet: a cut that costs much before fine-tuning but recovers (a narrow full-resolution layer) is not
screened out for ever on its first score.
"""

from __future__ import annotations

import time
from typing import Any

import torch
from torch import nn

from netadapt.pruning.batchnorm import reestimate_batchnorm, train_batches
from netadapt.pruning.groups import ChannelGroup
from netadapt.pruning.proposal import Proposal
from netadapt.runs.config import NetAdaptConfig

__all__ = ["screen", "recoveries", "to_fine_tune"]


def screen(parent: nn.Module, groups: list[ChannelGroup], proposals: list[Proposal], task: Any,
           settings: NetAdaptConfig, seed: int, device: torch.device, higher_is_better: bool,
           example: torch.Tensor | None = None) -> dict:
    """Score each proposal without fine-tuning, after BatchNorm re-estimation on `settings.bn_batches` train
    batches: proposal -> (signed val metric, seconds it took). `example`: an input, which a spread step's cut
    needs."""
    batches = train_batches(task, settings.short_term.batch_size, settings.bn_batches, seed, device)
    scores = {}
    for p in proposals:
        start = time.perf_counter()
        group = groups[p.group_index] if not p.widths else None
        model = p.network(parent, group, example, groups).to(device)
        reestimate_batchnorm(model, batches)
        metrics = task.evaluate(model, "val", device=device)
        score = metrics[task.metric] if higher_is_better else -metrics[task.metric]
        scores[p] = (score, time.perf_counter() - start)
    return scores


def recoveries(rows: list[dict], iteration: int, metric: str, higher_is_better: bool) -> dict[str, float]:
    """Per group, what the short-term fine-tune added to the screening score of the group's latest fine-tuned
    proposal before `iteration` (its signed val metric less its screen score), from proposals.csv `rows`."""
    recovery: dict[str, float] = {}
    column = f"val_{metric}"
    for r in sorted((r for r in rows if r["iteration"] < iteration and r["status"] == "done"
                     and r.get("screen_score") is not None and r.get(column) is not None),
                    key=lambda r: r["iteration"]):
        value = r[column] if higher_is_better else -r[column]
        recovery[r["group"]] = float(value) - float(r["screen_score"])
    return recovery


def to_fine_tune(proposals: list[Proposal], screened: dict, rows: list[dict], iteration: int,
                 settings: NetAdaptConfig, metric: str, higher_is_better: bool) -> set[Proposal]:
    """The screened proposals that go on to the short-term fine-tune: the best `top_k` by screening score (plus,
    with `screen_recovery`, the group's last recovery; a group never fine-tuned gets no correction), then
    `explore` more: the best-screened proposals of groups with no fine-tuned proposal yet in this run."""
    recovery = recoveries(rows, iteration, metric, higher_is_better) if settings.screen_recovery else {}
    ranked = sorted(proposals, key=lambda p: (screened[p][0] + recovery.get(p.group, 0.0), -p.group_index),
                    reverse=True)
    keep = ranked[: settings.top_k]
    if settings.explore:
        tried = {r["group"] for r in rows if r["iteration"] < iteration and r["status"] == "done"}
        by_screen = sorted(proposals, key=lambda p: (screened[p][0], -p.group_index), reverse=True)
        keep += [p for p in by_screen if p not in keep and p.group not in tried][: settings.explore]
    return set(keep)
